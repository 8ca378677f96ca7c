#!/usr/bin/python3
"""The ablation table of scripts/ablate.sh: OUT/ablation.md and OUT/ablation.csv from the finished runs.

    python3 scripts/ablation_table.py OUT RUN...      (RUN: TAG or TAG_sSEED folders under OUT, TAG scaX_caX_segX)

Per run, its best epoch by fitness; with the segmentation branch on, P/R/F1/mAP50:95 of the masks, without it of
the boxes (the paper's rule). Runs of one variant (several seeds) become one row: the mean, and the spread
(min-max) when there are two or more. The paper's row for the same variant stands beside it.
"""
import json
import os
import re
import sys

# Table "Effectiveness of SCA, CA and SEG" of the paper (UAVLandData, %): (sca, ca, seg) -> P, R, F1, mAP50:95
PAPER = {
    (0, 0, 0): (85.1, 80.6, 82.7, 70.4), (1, 0, 0): (84.5, 84.3, 84.4, 76.3), (0, 1, 0): (83.4, 82.2, 82.6, 66.5),
    (0, 0, 1): (93.4, 94.1, 93.5, 85.6), (1, 1, 0): (84.2, 84.6, 84.4, 71.5), (1, 0, 1): (92.8, 95.3, 93.8, 83.4),
    (0, 1, 1): (93.7, 95.1, 94.3, 88.2), (1, 1, 1): (95.6, 98.4, 97.0, 89.7),
}
METRICS = ("P", "R", "F1", "mAP50-95")


def best_epoch(run_dir):
    path = os.path.join(run_dir, "results.json")
    try:
        epochs = json.load(open(path))["epochs"]
    except (OSError, ValueError, KeyError) as e:
        sys.exit(f"ablation_table.py: {path}: {e}")
    scored = [e for e in epochs if isinstance(e.get("fitness"), (int, float)) and e["fitness"] == e["fitness"]]
    if not scored:
        sys.exit(f"ablation_table.py: {path}: no validated epoch")
    return max(scored, key=lambda e: e["fitness"])


def main():
    if len(sys.argv) < 3:
        print(__doc__)
        return 2
    out, names = sys.argv[1], sys.argv[2:]
    groups = {}  # (sca, ca, seg) -> [(seed or None, values, best epoch)]
    for name in names:
        m = re.fullmatch(r"sca([01])_ca([01])_seg([01])(?:_s(\d+))?", name)
        if not m:
            sys.exit(f"ablation_table.py: run name '{name}' is not scaX_caX_segX[_sSEED]")
        key = tuple(int(m.group(i)) for i in (1, 2, 3))
        b = best_epoch(os.path.join(out, name))
        k = "mask_" if key[2] else ""
        groups.setdefault(key, []).append((m.group(4), [b[k + x] for x in METRICS], b["epoch"]))
    mark = lambda v: "✓" if v else "✗"
    pct = lambda v: f"{100 * v:.1f}"
    md = ["| SCA | CA | SEG | runs | P | R | F1 | mAP50:95 | from | best epochs | paper P / R / F1 / mAP50:95 |",
          "|---|---|---|---:|---:|---:|---:|---:|---|---|---|"]
    csv = ["sca,ca,seg,seed,P,R,F1,mAP50-95,map_from,best_epoch"]
    for key in sorted(groups, key=lambda k: (sum(k), k)):
        runs = groups[key]
        cells = []
        for i in range(len(METRICS)):
            vals = [r[1][i] for r in runs]
            mean = sum(vals) / len(vals)
            cells.append(pct(mean) + (f" ({pct(min(vals))}-{pct(max(vals))})" if len(vals) > 1 else ""))
        src = "masks" if key[2] else "boxes"
        paper = " / ".join(f"{v:.1f}" for v in PAPER[key])
        md.append(f"| {mark(key[0])} | {mark(key[1])} | {mark(key[2])} | {len(runs)} | " + " | ".join(cells) +
                  f" | {src} | {', '.join(str(r[2]) for r in runs)} | {paper} |")
        for seed, vals, ep in runs:
            csv.append(f"{key[0]},{key[1]},{key[2]},{seed if seed is not None else ''}," +
                       ",".join(f"{v:.4f}" for v in vals) + f",{src},{ep}")
    for name, text in (("ablation.md", "\n".join(md) + "\n"), ("ablation.csv", "\n".join(csv) + "\n")):
        path = os.path.join(out, name)
        with open(path + ".tmp", "w") as f:  # atomic: a reader never sees half a table
            f.write(text)
        os.replace(path + ".tmp", path)
    print("\n".join(md))
    print(f"\nwrote {out}/ablation.md and {out}/ablation.csv (values in %; spread = min-max over seeds)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
