#!/usr/bin/env bash
# The long training campaign of the shipped model (issue 18, docs/TRAINING.md "Campaign 1"), run in
# pieces: each piece trains until it is stopped (Ctrl-C, or SIGINT from `stop`, saves a resumable
# checkpoint) and the next one continues with --resume, bit for bit.
#
#   scripts/campaign.sh data      generate the randomized training set (once; about 4 minutes on 2 cores)
#   scripts/campaign.sh start     first piece (refuses when the run folder exists: use resume)
#   scripts/campaign.sh resume    next piece, from the run folder's last checkpoint
#   scripts/campaign.sh stop      SIGINT to the running piece (it saves and exits; then resume later)
#   scripts/campaign.sh status    the last epochs of results.csv and whether a piece is running
#
# Run folders live outside the checkout (AEROLITE_RUNS, default $HOME/aerolite-runs): the checkout is
# laid anew each session. BUILD_DIR (default build) must hold a -DAEROLITE_NATIVE=ON build for speed.
# Every piece's command line and times are appended to RUN/pieces.log (copied into TRAINING.md).
set -euo pipefail
cd "$(dirname "$0")/.."

RUNS=${AEROLITE_RUNS:-$HOME/aerolite-runs}
BUILD_DIR=${BUILD_DIR:-build}
DATA=${DATA:-$RUNS/data/rand640-s100}
RUN=${RUN:-$RUNS/campaign1}
# The recipe: SPEC section 3 with run 4's changes for a two-core budget (an optimiser step per batch
# of 8, one warm-up epoch, lighter mosaic and scale jitter), on the warning system's exact input: the
# 640x640 center crop area-resized to 256 (the shipped inference size). It starts from the shipped
# model's weights (16 epochs on the single-look simulator: the features a randomized look must
# keep), not from scratch: two hours of the two-core budget are not spent learning edges again.
EPOCHS=${EPOCHS:-30}
INIT=${INIT:-models/weights/aerolite-mdnet-synth192.fp16.safetensors}
TRAIN_ARGS=(--data "$DATA" --cfg models/aerolite-mdnet.json --weights "$INIT" --crop 640 --imgsz 256 --epochs "$EPOCHS"
            --batch 8 --workers 1 --threads 2 --seed 0 --set nbs=8 --set warmup_epochs=1 --set mosaic=0.3 --set scale=0.3)

log_piece() { echo "$(date -u +%FT%TZ) $*" >> "$RUN/pieces.log"; }

# The piece runs a copy of the trainer in the run folder, so a rebuild of the checkout meanwhile
# neither fails to replace a busy executable nor changes the code under a running piece.
trainer_copy() {
  mkdir -p "$RUN/bin"
  cp -f "$BUILD_DIR/train/aerolite-train" "$RUN/bin/aerolite-train"
  echo "$RUN/bin/aerolite-train"
}

run_piece() {  # in the foreground of a nohup'ed shell: the piece survives the calling shell
  mkdir -p "$RUN"
  log_piece "start: $*"
  set +e
  "$@" >> "$RUN/train.log" 2>&1
  local rc=$?
  set -e
  log_piece "end: exit $rc"
  return $rc
}

case "${1:-}" in
  data)
    if [ -f "$DATA/annotations/instances_val.json" ]; then echo "campaign: $DATA exists"; exit 0; fi
    mkdir -p "$(dirname "$DATA")"
    "$BUILD_DIR/data/synth/aerolite-synth" still --out "$DATA" --train 8000 --val 1000 --imgsz 640 --seed 100 --workers 2
    ;;
  start)
    if [ -e "$RUN/weights" ]; then echo "campaign: $RUN already has a run: use '$0 resume'" >&2; exit 2; fi
    [ -f "$DATA/annotations/instances_train.json" ] || { echo "campaign: no data at $DATA: run '$0 data' first" >&2; exit 2; }
    mkdir -p "$RUN"
    TRAINER=$(trainer_copy)
    nohup bash -c "$(declare -f log_piece run_piece); RUN='$RUN'; run_piece '$TRAINER' $(printf "'%s' " "${TRAIN_ARGS[@]}") --out '$RUN'" \
      > /dev/null 2>&1 &
    echo "campaign: started in the background; log $RUN/train.log"
    ;;
  resume)
    [ -f "$RUN/weights/last.state.safetensors" ] || { echo "campaign: nothing to resume in $RUN" >&2; exit 2; }
    TRAINER=$(trainer_copy)
    nohup bash -c "$(declare -f log_piece run_piece); RUN='$RUN'; run_piece '$TRAINER' --resume '$RUN'" \
      > /dev/null 2>&1 &
    echo "campaign: resumed in the background; log $RUN/train.log"
    ;;
  stop)
    pkill -INT -f "aerolite-train .*$RUN" && echo "campaign: SIGINT sent; the piece saves and exits" || echo "campaign: no piece running"
    ;;
  status)
    pgrep -af "aerolite-train .*$RUN" || echo "campaign: no piece running"
    [ -f "$RUN/results.csv" ] && tail -n 5 "$RUN/results.csv" || true
    [ -f "$RUN/pieces.log" ] && tail -n 4 "$RUN/pieces.log" || true
    ;;
  *)
    sed -n '2,14p' "$0" | sed 's/^# \{0,1\}//'
    exit 2
    ;;
esac
