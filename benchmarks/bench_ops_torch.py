"""PyTorch side of the op benchmark: the same shapes (op_shapes.json), the same timing rule
(median of --iters runs after one warm-up), the same JSON lines as bench_ops.

Run with Debian's interpreter: /usr/bin/python3 benchmarks/bench_ops_torch.py --threads 2
"""
import argparse
import json
import os
import statistics
import time

import torch
import torchvision


def median_ms(iters, f, setup=None):
    if setup:
        setup()
    f()
    t = []
    for _ in range(iters):
        if setup:
            setup()
        a = time.perf_counter()
        f()
        t.append((time.perf_counter() - a) * 1e3)
    return statistics.median(t)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--shapes", default=os.path.join(os.path.dirname(__file__), "op_shapes.json"))
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--iters", type=int, default=5)
    ap.add_argument("--filter", default="")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(42)
    cfg = json.load(open(a.shapes))
    for c in cfg["cases"]:
        if a.filter and a.filter not in c["name"]:
            continue
        B, C, H, W, OC, k, s, p = (c[x] for x in ("B", "C", "H", "W", "OC", "k", "s", "p"))
        OH, OW = (H + 2 * p - k) // s + 1, (W + 2 * p - k) // s + 1
        gflop = 2.0 * B * OC * OH * OW * C * k * k / 1e9
        x = torch.randn(B, C, H, W, requires_grad=True)
        w = (0.1 * torch.randn(OC, C, k, k)).requires_grad_()
        gy = torch.randn(B, OC, OH, OW)
        state = {}
        if c["op"] == "conv2d":
            def fwd():
                with torch.no_grad():
                    torch.nn.functional.conv2d(x, w, None, s, p)

            def setup():
                state["y"] = torch.nn.functional.conv2d(x, w, None, s, p)
        else:
            off = (0.5 * torch.randn(B, 2 * k * k, OH, OW)).requires_grad_()
            mask = torch.rand(B, k * k, OH, OW).requires_grad_()

            def fwd():
                with torch.no_grad():
                    torchvision.ops.deform_conv2d(x, off, w, None, (s, s), (p, p), (1, 1), mask)

            def setup():
                state["y"] = torchvision.ops.deform_conv2d(x, off, w, None, (s, s), (p, p), (1, 1), mask)

        def bwd():
            state["y"].backward(gy)

        f_ms = median_ms(a.iters, fwd)
        b_ms = median_ms(a.iters, bwd, setup)
        for pas, ms, fl in (("forward", f_ms, gflop), ("backward", b_ms, 2 * gflop)):
            print(json.dumps({"impl": "pytorch", "name": c["name"], "op": c["op"], "pass": pas,
                              "threads": a.threads, "ms": ms, "gflops": fl / (ms / 1e3)}), flush=True)


if __name__ == "__main__":
    main()
