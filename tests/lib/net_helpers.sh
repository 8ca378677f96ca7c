# Shell helpers shared by the integration tests that start local servers (source this file).
# They use /usr/bin/python3 (standard library only) so a python3 shim on PATH cannot get in the way.
PY=${PY:-/usr/bin/python3}

free_port() {  # prints a TCP port on 127.0.0.1 that nothing listens on right now
  "$PY" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}

wait_port() {  # PORT [SECONDS]: returns 0 once something accepts TCP connections there, 1 after the timeout
  "$PY" - "$1" "${2:-10}" <<'EOF'
import socket, sys, time
deadline = time.time() + float(sys.argv[2])
while time.time() < deadline:
    try:
        socket.create_connection(("127.0.0.1", int(sys.argv[1])), 0.2).close()
        sys.exit(0)
    except OSError:
        time.sleep(0.05)
sys.exit(1)
EOF
}

wait_for() {  # SECONDS COMMAND...: polls COMMAND every 0.1 s until it succeeds; 1 after the timeout
  local deadline=$(( $(date +%s) + $1 )); shift
  until "$@"; do
    (( $(date +%s) < deadline )) || return 1
    sleep 0.1
  done
}

lines_of() { [[ -f $1 ]] && wc -l < "$1" || echo 0; }  # FILE: its number of lines (0 when missing)
has_lines() { (( $(lines_of "$1") >= $2 )); }  # FILE N: FILE has at least N lines (for wait_for)

# The scaffolding of such a test: start_work NAME makes the work folder $WORK (removed at exit), kills at exit the
# background processes whose pids the test adds to PIDS, and fail prints "NAME: FAIL: ..." with the end of every
# $WORK/*.log and exits 1.
start_work() {
  TEST_NAME=$1
  WORK=$(mktemp -d)
  PIDS=()
  trap cleanup_work EXIT
}
cleanup_work() {
  local p
  for p in "${PIDS[@]}"; do kill "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
  rm -rf "$WORK"
}
fail() {
  echo "$TEST_NAME: FAIL: $*" >&2
  local f
  for f in "$WORK"/*.log; do [[ -f $f ]] && { echo "----- $(basename "$f")" >&2; tail -n 25 "$f" >&2; }; done
  exit 1
}

# make_tiny_model AEROLITE_INFO SOURCE_DIR: untrained weights w.safetensors (and tiny.json) in the current folder, a
# width 1/16 model at 128 px that keeps these tests quick. They recognise nothing: every frame says "deviating".
make_tiny_model() {
  "$PY" - "$2/models/aerolite-mdnet.json" tiny.json <<'PYEOF'
import json, sys
c = json.load(open(sys.argv[1])); c.update(width_multiple=0.0625, imgsz=128)
json.dump(c, open(sys.argv[2], "w"))
PYEOF
  "$1" --config tiny.json --save-init w.safetensors --seed 1 > info.log 2>&1 || fail "aerolite-info --save-init"
}
