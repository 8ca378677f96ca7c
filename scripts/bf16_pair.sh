#!/usr/bin/env bash
# The bf16 training mode against float32 (issue 16, docs/PERFORMANCE.md "bf16 training"): three equal
# runs from scratch on the same data and schedule, side by side (one thread each, so the machine is
# the same for all three): fp32 seed 0, bf16 seed 0 (the pair) and fp32 seed 1 (the spread of two
# float32 seeds, against which the pair's difference is judged).
#
#   scripts/bf16_pair.sh start    generate the data (once) and start the three runs in the background
#   scripts/bf16_pair.sh resume   continue the three runs where they stopped (next session)
#   scripts/bf16_pair.sh status   the last epoch of each run
#   scripts/bf16_pair.sh report   curves (SVG) and the table per epoch: |bf16 - fp32| against |fp32 seed 1 - fp32|
#
# Run folders outside the checkout (AEROLITE_RUNS, default $HOME/aerolite-runs); BUILD_DIR (default
# build-release) must hold a -DAEROLITE_NATIVE=ON build; EPOCHS (default 12).
set -euo pipefail
cd "$(dirname "$(realpath "$0")")/.."
RUNS=${AEROLITE_RUNS:-$HOME/aerolite-runs}
BUILD_DIR=${BUILD_DIR:-build-release}
DATA=${DATA:-$RUNS/data/synth256-s300}
OUT=${OUT:-$RUNS/bf16pair}
EPOCHS=${EPOCHS:-12}
TAGS=(fp32-s0 bf16-s0 fp32-s1)

args_of() {  # tag -> the run's aerolite-train options
  local prec=${1%-s*} seed=${1#*-s}
  echo --data "$DATA" --cfg models/aerolite-mdnet.json --crop 256 --imgsz 128 --epochs "$EPOCHS" --batch 8 \
    --workers 1 --threads 1 --seed "$seed" --set precision="$prec" --no-progress
}

launch() {  # tag, aerolite-train arguments...: in the background, surviving this shell
  local tag=$1; shift
  mkdir -p "$OUT/$tag"
  echo "$(date -u +%FT%TZ) $tag: $*" >> "$OUT/pieces.log"
  ( set +e; "$OUT/bin/aerolite-train" "$@" >> "$OUT/$tag.log" 2>&1; rc=$?; echo "$(date -u +%FT%TZ) $tag: exit $rc" >> "$OUT/pieces.log" ) \
    < /dev/null > /dev/null 2>&1 &
  disown
}

trainer_copy() {  # a copy, so a rebuild of the checkout does not change the code under the runs
  [ -x "$BUILD_DIR/train/aerolite-train" ] || { echo "bf16_pair: no $BUILD_DIR/train/aerolite-train: build it first" >&2; exit 2; }
  mkdir -p "$OUT/bin"
  cp -f "$BUILD_DIR/train/aerolite-train" "$OUT/bin/aerolite-train.new"
  mv -f "$OUT/bin/aerolite-train.new" "$OUT/bin/aerolite-train"
}

case "${1:-}" in
  start)
    if [ -e "$OUT/${TAGS[0]}/weights" ]; then echo "bf16_pair: $OUT has runs: use resume" >&2; exit 2; fi
    if [ ! -f "$DATA/annotations/instances_val.json" ]; then
      "$BUILD_DIR/data/synth/aerolite-synth" still --out "$DATA" --train 2000 --val 300 --imgsz 256 --seed 300 --workers 2
    fi
    trainer_copy
    for t in "${TAGS[@]}"; do
      # shellcheck disable=SC2046
      launch "$t" $(args_of "$t") --out "$OUT/$t"
    done
    echo "bf16_pair: three runs started in $OUT (logs $OUT/<tag>.log)"
    ;;
  resume)
    trainer_copy
    for t in "${TAGS[@]}"; do
      if [ -f "$OUT/$t/weights/last.state.safetensors" ]; then launch "$t" --resume "$OUT/$t" --no-progress; fi
    done
    ;;
  status)
    for t in "${TAGS[@]}"; do echo "$t: $(tail -n 1 "$OUT/$t/results.csv" 2>/dev/null || echo 'no epoch yet')"; done
    tail -n 6 "$OUT/pieces.log" 2>/dev/null || true
    ;;
  report)
    mkdir -p docs/images/training
    for m in mAP50 mIoU; do
      lower=$(echo "$m" | tr 'A-Z' 'a-z')
      python3 scripts/compare_runs.py --run "fp32 seed 0=$OUT/fp32-s0" --run "bf16 seed 0=$OUT/bf16-s0" \
        --run "fp32 seed 1=$OUT/fp32-s1" --metric "$m" --x epoch --out "docs/images/training/bf16_pair_$lower.svg"
    done
    python3 - "$OUT" <<'PY'
import csv, os, sys
out = sys.argv[1]
runs = {t: list(csv.DictReader(open(os.path.join(out, t, "results.csv")))) for t in ("fp32-s0", "bf16-s0", "fp32-s1")}
n = min(len(r) for r in runs.values())
print("| epoch | mAP50 fp32 s0 / bf16 s0 / fp32 s1 | mIoU fp32 s0 / bf16 s0 / fp32 s1 | img/s fp32 s0 / bf16 s0 |")
print("|---:|---|---|---|")
worst = {"mAP50": [0, 0], "mIoU": [0, 0]}
for i in range(n):
    a, b, c = (runs[t][i] for t in ("fp32-s0", "bf16-s0", "fp32-s1"))
    for m in worst:
        worst[m][0] = max(worst[m][0], abs(float(b[m]) - float(a[m])))
        worst[m][1] = max(worst[m][1], abs(float(c[m]) - float(a[m])))
    print(f"| {a['epoch']} | {float(a['mAP50']):.3f} / {float(b['mAP50']):.3f} / {float(c['mAP50']):.3f} "
          f"| {float(a['mIoU']):.3f} / {float(b['mIoU']):.3f} / {float(c['mIoU']):.3f} "
          f"| {float(a['img_per_s']):.1f} / {float(b['img_per_s']):.1f} |")
for m, (pair, spread) in worst.items():
    print(f"\n{m}: largest |bf16 - fp32| over {n} epochs {pair:.3f}, largest |fp32 seed 1 - fp32 seed 0| {spread:.3f}: "
          + ("within the seed spread" if pair <= spread else "NOT within the seed spread"))
PY
    ;;
  *)
    sed -n '2,13p' "$0" | sed 's/^# \{0,1\}//'
    exit 2
    ;;
esac
