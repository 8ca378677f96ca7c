#!/usr/bin/env bash
# The warning system on a live RTSP stream with alerts to MQTT and a webhook, all on this machine:
#   - a simulated landing that deviates is served over RTSP by GStreamer's RTSP server (tests/stream/rtsp_server.py);
#   - a mosquitto broker and a small webhook receiver (tests/alerts/http_receiver.py) stand in for the dock's systems;
#   - aerolite-infer reads the stream in real time with the shipped weights and sends its alerts to both;
#   - it serves the operator console (docs/WARNING.md) at http://CONSOLE/ (default 127.0.0.1:8080), opened in the
#     desktop's browser when there is one (xdg-open), else printed: the live view, the state, the alerts, "I have
#     control";
#   - after DURATION seconds it is stopped with SIGINT, and the alerts that arrived at the broker and the webhook are
#     printed.
# Needs the tools built (scripts/test.sh or scripts/main-job.sh); set BUILD_DIR if not build/.
# Environment: BUILD_DIR (default build), WEIGHTS, DURATION (default 60 s), OUT (default runs/stream-demo),
# CONSOLE (default 127.0.0.1:8080; empty: no console).
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
BUILD_DIR=${BUILD_DIR:-$ROOT/build}
WEIGHTS=${WEIGHTS:-$ROOT/models/weights/aerolite-mdnet-rand256.fp16.safetensors}
DURATION=${DURATION:-60}
OUT=${OUT:-$ROOT/runs/stream-demo}
CONSOLE=${CONSOLE-127.0.0.1:8080}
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
serve=()
[[ -n $CONSOLE ]] && serve=(--serve "$CONSOLE")
"$BUILD_DIR/infer/aerolite-infer" --weights "$WEIGHTS" --conf "${CONF:-0.1}" --source "rtsp://127.0.0.1:$RTSP/landing" \
  --json-lines "$OUT/frames.jsonl" --save-video "$OUT/annotated.mp4" \
  --webhook "http://127.0.0.1:$HTTP/alerts" --mqtt "mqtt://127.0.0.1:$MQTT/uav/alerts" --alert-spool "$OUT/spool.jsonl" \
  --truth "$OUT/landing/landing_000.json" "${serve[@]}" &
INFER=$!
if [[ -n $CONSOLE ]]; then
  wait_port "${CONSOLE##*:}" 20 || { echo "stream-demo: the console did not come up at $CONSOLE" >&2; exit 1; }
  echo "== operator console: http://$CONSOLE/ (the live view, the state, the alerts and \"I have control\")"
  if [[ -n ${DISPLAY:-}${WAYLAND_DISPLAY:-} ]] && command -v xdg-open > /dev/null; then xdg-open "http://$CONSOLE/" > /dev/null 2>&1 || true; fi
fi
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
