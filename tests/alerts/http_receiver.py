#!/usr/bin/env python3
"""Webhook receiver for the alerts integration test (standard library only).

Listens on 127.0.0.1, appends the body of every accepted POST as one line to --out, and answers 500 to the first
--fail-first requests (their bodies are not recorded) and 200 afterwards. A POST without
"Content-Type: application/json" gets 415. With --port 0 the kernel picks the port; it is printed and, with
--port-file, written to that file (atomically, so a poller never reads half a number). Exits on SIGTERM or SIGINT.
"""
import argparse
import http.server
import os
import signal
import sys


def make_handler(args, state):
    class Handler(http.server.BaseHTTPRequestHandler):
        def do_POST(self):
            length = int(self.headers.get("Content-Length") or 0)
            body = self.rfile.read(length).decode("utf-8", errors="replace")
            state["requests"] += 1
            if self.headers.get("Content-Type", "").split(";")[0].strip() != "application/json":
                return self.answer(415, "expected Content-Type: application/json")
            if state["requests"] <= args.fail_first:
                return self.answer(500, f"scripted failure {state['requests']} of {args.fail_first}")
            if "\n" in body:
                return self.answer(400, "alert body spans several lines")
            with open(args.out, "a", encoding="utf-8") as f:
                f.write(body + "\n")
            self.answer(200, "ok")

        def answer(self, status, text):
            data = text.encode()
            self.send_response(status)
            self.send_header("Content-Type", "text/plain")
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)
            print(f"http_receiver: {status} {text}", file=sys.stderr, flush=True)

        def log_message(self, fmt, *a):  # answer() logs one line per request already
            pass

    return Handler


def write_port_file(path, port):
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        f.write(f"{port}\n")
    os.replace(tmp, path)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--port", type=int, default=0, help="0: pick a free port")
    p.add_argument("--port-file", help="write the port here once listening")
    p.add_argument("--out", required=True, help="file that receives one line per accepted POST body")
    p.add_argument("--fail-first", type=int, default=0, help="answer 500 to this many requests first")
    args = p.parse_args()

    state = {"requests": 0}
    server = http.server.HTTPServer(("127.0.0.1", args.port), make_handler(args, state))
    port = server.server_address[1]
    print(port, flush=True)
    if args.port_file:
        write_port_file(args.port_file, port)

    def stop(signum, frame):
        raise SystemExit(0)

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    try:
        server.serve_forever()
    finally:
        server.server_close()


if __name__ == "__main__":
    main()
