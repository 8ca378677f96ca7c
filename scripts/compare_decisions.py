#!/usr/bin/env python3
"""Per-frame warning decisions of two aerolite-warn-eval runs, compared frame by frame.

  scripts/compare_decisions.py A/warning.json B/warning.json [--min-equal 99] [--json]

Typical use: a float32 model (A) against its int8 file (B) on the same landings, the int8 issue's
">= 99 % of per-frame decisions equal" (docs/PERFORMANCE.md, "Int8 inference"). Prints one line per
landing (equal frames, and the runs of differing frames: single frames or longer stretches), then
the total and both runs' ACC / FPR / AWD. Exit status 1 when --min-equal is given and the share of
equal frames is below it, 2 when the runs cannot be compared (another landing set, another frame
count, a file that is not a warn-eval warning.json).
"""
import argparse
import json
import sys


def load(path):
    try:
        with open(path) as f:
            j = json.load(f)
    except (OSError, ValueError) as e:
        fail(f"cannot read {path}: {e}")
    if not isinstance(j, dict) or not isinstance(j.get("decisions"), dict) or "offline" not in j:
        fail(f"{path} has no 'decisions' / 'offline' (not an aerolite-warn-eval warning.json)")
    return j


def fail(msg):
    """The runs cannot be compared: exit status 2 (1 is --min-equal's)."""
    print(f"compare_decisions.py: {msg}", file=sys.stderr)
    sys.exit(2)


def runs_of(diff):
    """Lengths of the runs of consecutive differing frames."""
    runs, n = [], 0
    for d in diff:
        if d:
            n += 1
        elif n:
            runs.append(n)
            n = 0
    if n:
        runs.append(n)
    return runs


def summary(j):
    o = j["offline"].get("overall", j["offline"])
    return {"acc": o.get("acc"), "fpr": o.get("fpr"), "awd_s": j["offline"].get("awd_s")}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--min-equal", type=float, default=None, help="exit 1 below this share of equal frames (%%)")
    ap.add_argument("--json", action="store_true", help="also one JSON line with the figures")
    args = ap.parse_args()
    a, b = load(args.a), load(args.b)
    da, db = a["decisions"], b["decisions"]
    if sorted(da) != sorted(db):
        print(f"compare_decisions.py: the runs cover other landings: {sorted(set(da) ^ set(db))}", file=sys.stderr)
        return 2
    total = equal = 0
    all_runs = []
    for name in sorted(da):
        x, y = da[name], db[name]
        if len(x) != len(y):
            print(f"compare_decisions.py: {name} has {len(x)} frames in {args.a}, {len(y)} in {args.b}", file=sys.stderr)
            return 2
        diff = [p != q for p, q in zip(x, y)]
        runs = runs_of(diff)
        all_runs += runs
        total += len(x)
        equal += len(x) - sum(diff)
        print(f"{name}: {len(x) - sum(diff)}/{len(x)} equal ({100.0 * (len(x) - sum(diff)) / max(1, len(x)):.2f} %)"
              + (f", differing runs of {runs}" if runs else ""))
    share = 100.0 * equal / max(1, total)
    singles = sum(1 for r in all_runs if r == 1)
    print(f"all: {equal}/{total} equal ({share:.2f} %); {len(all_runs)} differing runs, {singles} of one frame")
    for tag, j, path in (("A", a, args.a), ("B", b, args.b)):
        s = summary(j)
        fmt = lambda v, k: "-" if v is None else (f"{100 * v:.1f} %" if k != "awd_s" else f"{v:.2f} s")
        print(f"{tag} {path}: ACC {fmt(s['acc'], 'acc')}, FPR {fmt(s['fpr'], 'fpr')}, AWD {fmt(s['awd_s'], 'awd_s')}")
    if args.json:
        print(json.dumps({"frames": total, "equal": equal, "equal_pct": share, "differing_runs": len(all_runs),
                          "a": summary(a), "b": summary(b)}))
    if args.min_equal is not None and share < args.min_equal:
        print(f"compare_decisions.py: {share:.2f} % equal, below --min-equal {args.min_equal}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
