#!/usr/bin/env bash
# Held-out-family protocol (issue 17): how much of its accuracy a model trained on aerolite-synth
# keeps on a look it has never seen.
#   scripts/sim2real.sh --holdout KEY=VALUE [--exclude KEY=VALUE]... [--train N] [--val N] [--frame PX]
#                       [--seed N] [--out DIR] [--cfg MODEL.json]
#                       [aerolite-train options, e.g. --epochs 30 --imgsz 320 --batch 8]
#   KEY=VALUE as aerolite-synth --holdout: roof=pitched, nest=hangar, marker=aruco+apriltag, ground=snow...
#   --exclude (repeatable) keeps a value out of every split, e.g. a look too close to the held-out one:
#   --holdout marker=aztec --exclude marker=rings (the ring target at sides 9/13 is the Aztec bullseye).
# 1. OUT/heldout: aerolite-synth still --holdout KEY=VALUE (train split without the value, val split
#    with only it);
# 2. OUT/infamily: aerolite-synth still --exclude KEY=VALUE --train 0 (a val split of the training look,
#    another seed);
# 3. trains on OUT/heldout's train split (model selection on the in-family val split, so the held-out
#    one is never looked at), validates the best weights on both val splits with aerolite-val;
# 4. prints mAP50 and mIoU on both and the share kept (held-out / in-family), also in OUT/sim2real.json.
# Defaults: 2000 train / 400 val images, frames of --imgsz px (default 320), 30 epochs. A dataset or a
# finished run that exists already is reused; an interrupted run (Ctrl-C, the end of a session) is resumed.
#   scripts/sim2real.sh --report OUT [OUT...]   a Markdown table of finished runs' sim2real.json
set -euo pipefail
cd "$(dirname "$0")/.."
if [[ "${1:-}" == "--report" ]]; then
  shift
  (($#)) || { echo "sim2real.sh --report: give the runs' --out folders" >&2; exit 2; }
  exec python3 - "$@" <<'PY'
import json, os, sys
print("| held out | in-family mAP50 | held-out mAP50 | kept | in-family mIoU | held-out mIoU | kept | goal (>= 90 % both) |")
print("|---|---:|---:|---:|---:|---:|---:|---|")
runs = []
for out in sys.argv[1:]:
    path = os.path.join(out, "sim2real.json")
    if not os.path.isfile(path):
        sys.exit(f"sim2real.sh --report: {path}: no such file (is the run finished?)")
    r = json.load(open(path))
    k = r["kept"]
    pct = lambda x: "n/a" if x is None else f"{100 * x:.1f} %"
    met = k["mAP50"] is not None and k["mIoU"] is not None and k["mAP50"] >= 0.9 and k["mIoU"] >= 0.9
    label = f"`{r['holdout']}`" + "".join(f" (without `{e}`)" for e in r.get("exclude", []))
    print(f"| {label} | {r['infamily']['mAP50']:.3f} | {r['heldout']['mAP50']:.3f} | {pct(k['mAP50'])} | "
          f"{r['infamily']['mIoU']:.3f} | {r['heldout']['mIoU']:.3f} | {pct(k['mIoU'])} | {'met' if met else '**NOT met**'} |")
    runs.append(r)
per = [r for r in runs if "AP50" in r["infamily"] and "AP50" in r["heldout"]]
if per:  # per class: box AP50 / mask IoU, in-family -> held-out
    names = list(per[0]["infamily"]["IoU"])
    print("\n| held out | " + " | ".join(names) + " |")
    print("|---|" + "---|" * len(names))
    f = lambda s, c: f"{s['AP50'].get(c, 0):.3f} / {s['IoU'].get(c, 0):.3f}"
    for r in per:
        print(f"| `{r['holdout']}` | " + " | ".join(f"{f(r['infamily'], c)} -> {f(r['heldout'], c)}" for c in names) + " |")
PY
fi
HOLDOUT="" EXCLUDE=() NTRAIN=2000 NVAL=400 FRAME="" SEED=1 OUT="" CFG="models/aerolite-mdnet.json" BUILD="${BUILD_DIR:-build}"
IMGSZ=320 EPOCHS=30
EXTRA=()
while (($#)); do
  case "$1" in
    --holdout) HOLDOUT="$2"; shift 2 ;;
    --exclude) EXCLUDE+=(--exclude "$2"); shift 2 ;;
    --train) NTRAIN="$2"; shift 2 ;;
    --val) NVAL="$2"; shift 2 ;;
    --frame) FRAME="$2"; shift 2 ;;
    --seed) SEED="$2"; shift 2 ;;
    --out) OUT="$2"; shift 2 ;;
    --cfg) CFG="$2"; shift 2 ;;
    --imgsz) IMGSZ="$2"; shift 2 ;;
    --epochs) EPOCHS="$2"; shift 2 ;;
    -h|--help) sed -n 2,19p "$0"; exit 0 ;;
    *) EXTRA+=("$1"); shift ;;
  esac
