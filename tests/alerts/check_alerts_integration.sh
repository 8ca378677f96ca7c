#!/usr/bin/env bash
# End-to-end test of the alert sinks (docs/ALERTS.md) against a real HTTP receiver and a real mosquitto broker, all
# on 127.0.0.1 with free ports.
#   phase 1: the receiver fails its first 2 requests and the broker starts ~2 s after the driver: every alert must
#            still arrive at both, in order, and the driver must have logged the failures and retries.
#   phase 2: the broker is down and the driver drains for 1 s only: the MQTT alerts go to the spool.
#   phase 3: the broker is back; a driver posting nothing re-delivers the spooled alerts and empties the spool.
#   phase 4: a crash: with the broker down, the driver is killed with SIGKILL (no shutdown) once the journal shows
#            the webhook alerts delivered and the MQTT ones pending. With the broker back, a driver posting nothing
#            must deliver all N MQTT alerts in order, must not send the webhook ones again, and removes the journal.
# The subscriber of each phase uses its own persistent session, registered while the broker is up and kept in the
# broker's persistence file across restarts; it collects after the driver has finished, from the queue the broker
# kept for it, so there is no race between subscribing and publishing. (One session per phase because
# mosquitto_sub -C exits before its last PUBACKs are sent: the broker re-sends those messages to the same session.)
# usage: check_alerts_integration.sh ALERTS_DRIVER
set -euo pipefail

DRIVER=${1:?usage: check_alerts_integration.sh ALERTS_DRIVER}
HERE=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
N=20
TOPIC=aerolite/test/alerts
WORK=$(mktemp -d)
BROKER=""
RECEIVER=""
BACKGROUND=()

cleanup() {
  local p
  for p in "${BACKGROUND[@]}"; do kill "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
  rm -rf "$WORK"
}
trap cleanup EXIT

