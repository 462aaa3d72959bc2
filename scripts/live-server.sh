# shellcheck shell=bash
# A trigrasp server for a test script to run against, sourced (not run) by
# clients/python/run-tests.sh, clients/triton/run-tests.sh and tests/schemathesis/run.sh:
#
#   . scripts/live-server.sh
#   bin=$(live_server_binary "runner.sh TRIGRASP_BINARY" "$@")
#   port=$(live_server_free_port)
#   live_server_start LOG BINARY serve --addr 127.0.0.1:$port ...   # sets live_server_pid
#   live_server_wait_ready http://127.0.0.1:$port/health/ready TIMEOUT_S || exit 1
#   ...; live_server_alive || echo died; live_server_stop
#
# live_server_stop sends SIGTERM, waits up to 10 s, then kills; it is safe to call twice (call it
# from the script's EXIT trap). Needs python3 (or $PYTHON) for the free port and the probe.

live_server_pid=""
live_server_log=""

# live_server_binary USAGE ARGS...: a runner's one argument, the trigrasp binary, as an absolute
# path; exits 2 with USAGE (or what is wrong with the file) when ARGS is not one executable.
live_server_binary() {
  local usage="$1"
  shift
  if [ $# -ne 1 ]; then
    echo "usage: $usage" >&2
    exit 2
  fi
  if [ ! -x "$1" ] || [ -d "$1" ]; then
    echo "$(basename "$0"): $1 is not an executable file" >&2
    exit 2
  fi
  echo "$(cd "$(dirname "$1")" && pwd)/$(basename "$1")"
}

# A free TCP port on 127.0.0.1.
live_server_free_port() {
  "${PYTHON:-python3}" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}

# live_server_start LOG COMMAND...: starts COMMAND in the background, its output into LOG.
live_server_start() {
  live_server_log="$1"
  shift
  "$@" >"$live_server_log" 2>&1 &
  live_server_pid=$!
}

# True while the server process runs.
live_server_alive() {
  [ -n "$live_server_pid" ] && kill -0 "$live_server_pid" 2>/dev/null
}

# The last lines of the server's log.
live_server_log_tail() {
  echo "-- last lines of the server's log:"
  tail -n 40 "$live_server_log" 2>/dev/null || true
}

# live_server_wait_ready URL TIMEOUT_S: waits until URL answers 2xx; fails (with the log's tail)
# when the server exits first or TIMEOUT_S pass.
live_server_wait_ready() {
  local url="$1" timeout="$2" start=$SECONDS
  echo "== waiting for $url (at most ${timeout} s)"
  until "${PYTHON:-python3}" -c '
import sys, urllib.request
try:
    urllib.request.urlopen(sys.argv[1], timeout=2).close()
except Exception:
    sys.exit(1)' "$url"; do
    if ! live_server_alive; then
      echo "FAIL: the server exited before it was ready"
      live_server_log_tail
      return 1
    fi
    if [ $((SECONDS - start)) -ge "$timeout" ]; then
      echo "FAIL: the server was not ready within ${timeout} s"
      live_server_log_tail
      return 1
    fi
    sleep 0.25
  done
  echo "   ready after $((SECONDS - start)) s"
}

# Stops the server: SIGTERM, up to 10 s, then SIGKILL; says how it ended.
live_server_stop() {
  [ -n "$live_server_pid" ] || return 0
  local pid="$live_server_pid" status=0
  live_server_pid=""
  kill -0 "$pid" 2>/dev/null || { wait "$pid" 2>/dev/null || true; return 0; }
  kill -TERM "$pid"
  for _ in $(seq 100); do
    kill -0 "$pid" 2>/dev/null || break
    sleep 0.1
  done
  if kill -0 "$pid" 2>/dev/null; then
    echo "== server did not stop within 10 s of SIGTERM: killing it"
    kill -KILL "$pid" 2>/dev/null || true
  fi
  wait "$pid" 2>/dev/null || status=$?
  echo "== server stopped (exit status $status)"
}