done
[[ -n "$HOLDOUT" ]] || { echo "sim2real.sh: --holdout KEY=VALUE is required (e.g. roof=pitched)" >&2; exit 2; }
FRAME="${FRAME:-$IMGSZ}"
OUT="${OUT:-runs/sim2real/${HOLDOUT//[=+]/_}}"
SYNTH="$BUILD/data/synth/aerolite-synth" TRAIN="$BUILD/train/aerolite-train" VAL="$BUILD/train/aerolite-val"
for t in "$SYNTH" "$TRAIN" "$VAL"; do
  [[ -x "$t" ]] || { echo "sim2real.sh: $t not built (cmake --build $BUILD --target aerolite-synth aerolite-train aerolite-val)" >&2; exit 2; }
done
mkdir -p "$OUT"

# $1 directory, then aerolite-synth still options; skipped when the annotations exist already.
generate() {
  local dir="$1"; shift
  if [[ -f "$dir/annotations/instances_val.json" && -f "$dir/annotations/instances_train.json" ]]; then
    echo "== $dir: generated already"; return
  fi
  echo "== generating $dir"
  "$SYNTH" still --out "$dir" --imgsz "$FRAME" --quiet "$@" > "$dir.summary.json"
}
generate "$OUT/heldout" --holdout "$HOLDOUT" "${EXCLUDE[@]}" --train "$NTRAIN" --val "$NVAL" --seed "$SEED"
generate "$OUT/infamily" --exclude "$HOLDOUT" "${EXCLUDE[@]}" --train 0 --val "$NVAL" --seed "$((SEED + 1000))"

# paths relative to the JSON file (aerolite-train's rule)
cat > "$OUT/data.json" <<EOF
{"train": {"annotations": "heldout/annotations/instances_train.json", "images": "heldout/images/train"},
 "val": {"annotations": "infamily/annotations/instances_val.json", "images": "infamily/images/val"}}
EOF
RUN="$OUT/train"
if python3 scripts/run_finished.py "$RUN"; then
  echo "== $RUN: trained already"
elif [[ -f "$RUN/weights/last.state.safetensors" ]]; then
  echo "== resuming $RUN (an earlier call was interrupted)"
  "$TRAIN" --resume "$RUN" --no-progress
else
  echo "== training $RUN"
  "$TRAIN" --data "$OUT/data.json" --cfg "$CFG" --imgsz "$IMGSZ" --epochs "$EPOCHS" --out "$RUN" --no-progress "${EXTRA[@]}"
fi

for split in infamily heldout; do
  echo "== validating on the $split val split"
  "$VAL" --weights "$RUN/weights/best.safetensors" --coco "$OUT/$split/annotations/instances_val.json" \
    --images "$OUT/$split/images/val" --imgsz "$IMGSZ" --out "$OUT/val_$split"
done

python3 - "$OUT" "$HOLDOUT" "${EXCLUDE[@]}" <<'PY'
import json, os, sys
out, holdout = sys.argv[1], sys.argv[2]
exclude = sys.argv[4::2]  # the values of the "--exclude V" pairs
m = {s: json.load(open(f"{out}/val_{s}/metrics.json")) for s in ("infamily", "heldout")}
def kept(key):  # None (JSON null, printed n/a) when the in-family value is 0
    a, b = m["infamily"][key], m["heldout"][key]
    return b / a if a > 0 else None
def split(s):  # the means, and per class box AP50 and mask IoU (the held-out class is where the loss shows)
    x = m[s]
    r = {"mAP50": x["mAP50"], "mIoU": x["mIoU"], "images": x["images"]}
    if "AP50_per_class" in x:
        r["AP50"] = x["AP50_per_class"]
        r["IoU"] = dict(zip(x["classes"], x["IoU"]))
    return r
res = {"holdout": holdout, "exclude": exclude, "infamily": split("infamily"), "heldout": split("heldout"),
       "kept": {"mAP50": kept("mAP50"), "mIoU": kept("mIoU")}}
tmp = f"{out}/.sim2real.json.tmp"
json.dump(res, open(tmp, "w"), indent=1)
os.replace(tmp, f"{out}/sim2real.json")
def pct(x):
    return "n/a" if x is None else f"{100 * x:.1f} %"
print(f"sim2real {holdout}{''.join(' without ' + e for e in exclude)}:  in-family mAP50 {res['infamily']['mAP50']:.3f} mIoU {res['infamily']['mIoU']:.3f}  |  "
      f"held-out mAP50 {res['heldout']['mAP50']:.3f} mIoU {res['heldout']['mIoU']:.3f}  |  "
      f"kept mAP50 {pct(res['kept']['mAP50'])}  mIoU {pct(res['kept']['mIoU'])}")
PY
