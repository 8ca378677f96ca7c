#!/usr/bin/python3
"""Compare aerolite-train runs: one metric per epoch against epochs, training images seen or training
hours, as an SVG line chart and a Markdown table.

    scripts/compare_runs.py --run "run 3 (192 px)=runs/synth192r3" --run "run 4 (128 px)=runs/synth128r4" \\
        --metric mAP50 --x hours --train-images 4000 --out docs/images/training/runs_map50.svg

--run LABEL=DIR (repeatable): a run's output folder (its results.csv).
--metric: a results.csv column (mAP50, mAP50-95, mIoU, mask_mAP50-95, train/box, ...).
--x: epoch, images (epochs x --train-images) or hours (training time from each epoch's images/s;
     validation time not counted).
--target T draws a horizontal line at the goal (for example 0.9 for box mAP50).
--offset LABEL=X (repeatable) shifts that run's x by X (in the x axis' unit): a run that continued
     from another's weights, drawn where the other stopped.
Standard library only.
"""
import argparse
import csv
import html
import math
import os
import sys
import tempfile

COLOURS = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#17becf"]


def read_run(path, metric, xkind, train_images):
    csv_path = os.path.join(path, "results.csv")
    try:
        with open(csv_path, newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError as e:
        sys.exit(f"compare_runs.py: {csv_path}: {e}")
    if not rows:
        sys.exit(f"compare_runs.py: {csv_path}: no epochs")
    for key in (metric, "epoch", "img_per_s"):
        if key not in rows[0]:
            sys.exit(f"compare_runs.py: {csv_path}: no column '{key}' (columns: {', '.join(rows[0])})")
    xs, ys, hours = [], [], 0.0
    for r in rows:
        epoch = int(r["epoch"])
        ips = float(r["img_per_s"])
        if ips <= 0:
            sys.exit(f"compare_runs.py: {csv_path}: epoch {epoch} has images/s {ips}")
        hours += train_images / ips / 3600.0
        xs.append({"epoch": epoch, "images": epoch * train_images, "hours": hours}[xkind])
        ys.append(float(r[metric]))
    return xs, ys


def nice_step(span, ticks=6):
    raw = span / ticks
    mag = 10 ** math.floor(math.log10(raw))
    for m in (1, 2, 2.5, 5, 10):
        if m * mag >= raw:
            return m * mag
    return 10 * mag


def fmt(v):
    return f"{v:g}" if abs(v) >= 1e-3 or v == 0 else f"{v:.1e}"


def svg_chart(series, metric, xlabel, target):
    W, H, L, R, T, B = 720, 420, 64, 190, 20, 48
    xmax = max(max(xs) for _, xs, _ in series)
    ymax = max(max(ys) for _, _, ys in series)
    if target is not None:
        ymax = max(ymax, target)
    ymax = ymax * 1.05 if ymax > 0 else 1.0
    px = lambda x: L + (W - L - R) * x / xmax
    py = lambda y: H - B - (H - T - B) * y / ymax
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" font-family="sans-serif" font-size="12">',
           f'<rect width="{W}" height="{H}" fill="white"/>']
    xs_step, ys_step = nice_step(xmax), nice_step(ymax)
    v = 0.0
    while v <= xmax + 1e-9:
        out.append(f'<line x1="{px(v):.1f}" y1="{T}" x2="{px(v):.1f}" y2="{H - B}" stroke="#ddd"/>')
        out.append(f'<text x="{px(v):.1f}" y="{H - B + 16}" text-anchor="middle">{fmt(v)}</text>')
        v += xs_step
    v = 0.0
    while v <= ymax + 1e-9:
        out.append(f'<line x1="{L}" y1="{py(v):.1f}" x2="{W - R}" y2="{py(v):.1f}" stroke="#ddd"/>')
        out.append(f'<text x="{L - 6}" y="{py(v) + 4:.1f}" text-anchor="end">{fmt(v)}</text>')
        v += ys_step
    out.append(f'<rect x="{L}" y="{T}" width="{W - L - R}" height="{H - T - B}" fill="none" stroke="black"/>')
    out.append(f'<text x="{(L + W - R) / 2}" y="{H - 10}" text-anchor="middle">{html.escape(xlabel)}</text>')
    out.append(f'<text x="14" y="{(T + H - B) / 2}" text-anchor="middle" transform="rotate(-90 14 {(T + H - B) / 2})">'
               f'{html.escape(metric)}</text>')
    if target is not None:
        out.append(f'<line x1="{L}" y1="{py(target):.1f}" x2="{W - R}" y2="{py(target):.1f}" stroke="black" '
                   f'stroke-dasharray="6 4"/>')
        out.append(f'<text x="{L + 6}" y="{py(target) - 5:.1f}">target {fmt(target)}</text>')
    for i, (label, xs, ys) in enumerate(series):
        c = COLOURS[i % len(COLOURS)]
        pts = " ".join(f"{px(x):.1f},{py(y):.1f}" for x, y in zip(xs, ys))
        out.append(f'<polyline points="{pts}" fill="none" stroke="{c}" stroke-width="2"/>')
        for x, y in zip(xs, ys):
            out.append(f'<circle cx="{px(x):.1f}" cy="{py(y):.1f}" r="2.5" fill="{c}"/>')
        ly = T + 16 + 18 * i
        out.append(f'<line x1="{W - R + 8}" y1="{ly - 4}" x2="{W - R + 28}" y2="{ly - 4}" stroke="{c}" stroke-width="2"/>')
        out.append(f'<text x="{W - R + 32}" y="{ly}">{html.escape(label)}</text>')
    out.append("</svg>")
    return "\n".join(out) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", action="append", required=True, metavar="LABEL=DIR", help="a run's label and folder")
    ap.add_argument("--metric", default="mAP50", help="results.csv column (default mAP50)")
    ap.add_argument("--x", choices=["epoch", "images", "hours"], default="epoch", help="x axis (default epoch)")
    ap.add_argument("--train-images", type=int, default=0, help="training images per epoch (for --x images/hours)")
    ap.add_argument("--target", type=float, help="draw the goal as a dashed line")
    ap.add_argument("--offset", action="append", default=[], metavar="LABEL=X", help="shift a run's x by X")
    ap.add_argument("--out", help="SVG file to write (atomically); the Markdown table goes to stdout")
    a = ap.parse_args()
    offsets = {}
    for spec in a.offset:
        label, _, x = spec.rpartition("=")
        try:
            offsets[label] = float(x)
        except ValueError:
            sys.exit(f"compare_runs.py: --offset '{spec}': expected LABEL=NUMBER")
    if a.x != "epoch" and a.train_images <= 0:
        sys.exit("compare_runs.py: --x images/hours needs --train-images N (training images per epoch)")
    series = []
    for spec in a.run:
        if "=" not in spec:
            sys.exit(f"compare_runs.py: --run '{spec}': expected LABEL=DIR")
        label, path = spec.split("=", 1)
        xs, ys = read_run(path, a.metric, a.x, max(a.train_images, 1))
        shift = offsets.pop(label, 0.0)
        series.append((label, [x + shift for x in xs], ys))
    if offsets:
        sys.exit(f"compare_runs.py: --offset for no --run label: {', '.join(offsets)}")
    xlabel = {"epoch": "epoch", "images": "training images seen", "hours": "training hours (validation not counted)"}[a.x]
    # Markdown: one row per run, the metric at each x.
    print(f"| run | {xlabel}: {a.metric} |")
    print("|---|---|")
    for label, xs, ys in series:
        print(f"| {label} | " + ", ".join(f"{fmt(round(x, 2))}: {y:.3f}" for x, y in zip(xs, ys)) + " |")
    if a.out:
        d = os.path.dirname(os.path.abspath(a.out))
        fd, tmp = tempfile.mkstemp(dir=d, prefix=".compare_runs.")
        with os.fdopen(fd, "w") as f:
            f.write(svg_chart(series, a.metric, xlabel, a.target))
        os.chmod(tmp, 0o644)
        os.replace(tmp, a.out)


if __name__ == "__main__":
    main()
