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
