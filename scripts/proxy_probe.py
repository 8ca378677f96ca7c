#!/usr/bin/python3
"""Re-encode a COCO set (images + annotations.json, e.g. one made by foreign_render.py) with one change, so a
validation on it tests one hypothesis of why a model does not carry over to another renderer.

  proxy_probe.py --src DIR --out DIR --mode MODE [--k K] [--seed S]

Modes (labels stay exact in every mode):
  zoomout    K x K frames, each scaled by 1/K, tiled into one frame: every object K times smaller
             (tests whether the objects' size in pixels is the gap)
  mottle-ground, mottle-objects, mottle-all
             multiply the ground / the labelled objects / everything by a smooth random mottling field
             (tests whether the model keys on texture: session 15 found "grainy = ground")
  flat-objects
             replace every labelled object's pixels by its own median colour, keeping a soft shading
             (tests whether the model needs texture inside an object to find it)

Needs python3-numpy and python3-pil (Debian), like foreign_render.py; not a CTest test.
"""
import argparse
import json
import os
import sys

try:
    import numpy as np
    from PIL import Image, ImageDraw, ImageFilter
except ImportError:  # pyenv's python3 lacks numpy: use Debian's
    if sys.executable != "/usr/bin/python3" and os.path.exists("/usr/bin/python3"):
        os.execv("/usr/bin/python3", ["/usr/bin/python3"] + sys.argv)
    raise SystemExit("proxy_probe.py: needs numpy and PIL (apt install python3-numpy python3-pil)")

MODES = ["zoomout", "mottle-ground", "mottle-objects", "mottle-all", "flat-objects"]


def load_set(src):
    path = os.path.join(src, "annotations.json")
    try:
        with open(path) as f:
            coco = json.load(f)
    except (OSError, ValueError) as e:
        raise SystemExit(f"proxy_probe.py: cannot read {path}: {e}")
    by_img = {im["id"]: [] for im in coco["images"]}
    for a in coco["annotations"]:
        if a["image_id"] not in by_img:
            raise SystemExit(f"proxy_probe.py: {path}: annotation {a['id']} names image {a['image_id']}, not in 'images'")
        by_img[a["image_id"]].append(a)
    return coco, by_img


def read_image(src, im):
    path = os.path.join(src, "images", im["file_name"])
    try:
        return np.asarray(Image.open(path).convert("RGB"), dtype=np.float32)
    except OSError as e:
        raise SystemExit(f"proxy_probe.py: cannot read image {path}: {e}")


def object_mask(anns, w, h, cats=None):
    m = Image.new("L", (w, h), 0)
    d = ImageDraw.Draw(m)
    for a in anns:
        if cats is not None and a["category_id"] not in cats:
            continue
        for poly in a["segmentation"]:
            if len(poly) >= 6:
                d.polygon([(poly[i], poly[i + 1]) for i in range(0, len(poly), 2)], fill=255)
    return np.asarray(m, dtype=np.float32) / 255.0


