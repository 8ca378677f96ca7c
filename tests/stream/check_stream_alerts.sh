#!/usr/bin/env bash
# The warning system end to end on a real RTSP stream, with alerts to a real webhook receiver and a real
# mosquitto broker, all on 127.0.0.1:
#   1. a simulated landing (aerolite-synth) is served over RTSP (GStreamer's RTSP server, tests/stream/rtsp_server.py);
#   2. aerolite-infer reads it in real time with untrained weights: they recognise nothing, so Algorithm 1 says
#      "deviating" on every frame and exactly one confirmed alert fires (hysteresis: no repeats);
#   3. the RTSP server is killed mid-stream and restarted: aerolite-infer must log the stall, reconnect and go on;
#   4. SIGINT: aerolite-infer must stop cleanly (exit 0, summary printed, pending alerts flushed);
#   5. the alert must have arrived at the webhook (whose first request fails: retried) and at the broker.
# usage: check_stream_alerts.sh AEROLITE_INFER AEROLITE_SYNTH AEROLITE_INFO SOURCE_DIR
set -euo pipefail
INFER=${1:?usage: check_stream_alerts.sh AEROLITE_INFER AEROLITE_SYNTH AEROLITE_INFO SOURCE_DIR}
SYNTH=${2:?}
INFO=${3:?}
SRC=${4:?}
source "$SRC/tests/lib/net_helpers.sh"
start_work check_stream_alerts
cd "$WORK"

# Small model and a short landing keep this quick: width 1/16 at 128 px on 320x240 frames.
make_tiny_model "$INFO" "$SRC"
"$SYNTH" landing --out land --videos 1 --fps 10 --max-frames 60 --width 320 --height 240 --quiet --seed 3 > synth.log 2>&1 ||
  fail "aerolite-synth landing"

RTSP=$(free_port); HTTP=$(free_port); MQTT=$(free_port)
start_rtsp() {
  "$PY" "$SRC/tests/stream/rtsp_server.py" "$WORK/land/landing_000.mp4" "$RTSP" >> rtsp.log 2>&1 &
  RTSP_PID=$!
  PIDS+=("$RTSP_PID")
  wait_port "$RTSP" || fail "the RTSP server did not come up"
}
start_rtsp
"$PY" "$SRC/tests/alerts/http_receiver.py" --port "$HTTP" --out webhook.jsonl --fail-first 1 > http.log 2>&1 &
PIDS+=($!)
printf 'listener %s 127.0.0.1\nallow_anonymous true\n' "$MQTT" > mosquitto.conf
mosquitto -c mosquitto.conf > mosquitto.log 2>&1 &
PIDS+=($!)
wait_port "$HTTP" || fail "the webhook receiver did not come up"
wait_port "$MQTT" || fail "mosquitto did not come up"
mosquitto_sub -h 127.0.0.1 -p "$MQTT" -t aerolite/test -q 1 -C 1 > mqtt.jsonl 2> mqtt_sub.log &
SUB_PID=$!
PIDS+=("$SUB_PID")
sleep 0.5  # the subscription is in place before anything is published

"$INFER" --weights w.safetensors --source "rtsp://127.0.0.1:$RTSP/landing" --crop 128 --threads 1 \
  --json-lines frames.jsonl --stall-timeout 1 --give-up 30 --confirm 3 \
  --webhook "http://127.0.0.1:$HTTP/alerts" --mqtt "mqtt://127.0.0.1:$MQTT/aerolite/test" \
  --alert-spool spool.jsonl > infer_stdout.log 2> infer.log &
INFER_PID=$!
PIDS+=("$INFER_PID")

