#!/usr/bin/env bash
# Trains SCA/CA/SEG combinations of the paper's ablation table and writes it as Markdown and CSV, next to
# the paper's figures.
#   scripts/ablate.sh --data DATA [--cfg models/aerolite-mdnet.json] [--out runs/ablate]
#                     [--variants all|full,baseline|sca1_ca0_seg1,...] [--seeds 0[,1,...]] [aerolite-train options...]
# --variants: the combinations to train (default all 8; `full` = sca1_ca1_seg1, `baseline` = sca0_ca0_seg0).
# --seeds: one run per variant and seed, in TAG_sSEED (without --seeds: seed 0, in TAG); with two or more,
# the table gives the mean and the spread (min-max) over the seeds, so a difference can be told from seed
# noise. Runs of one seed each can go side by side (two calls, --seeds 0 and --seeds 1), then a call with
# --seeds 0,1 finds them done and writes the table of both.
# Every other option goes to each aerolite-train run (e.g. --epochs 10 --imgsz 128 --batch 8).
# Following the paper, with the segmentation branch on, P/R/F1/mAP50:95 come from the segmentation
# masks; without it, from the boxes; each run's best epoch (by fitness on its validation set) is reported.
# A run that already finished is not trained again; an interrupted one is resumed.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA="" CFG="models/aerolite-mdnet.json" OUT="runs/ablate" BUILD="${BUILD_DIR:-build}" VARIANTS="all" SEEDS=""
EXTRA=()
while (($#)); do
  case "$1" in
    --data) DATA="$2"; shift 2 ;;
    --cfg) CFG="$2"; shift 2 ;;
    --out) OUT="$2"; shift 2 ;;
    --variants) VARIANTS="$2"; shift 2 ;;
    --seeds) SEEDS="$2"; shift 2 ;;
    --seed) echo "ablate.sh: use --seeds LIST (one run per seed)" >&2; exit 2 ;;
    -h|--help) sed -n 2,14p "$0"; exit 0 ;;
    *) EXTRA+=("$1"); shift ;;
  esac
done
[[ -n "$DATA" ]] || { echo "ablate.sh: --data is required" >&2; exit 2; }
TRAIN="$BUILD/train/aerolite-train"
[[ -x "$TRAIN" ]] || { echo "ablate.sh: $TRAIN not built (run scripts/test.sh or cmake --build $BUILD)" >&2; exit 2; }
ALL=()
for sca in 1 0; do for ca in 1 0; do for seg in 1 0; do ALL+=("sca${sca}_ca${ca}_seg${seg}"); done; done; done
TAGS=()
IFS=, read -r -a asked <<< "$VARIANTS"
for v in "${asked[@]}"; do
  case "$v" in
    all) TAGS+=("${ALL[@]}") ;;
    full) TAGS+=(sca1_ca1_seg1) ;;
    baseline) TAGS+=(sca0_ca0_seg0) ;;
    sca[01]_ca[01]_seg[01]) TAGS+=("$v") ;;
    *) echo "ablate.sh: --variants: unknown variant '$v' (all, full, baseline or scaX_caX_segX with X 0 or 1)" >&2; exit 2 ;;
  esac
done
IFS=, read -r -a SEED_LIST <<< "${SEEDS:-0}"
for s in "${SEED_LIST[@]}"; do
  [[ "$s" =~ ^[0-9]+$ ]] || { echo "ablate.sh: --seeds: '$s' is not a non-negative integer" >&2; exit 2; }
done
mkdir -p "$OUT"
RUNS=()
for tag in "${TAGS[@]}"; do
  python3 - "$CFG" "$OUT/$tag.json" "$tag" <<'PY'
import json, os, sys
c = json.load(open(sys.argv[1]))
t = sys.argv[3]  # scaX_caX_segX
c["sca"], c["ca"], c["seg"] = (t[3] == "1", t[7] == "1", t[12] == "1")
tmp = f"{sys.argv[2]}.{os.getpid()}.tmp"  # atomic: a call side by side may be reading it
json.dump(c, open(tmp, "w"), indent=2)
os.replace(tmp, sys.argv[2])
PY
  for seed in "${SEED_LIST[@]}"; do
    # without --seeds the run folder of earlier versions of this script (TAG); with it TAG_sSEED
    name=$tag; [[ -n "$SEEDS" ]] && name="${tag}_s$seed"
    run="$OUT/$name"
    RUNS+=("$name")
    if python3 scripts/run_finished.py "$run"; then
      echo "== $name: done already"; continue
    fi
    echo "== $name"
    if [[ -f "$run/weights/last.state.safetensors" ]]; then
      "$TRAIN" --resume "$run"
    else
      "$TRAIN" --data "$DATA" --cfg "$OUT/$tag.json" --out "$run" --seed "$seed" "${EXTRA[@]}"
    fi
  done
done
python3 scripts/ablation_table.py "$OUT" "${RUNS[@]}"
