#!/usr/bin/env bash
# The main job in one command, from a fresh Debian 12 machine: installs what is needed, builds the
# three tools it uses, simulates a few UAV landings (some of them deviating), runs the warning
# system on them with the shipped weights (alerts printed as they fire), and prints the AWD / ACC /
# FPR table. Annotated videos, plots and the tables are written to $OUT (default runs/main-job).
#
# Environment: OUT, LANDINGS (default 3), SEED (default 13: one clean landing, two deviating), FPS (default 10), WEIGHTS, BUILD_DIR,
# JOBS. Measured from a fresh clone on 2 idle cores, packages already installed: 252 s (build 109 s, rendering
# 34 s, warning system 108 s at ~107 ms per frame); a fresh machine adds the package installation.
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
OUT=${OUT:-$ROOT/runs/main-job}
LANDINGS=${LANDINGS:-3}
SEED=${SEED:-13}
FPS=${FPS:-10}
WEIGHTS=${WEIGHTS:-$ROOT/models/weights/aerolite-mdnet-rand256.fp16.safetensors}
# Score threshold for detections (and for the decision): the shipped model's scores are low (focal loss,
# a short training), at the tools' default 0.25 it recognises too little; 0.1 measured better than 0.2 for
# aerolite-mdnet-rand256 on 10 landings that are not these (seed 29: ACC 90.9 % against 85.8 %).
CONF=${CONF:-0.1}
BUILD_DIR=${BUILD_DIR:-$ROOT/build-main}
JOBS=${JOBS:-$(nproc)}
start=$(date +%s)
step() { echo; echo "== [$(( $(date +%s) - start )) s] $*"; }

[[ -f "$WEIGHTS" ]] || { echo "main-job: weights $WEIGHTS not found" >&2; exit 1; }

step "set-up (the Debian packages the main job builds with; a no-op when present)"
bash "$ROOT/scripts/setup.sh" --main

step "build (Release, this machine's ISA): aerolite-synth, aerolite-infer, aerolite-warn-eval -> $BUILD_DIR"
mkdir -p "$BUILD_DIR"
cmake -S "$ROOT" -B "$BUILD_DIR" -DCMAKE_BUILD_TYPE=Release -DAEROLITE_NATIVE=ON \
  -DAEROLITE_BUILD_TESTS=OFF -DAEROLITE_BUILD_BENCHMARKS=OFF > "$BUILD_DIR/aerolite-configure.log" 2>&1 ||
  { cat "$BUILD_DIR/aerolite-configure.log"; exit 1; }
cmake --build "$BUILD_DIR" -j "$JOBS" --target aerolite-synth aerolite-infer aerolite-warn-eval 2>&1 |
  grep -E "error|Built target aerolite-(synth|infer|warn-eval)$" || true
for t in data/synth/aerolite-synth infer/aerolite-infer infer/aerolite-warn-eval; do
  [[ -x "$BUILD_DIR/$t" ]] || { echo "main-job: build failed ($t missing); rerun: cmake --build $BUILD_DIR" >&2; exit 1; }
done

step "simulate $LANDINGS landings at $FPS fps, 1280x720 (seed $SEED; about two thirds deviate) -> $OUT/landings"
rm -rf "$OUT/landings"
"$BUILD_DIR/data/synth/aerolite-synth" landing --out "$OUT/landings" --videos "$LANDINGS" --fps "$FPS" \
  --deviate-share 0.67 --seed "$SEED" --quiet
/usr/bin/python3 - "$OUT/landings/landings.json" <<'EOF'
import json, sys
for l in json.load(open(sys.argv[1]))["landings"]:
    what = f"deviates from {l['deviation_time']:.2f} s ({l['cause']})" if l["deviating"] else "lands on target"
    print(f"  {l['video']}: {l['num_frames']} frames, {l['duration']:.1f} s, {l['scene']['type']} scene, {l['lighting']}: {what}")
EOF

step "warning system on every frame (640x640 center crop -> model), alerts as they fire"
"$BUILD_DIR/infer/aerolite-warn-eval" --landings "$OUT/landings" --weights "$WEIGHTS" --out "$OUT" --conf "$CONF" \
  --realtime --save-videos --threads "$JOBS" --quiet

step "done in $(( $(date +%s) - start )) s. Results in $OUT:"
echo "  warning.md, warning.json          the AWD / ACC / FPR tables (every frame, and the real-time protocol)"
echo "  stage_compare.png, timelines.png  per-stage bars and per-landing timelines (and *_realtime.png)"
echo "  landing_NNN.annotated.mp4         annotated videos: masks, boxes, vision center, target, state"
echo "  landings/                         the simulated videos and their per-frame ground truth"