show_logs() {
  local f
  for f in "$WORK"/*.err "$WORK"/*.out "$WORK"/*.log; do
    [[ -f $f ]] || continue
    echo "----- $(basename "$f") (last 30 lines)" >&2
    tail -n 30 "$f" >&2
  done
}

fail() {
  echo "check_alerts_integration: FAIL: $*" >&2
  show_logs
  exit 1
}

source "$HERE/../lib/net_helpers.sh"  # free_port, wait_port

# ids FILE WHAT: the "id" of each JSON line of FILE must be 0..N-1 in order.
check_ids() {
  python3 - "$1" "$N" "$2" <<'EOF' || fail "$2: the alerts did not all arrive in order (see above)"
import json, sys
path, n, what = sys.argv[1], int(sys.argv[2]), sys.argv[3]
try:
    ids = [json.loads(line)["id"] for line in open(path) if line.strip()]
except (OSError, ValueError, KeyError) as e:
    sys.exit(f"{what}: cannot read the alert ids from {path}: {e}")
if ids != list(range(n)):
    missing = sorted(set(range(n)) - set(ids))
    sys.exit(f"{what}: expected ids 0..{n - 1} in order, got {ids}" + (f"; missing {missing}" if missing else ""))
EOF
}

expect_log() {  # FILE TEXT
  grep -qF -- "$2" "$1" || fail "$(basename "$1") does not contain '$2'"
}

MQTT_PORT=$(free_port)
MQTT_URL="mqtt://127.0.0.1:$MQTT_PORT/$TOPIC"
# "user root": when run as root, mosquitto 2 otherwise drops to user mosquitto and cannot write its persistence file
# in our private temp dir. Ignored when not root.
cat >"$WORK/mosquitto.conf" <<EOF
listener $MQTT_PORT 127.0.0.1
allow_anonymous true
persistence true
persistence_location $WORK/
user root
EOF

start_broker() {
  mosquitto -c "$WORK/mosquitto.conf" >>"$WORK/mosquitto.log" 2>&1 &
  BROKER=$!
  BACKGROUND+=("$BROKER")
  wait_port "$MQTT_PORT" || fail "nothing listens on 127.0.0.1:$MQTT_PORT after 10 s"
}

stop_broker() {  # SIGTERM makes mosquitto save the subscriber's session and its queued messages
  kill "$BROKER"
  wait "$BROKER" || true
}

start_receiver() {  # OUT FAIL_FIRST
  rm -f "$WORK/http.port"
  python3 "$HERE/http_receiver.py" --port 0 --port-file "$WORK/http.port" --out "$1" --fail-first "$2" \
    >/dev/null 2>>"$WORK/receiver.log" &
  RECEIVER=$!
  BACKGROUND+=("$RECEIVER")
  local i
  for i in $(seq 100); do
    [[ -s $WORK/http.port ]] && break
    sleep 0.1
  done
  [[ -s $WORK/http.port ]] || fail "the HTTP receiver did not start"
  WEBHOOK_URL="http://127.0.0.1:$(cat "$WORK/http.port")/alerts"
}

register() {  # SESSION: create a persistent session subscribed to the topic (qos 1)
  mosquitto_sub -h 127.0.0.1 -p "$MQTT_PORT" -t "$TOPIC" -q 1 -c -i "$1" -E 2>>"$WORK/mosquitto_sub.log" ||
    fail "mosquitto_sub could not subscribe"
}

collect() {  # SESSION OUT WHAT: the N messages the broker queued for the session, or fail
  local session=$1 out=$2 what=$3 rc=0
  mosquitto_sub -h 127.0.0.1 -p "$MQTT_PORT" -t "$TOPIC" -q 1 -c -i "$session" -C "$N" -W 10 >"$out" \
    2>>"$WORK/mosquitto_sub.log" || rc=$?
  [[ $rc == 0 ]] || fail "$what: mosquitto_sub did not receive $N messages within 10 s (exit $rc; got $(wc -l <"$out"))"
  check_ids "$out" "$what: mosquitto_sub"
}

# Phase 0: the subscriber session of phase 1 must exist before the broker goes down for the driver's start.
start_broker
register aerolite-it-phase1
stop_broker

# Phase 1: failing webhook, late broker.
start_receiver "$WORK/webhook1.jsonl" 2
"$DRIVER" --webhook "$WEBHOOK_URL" --mqtt "$MQTT_URL" --count "$N" --spool "$WORK/spool1.jsonl" --drain 30 \
  >"$WORK/driver1.out" 2>"$WORK/driver1.err" &
DRIVER_PID=$!
sleep 2
start_broker
rc=0
wait "$DRIVER_PID" || rc=$?
[[ $rc == 0 ]] || fail "phase 1: the driver exited with $rc: not every alert was delivered"
check_ids "$WORK/webhook1.jsonl" "phase 1: webhook receiver"
collect aerolite-it-phase1 "$WORK/mqtt1.txt" "phase 1"
expect_log "$WORK/driver1.err" "webhook: attempt 1 failed: HTTP 500"
expect_log "$WORK/driver1.err" "webhook: attempt 2 failed: HTTP 500"
expect_log "$WORK/driver1.err" "webhook: delivered after 3 attempts"
expect_log "$WORK/driver1.err" "mqtt: attempt 1 failed: connect to 127.0.0.1:$MQTT_PORT"
expect_log "$WORK/driver1.err" "mqtt: delivered after"
expect_log "$WORK/driver1.out" "webhook: posted=$N restored=0 delivered=$N failed_attempts=2 pending=0 spooled=0"
[[ ! -e $WORK/spool1.jsonl ]] || fail "phase 1: a spool file was written although everything was delivered"
echo "check_alerts_integration: phase 1 ok: $N alerts at the webhook and over MQTT, in order, after failures"

# Phase 2: broker down, short drain: the MQTT alerts are spooled while the webhook still gets them.
stop_broker
kill "$RECEIVER"
wait "$RECEIVER" || true
start_receiver "$WORK/webhook2.jsonl" 0
SPOOL="$WORK/spool.jsonl"
rc=0
"$DRIVER" --webhook "$WEBHOOK_URL" --mqtt "$MQTT_URL" --count "$N" --spool "$SPOOL" --drain 1 \
  >"$WORK/driver2.out" 2>"$WORK/driver2.err" || rc=$?
[[ $rc == 1 ]] || fail "phase 2: the driver exited with $rc, expected 1 (undelivered MQTT alerts)"
check_ids "$WORK/webhook2.jsonl" "phase 2: webhook receiver"
expect_log "$WORK/driver2.out" "mqtt: posted=$N restored=0 delivered=0"
expect_log "$WORK/driver2.out" "pending=0 spooled=$N"
expect_log "$WORK/driver2.err" "mqtt: spooled $N undelivered alerts to $SPOOL"
python3 - "$SPOOL" "$N" <<'EOF' || fail "phase 2: the spool does not hold the $N MQTT alerts"
import json, sys
lines = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
got = [(l["sink"], l["alert"]["id"]) for l in lines]
want = [("mqtt", i) for i in range(int(sys.argv[2]))]
if got != want:
    sys.exit(f"spool holds {got}, expected {want}")
EOF
echo "check_alerts_integration: phase 2 ok: $N MQTT alerts spooled"

# Phase 3: broker back; the spooled alerts are delivered by a driver that posts nothing.
start_broker
register aerolite-it-phase3
rc=0
"$DRIVER" --webhook "$WEBHOOK_URL" --mqtt "$MQTT_URL" --count 0 --spool "$SPOOL" --drain 20 \
  >"$WORK/driver3.out" 2>"$WORK/driver3.err" || rc=$?
[[ $rc == 0 ]] || fail "phase 3: the driver exited with $rc: the spooled alerts were not all delivered"
expect_log "$WORK/driver3.err" "mqtt: re-queued $N alerts from spool $SPOOL"
expect_log "$WORK/driver3.out" "mqtt: posted=0 restored=$N delivered=$N"
collect aerolite-it-phase3 "$WORK/mqtt3.txt" "phase 3"
[[ ! -e $SPOOL ]] || fail "phase 3: the spool still exists: $(cat "$SPOOL")"
[[ $(wc -l <"$WORK/webhook2.jsonl") == "$N" ]] || fail "phase 3: the webhook received alerts again"
echo "check_alerts_integration: phase 3 ok: the $N spooled alerts were delivered and the spool removed"

# Phase 4: kill -9 while MQTT alerts are pending. Nothing was written at shutdown (there was none): what the next
# driver re-delivers comes from the write-ahead journal alone.
# The receiver of phase 2 keeps running: its first N lines are phase 2's, the webhook alerts of this phase follow.
register aerolite-it-phase4
stop_broker
JOURNAL="$WORK/journal4.jsonl"
"$DRIVER" --webhook "$WEBHOOK_URL" --mqtt "$MQTT_URL" --count "$N" --spool "$JOURNAL" --drain 60 \
  >"$WORK/driver4.out" 2>"$WORK/driver4.err" &
DRIVER_PID=$!
BACKGROUND+=("$DRIVER_PID")
# (the "|| fail" must stay on the line of the here-document operator: on the next line it would
# be read as the first line of the Python program, which then fails at once and the wait never runs)
python3 - "$JOURNAL" "$N" <<'EOF' || fail "phase 4: the journal never showed $N webhook alerts delivered and $N MQTT alerts pending"
import json, sys, time
path, n = sys.argv[1], int(sys.argv[2])
def pending():
    alerts, done = [], set()
    try:
        lines = open(path).read().splitlines()
    except OSError:
        return None
    for line in lines:
        try:
            r = json.loads(line)
        except ValueError:
            continue  # a line being appended right now
        if "delivered" in r:
            done.add((r["sink"], r["delivered"]))
        else:
            alerts.append((r["sink"], r["alert_id"], r["alert"]["id"]))
    return [(s, i) for s, a, i in alerts if (s, a) not in done]
deadline = time.time() + 20
while time.time() < deadline:
    if pending() == [("mqtt", i) for i in range(n)]:
        sys.exit(0)
    time.sleep(0.05)
sys.exit(f"journal pending: {pending()}")
EOF
kill -KILL "$DRIVER_PID"
rc=0
wait "$DRIVER_PID" || rc=$?
[[ $rc == 137 ]] || fail "phase 4: the driver ended with $rc before it was killed"
tail -n +"$((N + 1))" "$WORK/webhook2.jsonl" >"$WORK/webhook4.jsonl"
check_ids "$WORK/webhook4.jsonl" "phase 4: webhook receiver"
start_broker
rc=0
"$DRIVER" --webhook "$WEBHOOK_URL" --mqtt "$MQTT_URL" --count 0 --spool "$JOURNAL" --drain 20 \
  >"$WORK/driver5.out" 2>"$WORK/driver5.err" || rc=$?
[[ $rc == 0 ]] || fail "phase 4: the driver after the crash exited with $rc: not every journaled alert was delivered"
expect_log "$WORK/driver5.err" "mqtt: re-queued $N alerts from spool $JOURNAL"
expect_log "$WORK/driver5.out" "mqtt: posted=0 restored=$N delivered=$N"
expect_log "$WORK/driver5.out" "webhook: posted=0 restored=0 delivered=0"
collect aerolite-it-phase4 "$WORK/mqtt4.txt" "phase 4"
[[ $(wc -l <"$WORK/webhook2.jsonl") == "$((2 * N))" ]] ||
  fail "phase 4: the webhook received alerts again after the crash"
[[ ! -e $JOURNAL ]] || fail "phase 4: the journal still exists: $(cat "$JOURNAL")"
echo "check_alerts_integration: phase 4 ok: after kill -9 the $N journaled MQTT alerts were delivered," \
  "the webhook ones not again"
