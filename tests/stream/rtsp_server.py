#!/usr/bin/env python3
"""A real RTSP server on 127.0.0.1 for the stream tests: serves an .mp4 (MPEG-4 part 2, what
`aerolite-synth landing` writes) at rtsp://127.0.0.1:PORT/landing, paced at the file's
frame rate, looping. GStreamer's RTSP server (Debian gir1.2-gst-rtsp-server-1.0) through python3-gi.

usage: rtsp_server.py VIDEO.mp4 PORT
"""
import signal
import sys

import gi

gi.require_version("Gst", "1.0")
gi.require_version("GstRtspServer", "1.0")
from gi.repository import GLib, Gst, GstRtspServer  # noqa: E402


# No re-encoding: the MPEG-4 part 2 stream of the file (aerolite-synth's default mp4v) goes out as
# RTP (RFC 3016), with the decoder config repeated so a client can join at any time.
LAUNCH = '( filesrc location="{video}" ! qtdemux ! rtpmp4vpay name=pay0 pt=96 config-interval=1 )'


def main():
    if len(sys.argv) < 3:
        print(__doc__, file=sys.stderr)
        return 2
    video, port = sys.argv[1], sys.argv[2]
    Gst.init(None)
    server = GstRtspServer.RTSPServer()
    server.set_address("127.0.0.1")
    server.set_service(port)
    factory = GstRtspServer.RTSPMediaFactory()
    factory.set_launch(LAUNCH.format(video=video))
    factory.set_shared(True)
    server.get_mount_points().add_factory("/landing", factory)
    if server.attach(None) == 0:
        print(f"rtsp_server.py: cannot listen on 127.0.0.1:{port}", file=sys.stderr)
        return 1
    loop = GLib.MainLoop()
    signal.signal(signal.SIGTERM, lambda *_: loop.quit())
    signal.signal(signal.SIGINT, lambda *_: loop.quit())
    GLib.timeout_add(200, lambda: True)  # lets Python see the signals while GLib runs
    print(f"rtsp_server.py: serving {video} at rtsp://127.0.0.1:{port}/landing", file=sys.stderr, flush=True)
    loop.run()
    return 0


if __name__ == "__main__":
    sys.exit(main())