def mottle_field(rng, w, h):
    """A smooth multiplicative field around 1: three octaves of blurred noise, +-25 % at most."""
    f = np.zeros((h, w), np.float32)
    for cell, amp in ((64, 0.5), (16, 0.3), (4, 0.2)):
        g = rng.standard_normal((h // cell + 2, w // cell + 2)).astype(np.float32)
        up = Image.fromarray(g).resize((w + 2 * cell, h + 2 * cell), Image.BICUBIC)
        f += amp * np.asarray(up, np.float32)[cell:cell + h, cell:cell + w]
    return 1.0 + 0.25 * np.clip(f / 1.5, -1, 1)


def flatten(img, anns):
    out = img.copy()
    h, w = img.shape[:2]
    blur = np.asarray(Image.fromarray(img.astype(np.uint8)).filter(ImageFilter.GaussianBlur(12)), np.float32)
    for a in anns:
        m = object_mask([a], w, h) > 0.5
        if m.sum() < 4:
            continue
        med = np.median(img[m], axis=0)
        shade = blur[m].mean(axis=1, keepdims=True) / max(1.0, blur[m].mean())
        out[m] = np.clip(med * shade, 0, 255)
    return out


def save(out_dir, name, img):
    tmp = os.path.join(out_dir, "images", "." + name + ".tmp.jpg")
    Image.fromarray(np.clip(img, 0, 255).astype(np.uint8)).save(tmp, quality=92)
    os.replace(tmp, os.path.join(out_dir, "images", name))


def shift_ann(a, s, dx, dy, new_id, img_id):
    seg = [[(v * s + (dx if i % 2 == 0 else dy)) for i, v in enumerate(p)] for p in a["segmentation"]]
    x, y, bw, bh = a["bbox"]
    return {"category_id": a["category_id"], "segmentation": [[round(v, 2) for v in p] for p in seg],
            "bbox": [round(x * s + dx, 2), round(y * s + dy, 2), round(bw * s, 2), round(bh * s, 2)],
            "area": a["area"] * s * s, "iscrowd": 0, "id": new_id, "image_id": img_id}


def run_zoomout(src, out, coco, by_img, k):
    ims = coco["images"]
    images, anns = [], []
    for t in range(len(ims) // (k * k)):
        group = ims[t * k * k:(t + 1) * k * k]
        w, h = group[0]["width"], group[0]["height"]
        canvas = np.zeros((h, w, 3), np.float32)
        tw, th = w // k, h // k
        for j, im in enumerate(group):
            img = Image.fromarray(read_image(src, im).astype(np.uint8)).resize((tw, th), Image.LANCZOS)
            dx, dy = (j % k) * tw, (j // k) * th
            canvas[dy:dy + th, dx:dx + tw] = np.asarray(img, np.float32)
            for a in by_img[im["id"]]:
                anns.append(shift_ann(a, tw / w, dx, dy, len(anns) + 1, t + 1))
        name = f"{t:06d}.jpg"
        save(out, name, canvas)
        images.append({"id": t + 1, "file_name": name, "width": w, "height": h})
    return images, anns


def run_per_image(src, out, coco, by_img, mode, rng):
    for im in coco["images"]:
        img = read_image(src, im)
        h, w = img.shape[:2]
        anns = by_img[im["id"]]
        if mode == "flat-objects":
            img = flatten(img, anns)
        else:
            f = mottle_field(rng, w, h)
            obj = object_mask(anns, w, h)
            sel = {"mottle-ground": 1.0 - obj, "mottle-objects": obj, "mottle-all": np.ones_like(obj)}[mode]
            img = img * (1.0 + (f - 1.0) * sel)[..., None]
        save(out, im["file_name"], img)
    return coco["images"], coco["annotations"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--src", required=True, help="a folder with images/ and annotations.json")
    ap.add_argument("--out", required=True, help="the output folder (images/ and annotations.json)")
    ap.add_argument("--mode", required=True, choices=MODES)
    ap.add_argument("--k", type=int, default=2, help="zoomout: frames per side (default 2)")
    ap.add_argument("--seed", type=int, default=0, help="the mottling's random seed (default 0)")
    args = ap.parse_args(argv)
    if args.k < 2:
        raise SystemExit("proxy_probe.py: --k must be 2 or more")
    coco, by_img = load_set(args.src)
    os.makedirs(os.path.join(args.out, "images"), exist_ok=True)
    if args.mode == "zoomout":
        images, anns = run_zoomout(args.src, args.out, coco, by_img, args.k)
    else:
        images, anns = run_per_image(args.src, args.out, coco, by_img, args.mode, np.random.default_rng(args.seed))
    res = dict(coco, images=images, annotations=anns)
    res["info"] = dict(coco.get("info", {}), probe=f"{args.mode} k={args.k} seed={args.seed} of {args.src}")
    tmp = os.path.join(args.out, ".annotations.json.tmp")
    with open(tmp, "w") as f:
        json.dump(res, f)
    os.replace(tmp, os.path.join(args.out, "annotations.json"))
    print(f"proxy_probe.py: {args.mode}: {len(images)} images, {len(anns)} labels in {args.out}")


if __name__ == "__main__":
    main()
