#!/usr/bin/env bash
# The long training campaign of the shipped model (issue 18, docs/TRAINING.md "Campaign 1"), run in
# pieces: each piece trains until it is stopped (Ctrl-C, or SIGINT from `stop`, saves a resumable
# checkpoint) and the next one continues with --resume, bit for bit.
#
#   (env: RUN, DATA, INIT, EPOCHS, SET; WARMUP and LR0 for a restart from committed weights, see below)
#   scripts/campaign.sh data      generate the randomized training set (once; about 4 minutes on 2 cores)
#   scripts/campaign.sh start     first piece (refuses when the run folder exists: use resume)
#   scripts/campaign.sh resume    next piece, from the run folder's last checkpoint
#   scripts/campaign.sh stop      SIGINT to the running piece (it saves and exits; then resume later)
#   scripts/campaign.sh status    the last epochs of results.csv and whether a piece is running
#   scripts/campaign.sh snapshot  copy the curves into docs/training/<run>/ and the last EMA weights
#                                 (float16) to models/weights/campaign1-last.fp16.safetensors, to commit:
#                                 a fresh machine continues from them (INIT=... start) if the run folder is lost
#
# Run folders live outside the checkout (AEROLITE_RUNS, default $HOME/aerolite-runs): the checkout is
# laid anew each session. BUILD_DIR (default build-release: `cmake --preset release && cmake --build
# --preset release`) must hold a -DAEROLITE_NATIVE=ON build for speed. Every piece's command line,
# commit and times are appended to RUN/pieces.log (copied into TRAINING.md); the running piece's pid
# is in RUN/piece.pid, so a second start / resume on the same run is refused.
set -euo pipefail
SELF=$(realpath "$0")
cd "$(dirname "$SELF")/.."

RUNS=${AEROLITE_RUNS:-$HOME/aerolite-runs}
BUILD_DIR=${BUILD_DIR:-build-release}
DATA=${DATA:-$RUNS/data/rand640-s100}
RUN=${RUN:-$RUNS/campaign1}
# The recipe: SPEC section 3 with run 4's changes for a two-core budget (an optimiser step per batch
# of 8, one warm-up epoch, lighter mosaic and scale jitter), on the warning system's exact input: the
# 640x640 center crop area-resized to 256 (the shipped inference size). It starts from the shipped
# model's weights (16 epochs on the single-look simulator: the features a randomized look must
# keep), not from scratch: two hours of the two-core budget are not spent learning edges again.
EPOCHS=${EPOCHS:-30}
INIT=${INIT:-models/weights/aerolite-mdnet-synth192.fp16.safetensors}
# A restart from committed weights on a fresh machine (INIT=..., optimiser state lost) may skip the
# warm-up and start lower on the cosine: WARMUP=0 LR0=0.0005 (default one warm-up epoch, the recipe's lr0).
WARMUP=${WARMUP:-1}
TRAIN_ARGS=(--data "$DATA" --cfg models/aerolite-mdnet.json --weights "$INIT" --crop 640 --imgsz 256 --epochs "$EPOCHS"
            --batch 8 --workers 1 --threads 2 --seed 0 --set nbs=8 --set warmup_epochs="$WARMUP" --set mosaic=0.3 --set scale=0.3)
if [ -n "${LR0:-}" ]; then TRAIN_ARGS+=(--set lr0="$LR0"); fi
# More hyperparameters for a start: SET="randconv=0.5 mosaic=0" (space-separated key=value, each a --set)
for kv in ${SET:-}; do TRAIN_ARGS+=(--set "$kv"); done

log_piece() { echo "$(date -u +%FT%TZ) $*" >> "$RUN/pieces.log"; }

# The pid of the running piece, or nothing (a stale pid file of a finished piece is ignored).
running_pid() {
  local pid
  pid=$(cat "$RUN/piece.pid" 2>/dev/null) || return 0
  if [ -n "$pid" ] && kill -0 "$pid" 2>/dev/null && grep -q aerolite-train "/proc/$pid/cmdline" 2>/dev/null; then
    echo "$pid"
  fi
}

refuse_if_running() {
  local pid
  pid=$(running_pid)
  if [ -n "$pid" ]; then echo "campaign: a piece is already running on $RUN (pid $pid)" >&2; exit 2; fi
}

