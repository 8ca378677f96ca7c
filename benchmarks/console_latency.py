#!/usr/bin/env python3
"""Does serving the operator console change inference latency? One aerolite-infer run reads a simulated landing over
RTSP in real time (tests/stream/rtsp_server.py loops it) with --serve, while this script cycles the console's clients
through phases of PHASE seconds:
  none      no client
  stalled   a client asks for /stream.mjpg with a 2 kB receive window and never reads (the console drops it after
            its 5 s write timeout; each stalled phase opens a new one)
  slow      a client reads /stream.mjpg at 4 kB every 50 ms (80 kB/s)
  watching  a browser-like client: /stream.mjpg read as fast as it comes, and the SSE stream /api/events
Phases alternate none, stalled, none, slow, none, watching, ... for DURATION seconds, so that load from elsewhere (a
training run) falls on every condition alike. Each frame's latency_ms (aerolite-infer's per-frame latency: crop,
model, decoding, decision) is assigned to the phase in which its JSON line arrived; the first second of each phase is
left out (the switch). Prints per condition the frames, latency mean / p50 / p95 and the mean relative to "none".

usage: console_latency.py AEROLITE_INFER WEIGHTS VIDEO.mp4 [--duration 240] [--phase 6] [--threads 2] [--conf 0.1]
"""
import argparse, json, os, socket, statistics, subprocess, sys, threading, time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def free_port():
    s = socket.socket(); s.bind(("127.0.0.1", 0)); p = s.getsockname()[1]; s.close(); return p


def wait_port(port, seconds=30):
    end = time.time() + seconds
    while time.time() < end:
        try:
            socket.create_connection(("127.0.0.1", port), 0.2).close(); return
        except OSError:
            time.sleep(0.1)
    sys.exit(f"console_latency: nothing listens on 127.0.0.1:{port}")


def request(port, path, rcvbuf=None):
    s = socket.socket()
    if rcvbuf: s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    s.connect(("127.0.0.1", port))
    s.sendall(f"GET {path} HTTP/1.1\r\nHost: x\r\n\r\n".encode())
    return s


def client(mode, port, stop):
    """Runs one phase's client until stop is set."""
    socks = []
    try:
        if mode == "stalled":
            socks.append(request(port, "/stream.mjpg", 2048))
            stop.wait()
        elif mode == "slow":
            s = request(port, "/stream.mjpg", 4096); socks.append(s); s.settimeout(1)
            while not stop.is_set() and s.recv(4096):
                time.sleep(0.05)
        elif mode == "watching":
            s, e = request(port, "/stream.mjpg"), request(port, "/api/events"); socks += [s, e]
            s.settimeout(0.2); e.setblocking(False)
            while not stop.is_set():
                try:
                    if not s.recv(65536): break
                except socket.timeout:
                    pass
                try: e.recv(65536)
                except BlockingIOError: pass
        else:
            stop.wait()
    except OSError:
        stop.wait()
    finally:
        for s in socks: s.close()


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("infer"); ap.add_argument("weights"); ap.add_argument("video")
    ap.add_argument("--duration", type=float, default=240); ap.add_argument("--phase", type=float, default=6)
    ap.add_argument("--threads", type=int, default=2); ap.add_argument("--conf", type=float, default=0.1)
    a = ap.parse_args()
    rtsp, web = free_port(), free_port()
    # /usr/bin/python3: the system one, with GStreamer's bindings (a python3 on PATH may lack them)
    server = subprocess.Popen(["/usr/bin/python3", os.path.join(ROOT, "tests/stream/rtsp_server.py"), a.video, str(rtsp)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wait_port(rtsp)
    infer = subprocess.Popen([a.infer, "--weights", a.weights, "--conf", str(a.conf), "--threads", str(a.threads),
                              "--source", f"rtsp://127.0.0.1:{rtsp}/landing", "--json-lines", "-",
                              "--serve", f"127.0.0.1:{web}"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    frames = []  # (arrival time, latency_ms)
    def read():
        for line in infer.stdout:
            frames.append((time.monotonic(), json.loads(line)["latency_ms"]))
    reader = threading.Thread(target=read, daemon=True); reader.start()
    wait_port(web)
    while not frames: time.sleep(0.1)  # the stream is up
    phases, order, t_end = [], ["none", "stalled", "none", "slow", "none", "watching"], time.monotonic() + a.duration
    i = 0
    while time.monotonic() < t_end:
        mode, stop = order[i % len(order)], threading.Event()
        t0 = time.monotonic()
        th = threading.Thread(target=client, args=(mode, web, stop)); th.start()
        time.sleep(a.phase)
        stop.set(); th.join()
        phases.append((mode, t0 + 1.0, time.monotonic()))
        i += 1
    infer.send_signal(2); err = infer.communicate(timeout=60)[1]; server.terminate(); server.wait()
    summary = [l for l in err.splitlines() if "frames processed" in l or "console:" in l]
    by = {}
    for mode, t0, t1 in phases:
        by.setdefault(mode, []).extend(lat for t, lat in frames if t0 <= t < t1)
    base = statistics.mean(by["none"])
    print(f"console_latency: {a.duration:.0f} s, phases of {a.phase:.0f} s, {len(phases)} phases; aerolite-infer: " +
          " / ".join(s.split("aerolite-infer: ")[-1] for s in summary))
    print("condition  frames  mean ms  p50 ms  p95 ms  mean vs none")
    for mode in ["none", "stalled", "slow", "watching"]:
        v = sorted(by.get(mode, []))
        if not v: continue
        print(f"{mode:<9} {len(v):7d} {statistics.mean(v):8.1f} {v[len(v) // 2]:7.1f} {v[int(0.95 * (len(v) - 1))]:7.1f}"
              f"  {100 * (statistics.mean(v) - base) / base:+6.1f} %")


if __name__ == "__main__":
    main()