wait_for 40 has_lines frames.jsonl 15 || fail "fewer than 15 frames processed from the RTSP stream"
# The stream stalls: the server goes away for 2 s, then comes back.
kill "$RTSP_PID"; wait "$RTSP_PID" 2>/dev/null || true
before=$(lines_of frames.jsonl)
reconnects_before=$(grep -c "reconnected to rtsp://" infer.log || true)
more_reconnects() { (( $(grep -c "reconnected to rtsp://" infer.log || true) > reconnects_before )); }
sleep 2
start_rtsp
wait_for 40 more_reconnects || fail "aerolite-infer did not reconnect after the stall"
wait_for 40 has_lines frames.jsonl $((before + 10)) || fail "no frames after the reconnect"
grep -q "stream stalled or closed; reconnecting" infer.log || fail "the stall was not logged"

kill -INT "$INFER_PID"
rc=0; wait "$INFER_PID" || rc=$?
[[ $rc == 0 ]] || fail "aerolite-infer exited with $rc after SIGINT (expected a clean stop, 0)"
grep -q "stopped by signal" infer.log || fail "no summary after SIGINT"
grep -Eq "frames processed of [0-9]+ captured \([0-9]+ dropped\)" infer.log || fail "the summary lacks frames/dropped"

# Frame lines: valid JSON, increasing capture indices, one confirmed alert on the third deviating frame.
"$PY" - frames.jsonl <<'EOF' || fail "frame lines (see above)"
import json, sys
lines = [json.loads(l) for l in open(sys.argv[1])]
assert all(l["type"] == "frame" and l["deviating"] and l["rule"] == "nothing" for l in lines), "untrained weights must give 'nothing' everywhere"
idx = [l["frame"] for l in lines]
assert idx == sorted(idx) and len(set(idx)) == len(idx), f"capture indices not increasing: {idx[:20]}"
alerts = [i for i, l in enumerate(lines) if l["alert"]]
assert alerts == [2], f"expected exactly one alert, on the third processed frame; got {alerts}"
assert all("dropped" in l and l["dropped"] >= 0 for l in lines)
EOF

wait_for 10 has_lines webhook.jsonl 1 || fail "the alert did not arrive at the webhook"
wait_for 10 has_lines mqtt.jsonl 1 || fail "the alert did not arrive at the MQTT broker"
for f in webhook.jsonl mqtt.jsonl stdout; do
  src=$f; [[ $f == stdout ]] && src=infer_stdout.log
  "$PY" - "$src" "$f" <<'EOF' || fail "alert body at $f"
import json, sys
alerts = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
assert len(alerts) == 1, f"{sys.argv[2]}: expected 1 alert, got {len(alerts)}"
a = alerts[0]
assert a["type"] == "deviation_alert" and a["rule"] == "nothing" and a["source"].startswith("rtsp://"), a
assert "wall_time" in a and "reason" in a, a
EOF
done
grep -q "500" http.log || fail "the webhook's scripted failure was not exercised"
[[ ! -s spool.jsonl ]] || fail "alerts were spooled although both sinks were up: $(cat spool.jsonl)"

# 5. Alerts that reach nobody: the same landing from the file, the webhook at a port where nothing listens. The
#    operator was never warned, so aerolite-infer must exit 1 and say so (after its summary), the alert spooled.
DEAD=$(free_port)
rc=0
"$INFER" --weights w.safetensors --source land/landing_000.mp4 --crop 128 --threads 1 --json-lines frames2.jsonl \
  --confirm 3 --webhook "http://127.0.0.1:$DEAD/alerts" --alert-spool spool2.jsonl --alert-drain 1 \
  > infer2_stdout.log 2> infer2.log || rc=$?
[[ $rc == 1 ]] || fail "aerolite-infer exited with $rc when no sink took an alert (expected 1)"
grep -q "no alert reached any sink" infer2.log || fail "no 'no alert reached any sink' message: $(tail -n 3 infer2.log)"
grep -Eq "frames processed of [0-9]+ captured" infer2.log || fail "no summary before the delivery error"
[[ -s spool2.jsonl ]] || fail "the undelivered alert is not in the spool"
echo "check_stream_alerts: OK: $(lines_of frames.jsonl) frames over RTSP with a stall and reconnect, clean SIGINT stop, the alert at the webhook (after a retry) and at MQTT; exit 1 when no sink took an alert"