# Starts the trainer in the background (surviving this shell), logs the piece and records its pid.
launch() {
  mkdir -p "$RUN"
  log_piece "start (commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown)): $*"
  ( set +e; "$@" >> "$RUN/train.log" 2>&1; log_piece "end: exit $?" ) < /dev/null > /dev/null 2>&1 &
  disown
  sleep 1
  # the trainer is the subshell's child: find it by its parent
  local child
  child=$(pgrep -P $! -f aerolite-train || true)
  echo "${child:-$!}" > "$RUN/piece.pid"
}

# The piece runs a copy of the trainer in the run folder, so a rebuild of the checkout meanwhile
# neither fails to replace a busy executable nor changes the code under a running piece.
trainer_copy() {
  [ -x "$BUILD_DIR/train/aerolite-train" ] || { echo "campaign: no $BUILD_DIR/train/aerolite-train: build it first" >&2; exit 2; }
  mkdir -p "$RUN/bin"
  cp -f "$BUILD_DIR/train/aerolite-train" "$RUN/bin/aerolite-train.new"
  mv -f "$RUN/bin/aerolite-train.new" "$RUN/bin/aerolite-train"
  echo "$RUN/bin/aerolite-train"
}

case "${1:-}" in
  data)
    if [ -f "$DATA/annotations/instances_val.json" ]; then echo "campaign: $DATA exists"; exit 0; fi
    mkdir -p "$(dirname "$DATA")"
    "$BUILD_DIR/data/synth/aerolite-synth" still --out "$DATA" --train 8000 --val 1000 --imgsz 640 --seed 100 --workers 2
    ;;
  start)
    refuse_if_running
    if [ -e "$RUN/weights" ]; then echo "campaign: $RUN already has a run: use '$SELF resume'" >&2; exit 2; fi
    [ -f "$DATA/annotations/instances_train.json" ] || { echo "campaign: no data at $DATA: run '$SELF data' first" >&2; exit 2; }
    mkdir -p "$RUN"
    TRAINER=$(trainer_copy)
    launch "$TRAINER" "${TRAIN_ARGS[@]}" --out "$RUN"
    echo "campaign: started in the background (pid $(cat "$RUN/piece.pid")); log $RUN/train.log"
    ;;
  resume)
    refuse_if_running
    [ -f "$RUN/weights/last.state.safetensors" ] || { echo "campaign: nothing to resume in $RUN" >&2; exit 2; }
    TRAINER=$(trainer_copy)
    launch "$TRAINER" --resume "$RUN"
    echo "campaign: resumed in the background (pid $(cat "$RUN/piece.pid")); log $RUN/train.log"
    ;;
  stop)
    pid=$(running_pid)
    if [ -z "$pid" ]; then echo "campaign: no piece running on $RUN"; exit 0; fi
    kill -INT "$pid" && echo "campaign: SIGINT sent to pid $pid; the piece saves after its current batch and exits"
    ;;
  snapshot)
    [ -f "$RUN/results.csv" ] || { echo "campaign: no results in $RUN" >&2; exit 2; }
    # one folder per run folder (campaign1, campaign1b after a lost run folder, ...), so a restart
    # does not overwrite the curves of the run before it
    SNAP=docs/training/$(basename "$RUN")
    mkdir -p "$SNAP"
    cp -f "$RUN/results.csv" "$RUN/results.png" "$RUN/pieces.log" "$SNAP/"
    "$BUILD_DIR/models/aerolite-info" --weights "$RUN/weights/last.safetensors" \
      --save models/weights/campaign1-last.fp16.safetensors --fp16 --imgsz 256
    echo "campaign: snapshot in $SNAP/ and models/weights/campaign1-last.fp16.safetensors"
    ;;
  status)
    pid=$(running_pid)
    if [ -n "$pid" ]; then echo "campaign: running, pid $pid"; else echo "campaign: no piece running on $RUN"; fi
    [ -f "$RUN/results.csv" ] && tail -n 5 "$RUN/results.csv" || true
    [ -f "$RUN/pieces.log" ] && tail -n 4 "$RUN/pieces.log" || true
    ;;
  *)
    sed -n '2,19p' "$SELF" | sed 's/^# \{0,1\}//'
    exit 2
    ;;
esac
