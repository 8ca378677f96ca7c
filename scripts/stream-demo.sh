#!/usr/bin/env bash
# The warning system on a live RTSP stream with alerts to MQTT and a webhook, all on this machine:
#   - a simulated landing that deviates is served over RTSP by GStreamer's RTSP server (tests/stream/rtsp_server.py);
#   - a mosquitto broker and a small webhook receiver (tests/alerts/http_receiver.py) stand in for the dock's systems;
#   - aerolite-infer reads the stream in real time with the shipped weights and sends its alerts to both;
#   - after DURATION seconds it is stopped with SIGINT, and the alerts that arrived at the broker and the webhook are
#     printed.
# Needs the tools built (scripts/test.sh or scripts/main-job.sh); set BUILD_DIR if not build/.
# Environment: BUILD_DIR (default build), WEIGHTS, DURATION (default 60 s), OUT (default runs/stream-demo).
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
BUILD_DIR=${BUILD_DIR:-$ROOT/build}
WEIGHTS=${WEIGHTS:-$ROOT/models/weights/aerolite-mdnet-synth192.fp16.safetensors}
DURATION=${DURATION:-60}
OUT=${OUT:-$ROOT/runs/stream-demo}
source "$ROOT/tests/lib/net_helpers.sh"
for t in infer/aerolite-infer data/synth/aerolite-synth; do
  [[ -x $BUILD_DIR/$t ]] || { echo "stream-demo: $BUILD_DIR/$t missing: build first (scripts/test.sh)" >&2; exit 1; }
done
command -v mosquitto > /dev/null || { echo "stream-demo: mosquitto missing: run scripts/setup.sh" >&2; exit 1; }
mkdir -p "$OUT"
PIDS=()
trap 'for p in "${PIDS[@]}"; do kill "$p" 2>/dev/null || true; done; wait 2>/dev/null || true' EXIT

if [[ ! -f $OUT/landing/landing_000.mp4 ]]; then
  echo "== simulating a deviating landing (seed 13, video 0) -> $OUT/landing"
  "$BUILD_DIR/data/synth/aerolite-synth" landing --out "$OUT/landing" --videos 1 --fps 10 --deviate-share 1 --seed 13 --quiet
fi
RTSP=$(free_port); HTTP=$(free_port); MQTT=$(free_port)
"$PY" "$ROOT/tests/stream/rtsp_server.py" "$OUT/landing/landing_000.mp4" "$RTSP" 2> "$OUT/rtsp.log" &
PIDS+=($!)
rm -f "$OUT/webhook.jsonl" "$OUT/mqtt.jsonl"
"$PY" "$ROOT/tests/alerts/http_receiver.py" --port "$HTTP" --out "$OUT/webhook.jsonl" 2> "$OUT/webhook.log" &
PIDS+=($!)
printf 'listener %s 127.0.0.1\nallow_anonymous true\n' "$MQTT" > "$OUT/mosquitto.conf"
mosquitto -c "$OUT/mosquitto.conf" > "$OUT/mosquitto.log" 2>&1 &
PIDS+=($!)
for p in "$RTSP" "$HTTP" "$MQTT"; do wait_port "$p" || { echo "stream-demo: a local server did not start (port $p)" >&2; exit 1; }; done
mosquitto_sub -h 127.0.0.1 -p "$MQTT" -t uav/alerts -q 1 > "$OUT/mqtt.jsonl" 2> /dev/null &
PIDS+=($!)
sleep 0.5
echo "== rtsp://127.0.0.1:$RTSP/landing -> aerolite-infer -> mqtt://127.0.0.1:$MQTT/uav/alerts and http://127.0.0.1:$HTTP/alerts ($DURATION s)"
"$BUILD_DIR/infer/aerolite-infer" --weights "$WEIGHTS" --conf "${CONF:-0.1}" --source "rtsp://127.0.0.1:$RTSP/landing" \
  --json-lines "$OUT/frames.jsonl" --save-video "$OUT/annotated.mp4" \
  --webhook "http://127.0.0.1:$HTTP/alerts" --mqtt "mqtt://127.0.0.1:$MQTT/uav/alerts" --alert-spool "$OUT/spool.jsonl" &
INFER=$!
sleep "$DURATION"
kill -INT "$INFER"
wait "$INFER" || true
sleep 1
echo
echo "== alerts received by the MQTT broker (topic uav/alerts): $(lines_of "$OUT/mqtt.jsonl")"
cat "$OUT/mqtt.jsonl"
echo "== alerts received by the webhook: $(lines_of "$OUT/webhook.jsonl")"
cat "$OUT/webhook.jsonl" 2> /dev/null || true
echo "== frames: $OUT/frames.jsonl ($(lines_of "$OUT/frames.jsonl") lines), annotated video: $OUT/annotated.mp4"
