#!/usr/bin/env bash
# The operator console in a real browser (issue 22), with the stream test's set-up (tests/stream/check_stream_alerts.sh):
#   1. aerolite-infer reads a simulated landing over RTSP (GStreamer's RTSP server) with untrained weights: they
#      recognise nothing, so every frame deviates and one confirmed alert fires on the third frame; alerts go to a
#      real mosquitto broker and to a webhook where nothing listens (so the journal keeps its records);
#      it serves the console on 127.0.0.1 with a token;
#   2. headless Chromium (tests/console/console_browser.js, DevTools protocol on a pipe) opens the page before the
#      stream starts, so it sees the landing from its first frame; it waits until the DOM shows DEVIATING and an
#      alert row, clicks "I have control" and waits until the row is acknowledged; it saves a screenshot;
#   3. checks: the page showed the deviation within one confirmation window (--confirm frames at the stream's fps)
#      of the alert's wall_time, the MQTT subscriber got the alert and then the acknowledgement (ack_of = the
#      alert's journal id), the journal holds the acknowledgement with "ack_of" next to its alert (webhook records,
#      undeliverable), stdout and stderr log it, and aerolite-infer stops cleanly on SIGINT.
# usage: check_console_browser.sh AEROLITE_INFER AEROLITE_SYNTH AEROLITE_INFO SOURCE_DIR ARTIFACT_DIR
# Exit 77 (Skipped) without chromium or node. The screenshot: ARTIFACT_DIR/console-browser.png.
set -euo pipefail
INFER=${1:?usage: check_console_browser.sh AEROLITE_INFER AEROLITE_SYNTH AEROLITE_INFO SOURCE_DIR ARTIFACT_DIR}
SYNTH=${2:?}
INFO=${3:?}
SRC=${4:?}
ART=${5:?}
CHROMIUM=${CHROMIUM:-$(command -v chromium || command -v chromium-browser || true)}
[[ -n $CHROMIUM ]] || { echo "SKIPPED: no chromium (apt-get install chromium; scripts/setup.sh)"; exit 77; }
command -v node > /dev/null || { echo "SKIPPED: no node (apt-get install nodejs; scripts/setup.sh)"; exit 77; }
source "$SRC/tests/lib/net_helpers.sh"
mkdir -p "$ART"
start_work check_console_browser
cd "$WORK"

make_tiny_model "$INFO" "$SRC"
FPS=10 CONFIRM=3
"$SYNTH" landing --out land --videos 1 --fps $FPS --max-frames 100 --width 320 --height 240 --deviate-share 1 --quiet \
  --seed 3 > synth.log 2>&1 || fail "aerolite-synth landing"

RTSP=$(free_port); MQTT=$(free_port); WEB=$(free_port); DEAD=$(free_port)
TOKEN=console-test-$RANDOM$RANDOM
printf 'listener %s 127.0.0.1\nallow_anonymous true\n' "$MQTT" > mosquitto.conf
mosquitto -c mosquitto.conf > mosquitto.log 2>&1 &
PIDS+=($!)
wait_port "$MQTT" || fail "mosquitto did not come up"
mosquitto_sub -h 127.0.0.1 -p "$MQTT" -t aerolite/console -q 1 -C 2 > mqtt.jsonl 2> mqtt_sub.log &
PIDS+=($!)
sleep 0.5  # the subscription is in place before anything is published

# The RTSP server is not up yet: aerolite-infer retries (--give-up) while the browser connects.
"$INFER" --weights w.safetensors --source "rtsp://127.0.0.1:$RTSP/landing" --crop 128 --threads 1 \
  --json-lines frames.jsonl --stall-timeout 1 --give-up 60 --confirm $CONFIRM \
  --mqtt "mqtt://127.0.0.1:$MQTT/aerolite/console" --webhook "http://127.0.0.1:$DEAD/alerts" --alert-spool spool.jsonl \
  --serve "127.0.0.1:$WEB" --serve-token "$TOKEN" --truth land/landing_000.json > infer_stdout.log 2> infer.log &
INFER_PID=$!
PIDS+=("$INFER_PID")
wait_port "$WEB" 20 || fail "the console did not come up on 127.0.0.1:$WEB"
grep -q "operator console at http://127.0.0.1:$WEB/?token=" infer.log || fail "the console URL is not logged"
# Without the token nothing is served, not even the page.
code=$(curl -s -o /dev/null -w '%{http_code}' "http://127.0.0.1:$WEB/" || true)
[[ $code == 401 ]] || fail "GET / without the token answered $code (expected 401)"

