#!/usr/bin/env bash
# The bf16 training mode against float32 (issue 16, docs/PERFORMANCE.md "bf16 training"): equal runs
# from scratch on the same data and schedule: fp32 and bf16 with seed 0 (the pair), fp32 and bf16
# with seed 1 (the spread of two seeds, against which the pair's difference is judged). A run's
# values do not depend on its thread count, so THREADS (default 1: the runs side by side share the
# machine alike) changes only the time.
#
#   scripts/bf16_pair.sh start [TAG...]  generate the data (once) and start the runs not started yet
#                                        (default all: fp32-s0 bf16-s0 fp32-s1 bf16-s1) in the background
#   scripts/bf16_pair.sh resume   continue the runs where they stopped (next session)
#   scripts/bf16_pair.sh status   the last epoch of each run
#   scripts/bf16_pair.sh report   curves (SVG) and the table per epoch, and the last three epochs' means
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
THREADS=${THREADS:-1}
TAGS=(fp32-s0 bf16-s0 fp32-s1 bf16-s1)

args_of() {  # tag -> the run's aerolite-train options
  local prec=${1%-s*} seed=${1#*-s}
  echo --data "$DATA" --cfg models/aerolite-mdnet.json --crop 256 --imgsz 128 --epochs "$EPOCHS" --batch 8 \
    --workers 1 --threads "$THREADS" --seed "$seed" --set precision="$prec" --no-progress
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
    shift
    [ $# -gt 0 ] && TAGS=("$@")
    if [ ! -f "$DATA/annotations/instances_val.json" ]; then
      "$BUILD_DIR/data/synth/aerolite-synth" still --out "$DATA" --train 2000 --val 300 --imgsz 256 --seed 300 --workers 2
    fi
    trainer_copy
    for t in "${TAGS[@]}"; do
      if [ -e "$OUT/$t/weights" ]; then echo "bf16_pair: $t exists (resume continues it)"; continue; fi
      # shellcheck disable=SC2046
      launch "$t" $(args_of "$t") --out "$OUT/$t"
      echo "bf16_pair: $t started in $OUT/$t (log $OUT/$t.log)"
    done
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
    runs=()
    for t in "${TAGS[@]}"; do [ -f "$OUT/$t/results.csv" ] && runs+=(--run "${t%-s*} seed ${t#*-s}=$OUT/$t"); done
    for m in mAP50 mIoU; do
      lower=$(echo "$m" | tr 'A-Z' 'a-z')
      python3 scripts/compare_runs.py "${runs[@]}" --metric "$m" --x epoch --out "docs/images/training/bf16_pair_$lower.svg"
    done
    python3 - "$OUT" <<'PY'
import csv, os, sys
out = sys.argv[1]
tags = [t for t in ("fp32-s0", "bf16-s0", "fp32-s1", "bf16-s1") if os.path.exists(os.path.join(out, t, "results.csv"))]
runs = {t: list(csv.DictReader(open(os.path.join(out, t, "results.csv")))) for t in tags}
n = min(len(r) for r in runs.values())
names = " / ".join(tags)
print(f"| epoch | mAP50 {names} | mIoU {names} |")
print("|---:|---|---|")
for i in range(n):
    row = [runs[t][i] for t in tags]
    print(f"| {row[0]['epoch']} | " + " / ".join(f"{float(r['mAP50']):.3f}" for r in row) + " | "
          + " / ".join(f"{float(r['mIoU']):.3f}" for r in row) + " |")
# the last three epochs' mean of each run: the end of the curve, less noisy than one epoch
print("\nmean of the last three epochs:")
for m in ("mAP50", "mIoU"):
    means = {t: sum(float(r[m]) for r in runs[t][n - 3:n]) / 3 for t in tags}
    print(f"  {m}: " + ", ".join(f"{t} {v:.3f}" for t, v in means.items()))
    fp = [means[t] for t in tags if t.startswith("fp32")]
    bf = [means[t] for t in tags if t.startswith("bf16")]
    if len(fp) == 2 and bf:
        lo, hi = min(fp), max(fp)
        inside = all(lo - (hi - lo) <= v <= hi + (hi - lo) for v in bf)
        print(f"    fp32 seeds {lo:.3f}-{hi:.3f} (spread {hi - lo:.3f}); bf16 "
              + ", ".join(f"{v:.3f}" for v in bf) + (": within" if inside else ": NOT within")
              + " the fp32 range widened by its spread")
PY
    ;;
  *)
    sed -n '2,13p' "$0" | sed 's/^# \{0,1\}//'
    exit 2
    ;;
esac
