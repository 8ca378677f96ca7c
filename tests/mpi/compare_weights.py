#!/usr/bin/python3
"""Compares two training checkpoints (weights/last.state.safetensors), standard library only.

  compare_weights.py A B WHAT TOL [--lr LR --steps K] [--expect-differ]

WHAT:
  params  the model's trainable parameters (no BN running statistics)
  model   every model tensor (parameters and BN running statistics)
  grads   the accumulated gradients not yet applied: a data-parallel checkpoint holds each rank's
          (grad.rR.NAME), compared as their sum with the other checkpoint's (grad.NAME or its ranks' sum)
Difference: per tensor max|a - b| / max|a| (relative to the tensor's largest value); with --lr and --steps,
max|a - b| / (LR * K) instead (in learning-rate steps: an Adam step moves a weight by about LR at the most).
Prints the largest difference and its tensor. Exit 0 when it is <= TOL (with --expect-differ, when it
is > TOL: the control case, showing the comparison sees a real difference), 1 otherwise.
"""
import os
import re
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "embedded"))
from embedded_tools import St  # noqa: E402  (the safetensors reader of the embedded test)


def tensors(st, what):
    """name -> list of floats of the kind asked for (gradients summed over the ranks)."""
    out = {}
    for n in st.names():
        if what == "grads":
            m = re.match(r"grad\.(?:r\d+\.)?(.*)$", n)
            if not m:
                continue
            v = st.get(n)
            out[m.group(1)] = v if m.group(1) not in out else [p + q for p, q in zip(out[m.group(1)], v)]
        elif n.startswith("model.") and not (what == "params" and ".running_" in n):
            out[n] = st.get(n)
    return out


def main(argv):
    if len(argv) < 4 or argv[2] not in ("params", "model", "grads"):
        raise SystemExit(__doc__)
    what, tol = argv[2], float(argv[3])
    a, b = tensors(St(argv[0]), what), tensors(St(argv[1]), what)
    lr_steps = None
    if "--lr" in argv:
        lr_steps = float(argv[argv.index("--lr") + 1]) * int(argv[argv.index("--steps") + 1])
    if not a:
        raise SystemExit(f"{argv[0]}: no {what}")
    if sorted(a) != sorted(b):
        raise SystemExit(f"{argv[1]}: not the same {what} as {argv[0]}")
    worst, where = 0.0, None
    for n, x in a.items():
        y = b[n]
        scale = lr_steps if lr_steps else max(max((abs(v) for v in x), default=0.0), 1e-30)
        d = max((abs(p - q) for p, q in zip(x, y)), default=0.0) / scale
        if where is None or d > worst:
            worst, where = d, n
    unit = "of LR x steps" if lr_steps else "relative to the tensor's largest value"
    print(f"{len(a)} {what}: largest difference {worst:.3g} {unit} (in {where}), tolerance {tol:g}")
    ok = worst > tol if "--expect-differ" in argv else worst <= tol
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