node "$SRC/tests/console/console_browser.js" "$CHROMIUM" "http://127.0.0.1:$WEB/?token=$TOKEN" "$ART/console-browser.png" 120 \
  > browser.out 2> browser.log &
BROWSER_PID=$!
PIDS+=("$BROWSER_PID")
is_live() { grep -q '^LIVE$' browser.out || ! kill -0 "$BROWSER_PID" 2>/dev/null; }
wait_for 60 is_live || fail "the page's event stream did not come up in headless Chromium"
kill -0 "$BROWSER_PID" 2>/dev/null || { wait "$BROWSER_PID" || true; fail "the browser driver ended early"; }
"$PY" "$SRC/tests/stream/rtsp_server.py" "$WORK/land/landing_000.mp4" "$RTSP" > rtsp.log 2>&1 &
PIDS+=($!)
rc=0; wait "$BROWSER_PID" || rc=$?
[[ $rc == 0 ]] || fail "the browser test failed (exit $rc)"
wait_for 20 has_lines mqtt.jsonl 2 || fail "the MQTT subscriber did not get the alert and the acknowledgement"

kill -INT "$INFER_PID"
rc=0; wait "$INFER_PID" || rc=$?
[[ $rc == 0 ]] || fail "aerolite-infer exited with $rc after SIGINT (expected 0)"
grep -q "stopped by signal" infer.log || fail "no summary after SIGINT"

"$PY" - browser.out infer_stdout.log mqtt.jsonl spool.jsonl infer.log "$ART/console-browser.png" $CONFIRM $FPS <<'PYEOF' || fail "see above"
import datetime, json, sys
browser_out, stdout, mqtt, spool, log, png, confirm, fps = sys.argv[1:9]
seen = json.loads(open(browser_out).read().splitlines()[-1])
lines = [json.loads(l) for l in open(stdout) if l.strip()]
alerts = [l for l in lines if l.get("type") == "deviation_alert"]
acks = [l for l in lines if l.get("type") == "ack"]
assert len(alerts) >= 1, f"no deviation alert on stdout: {lines}"
assert len(acks) == 1, f"expected one acknowledgement on stdout, got {acks}"
alert = alerts[0]
alert_ms = datetime.datetime.fromisoformat(alert["wall_time"].replace("Z", "+00:00")).timestamp() * 1000
window_ms = 1000 * int(confirm) / float(fps)
# The page showed DEVIATING before (or within one confirmation window after) aerolite-infer fired the alert.
lag = seen["deviating_ms"] - alert_ms
assert lag <= window_ms, f"the page showed the deviation {lag:.0f} ms after the alert (window {window_ms:.0f} ms)"
row_lag = seen["alert_seen_ms"] - alert_ms
print(f"check_console_browser: DEVIATING on the page {lag:+.0f} ms, the alert row {row_lag:+.0f} ms from the alert's wall_time (window {window_ms:.0f} ms)")
assert seen["dom"]["state"] == "deviating", seen["dom"]
assert "stage" not in seen["dom"] or seen["dom"]["stage"].startswith("P"), seen["dom"]
# The journal: the alert and, tied to it by ack_of, its acknowledgement (the webhook's records stay: nothing listens).
records = [json.loads(l) for l in open(spool) if l.strip()]
alert_recs = [r for r in records if "alert" in r and r["alert"].get("type") == "deviation_alert" and r["alert"]["frame"] == alert["frame"]]
assert alert_recs, f"the alert is not in the journal: {records}"
alert_id = alert_recs[0]["alert_id"]
assert seen["alert_id"] == alert_id, f"the page acknowledged {seen['alert_id']}, the journal's alert is {alert_id}"
ack_recs = [r for r in records if r.get("ack_of") == alert_id]
assert len(ack_recs) == 1 and ack_recs[0]["alert"]["type"] == "ack" and ack_recs[0]["sink"] == "webhook", ack_recs
assert acks[0]["ack_of"] == alert_id and acks[0]["alert"]["frame"] == alert["frame"], acks[0]
# MQTT: the alert, then its acknowledgement.
got = [json.loads(l) for l in open(mqtt) if l.strip()]
assert [g["type"] for g in got] == ["deviation_alert", "ack"], got
assert got[1]["ack_of"] == alert_id and got[1]["alert"]["wall_time"] == alert["wall_time"], got[1]
assert f"ACK alert {alert_id} by the operator console" in open(log).read(), "no ACK line on stderr"
head = open(png, "rb").read(8)
assert head == b"\x89PNG\r\n\x1a\n", "the screenshot is not a PNG"
PYEOF
echo "check_console_browser: OK: headless Chromium saw DEVIATING and the alert, acknowledged it; journal, MQTT and logs have the acknowledgement; screenshot $ART/console-browser.png"
