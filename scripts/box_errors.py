#!/usr/bin/python3
"""Where a detector's boxes fail: recall by object size, place and shape, and what the false
positives are, from a COCO annotation file and a COCO results file (aerolite-val's predictions.json).

    scripts/box_errors.py --gt DATA/annotations/instances_val.json --pred runs/val/predictions.json
                          [--conf 0.1] [--imgsz 192]

Recall at --conf (IoU >= 0.5 with a detection of the same class scoring at least --conf), per class:
  - by box size, the square root of the box area after scaling the image's long side to --imgsz
    (the network's input size): < 16, 16-32, 32-64, >= 64 px;
  - touching the image border or not (a box cut by the frame);
  - aspect ratio above 4 or not (slivers).
Detections scoring at least --conf, matched greedily by score per image (as COCO does):
  TP (IoU >= 0.5 with a not yet matched box of its class), duplicate (IoU >= 0.5 with an already
  matched one), poorly localised (0.1 <= IoU < 0.5), wrong class (IoU >= 0.5 with another class's box),
  background (none of these).
Standard library only.
"""
import argparse
import collections
import json
import sys


def iou(a, b):
    ax, ay, aw, ah = a
    bx, by, bw, bh = b
    ix = max(0.0, min(ax + aw, bx + bw) - max(ax, bx))
    iy = max(0.0, min(ay + ah, by + bh) - max(ay, by))
    inter = ix * iy
    union = aw * ah + bw * bh - inter
    return inter / union if union > 0 else 0.0


def load(path, what):
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        sys.exit(f"box_errors.py: {what} {path}: {e}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--gt", required=True, help="COCO annotation file (instances_val.json)")
    ap.add_argument("--pred", required=True, help="COCO results file (predictions.json of aerolite-val)")
    ap.add_argument("--conf", type=float, default=0.1, help="score threshold (default 0.1)")
    ap.add_argument("--imgsz", type=int, default=640, help="network input size for the box sizes (default 640)")
    a = ap.parse_args()
    gt, pred = load(a.gt, "annotations"), load(a.pred, "predictions")
    if not isinstance(pred, list):
        sys.exit(f"box_errors.py: predictions {a.pred}: expected a JSON list of COCO results")
    images = {im["id"]: (im["width"], im["height"]) for im in gt["images"]}
    cats = {c["id"]: c["name"] for c in gt["categories"]}
    boxes = collections.defaultdict(list)
    for g in gt["annotations"]:
        boxes[g["image_id"]].append(g)
    dets = collections.defaultdict(list)
    for d in pred:
        if d["score"] >= a.conf:
            dets[d["image_id"]].append(d)

    recall = collections.defaultdict(lambda: [0, 0])  # (class, group) -> [boxes, found]
    for im, gs in boxes.items():
        w, h = images[im]
        s = a.imgsz / max(w, h)
        for g in gs:
            x, y, bw, bh = g["bbox"]
            side = (bw * bh) ** 0.5 * s
            size = "< 16 px" if side < 16 else "16-32 px" if side < 32 else "32-64 px" if side < 64 else ">= 64 px"
            border = "at the border" if x <= 1 or y <= 1 or x + bw >= w - 1 or y + bh >= h - 1 else "inside"
            shape = "aspect > 4" if max(bw / max(bh, 1e-9), bh / max(bw, 1e-9)) > 4 else "aspect <= 4"
            found = any(d["category_id"] == g["category_id"] and iou(d["bbox"], g["bbox"]) >= 0.5 for d in dets[im])
            for group in ("all", size, border, shape):
                r = recall[(cats[g["category_id"]], group)]
                r[0] += 1
                r[1] += found

    kinds = ("TP", "duplicate", "poorly localised", "wrong class", "background")
    fp = collections.defaultdict(collections.Counter)
    for im, ds in dets.items():
        matched = set()
        for d in sorted(ds, key=lambda d: -d["score"]):
            same = [(iou(d["bbox"], g["bbox"]), g["id"]) for g in boxes[im] if g["category_id"] == d["category_id"]]
            other = [iou(d["bbox"], g["bbox"]) for g in boxes[im] if g["category_id"] != d["category_id"]]
            best, gid = max(same, default=(0.0, None))
            if best >= 0.5 and gid not in matched:
                matched.add(gid)
                kind = "TP"
            elif best >= 0.5:
                kind = "duplicate"
            elif best >= 0.1:
                kind = "poorly localised"
            elif max(other, default=0.0) >= 0.5:
                kind = "wrong class"
            else:
                kind = "background"
            fp[cats.get(d["category_id"], str(d["category_id"]))][kind] += 1

    groups = ["all", "< 16 px", "16-32 px", "32-64 px", ">= 64 px", "at the border", "inside", "aspect <= 4", "aspect > 4"]
    names = [cats[c] for c in sorted(cats)]
    print(f"Recall at score >= {a.conf:g}, IoU >= 0.5 (boxes found / boxes; sizes at {a.imgsz} px):\n")
    print("| group | " + " | ".join(names) + " |")
    print("|---|" + "---:|" * len(names))
    for grp in groups:
        cells = []
        for n in names:
            tot, hit = recall.get((n, grp), (0, 0))
            cells.append(f"{hit / tot:.2f} ({hit}/{tot})" if tot else "-")
        print(f"| {grp} | " + " | ".join(cells) + " |")
    print(f"\nDetections scoring >= {a.conf:g}, greedy matching by score:\n")
    print("| class | " + " | ".join(kinds) + " |")
    print("|---|" + "---:|" * len(kinds))
    for n in names:
        print(f"| {n} | " + " | ".join(str(fp[n][k]) for k in kinds) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
