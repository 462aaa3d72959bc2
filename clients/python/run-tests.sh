#!/usr/bin/env bash
# The Python client's tests against a live server:
#
#   clients/python/run-tests.sh TRIGRASP_BINARY
#
# Starts `TRIGRASP_BINARY serve` on a free 127.0.0.1 port (cpu backend, 1 worker, the shipped
# weights), installs the client into a fresh venv (`pip install ./clients/python`, from a copy so
# the source tree gets no build files), waits for /health/ready (bounded), runs the unit and
# integration tests with TRIGRASP_URL set (an integration test that does not run is a failure),
# stops the server with SIGTERM, and exits non-zero when anything failed.
#
# Environment: PYTHON (default python3), TRIGRASP_READY_TIMEOUT_S (default 120),
# TRIGRASP_CLIENT_EXTRAS=numpy (install the numpy extra, so that the array test runs too; without
# it that one test is skipped and says so), TRIGRASP_FRAMES_DIR (Cornell frames; default
# ../shared/data/cornell/unlabelled beside the repository), TRIGRASP_RAW_DIR (raw frames with their
# depth; default ../shared/data/cornell/raw).
set -euo pipefail

here="$(cd "$(dirname "$0")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
if [ $# -ne 1 ]; then
  echo "usage: clients/python/run-tests.sh TRIGRASP_BINARY" >&2
  exit 2
fi
bin="$1"
if [ ! -x "$bin" ] || [ -d "$bin" ]; then
  echo "run-tests.sh: $bin is not an executable file" >&2
  exit 2
fi
bin="$(cd "$(dirname "$bin")" && pwd)/$(basename "$bin")"
weights="$repo/weights/gnac-mbv2.safetensors"
python="${PYTHON:-python3}"
ready_timeout="${TRIGRASP_READY_TIMEOUT_S:-120}"
extras="${TRIGRASP_CLIENT_EXTRAS:-}"
export PYTHONDONTWRITEBYTECODE=1

work="$(mktemp -d)"
server_pid=""
stop_server() {
  [ -n "$server_pid" ] || return 0
  local pid="$server_pid" status=0
  server_pid=""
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
cleanup() {
  stop_server
  rm -rf "$work"
}
trap cleanup EXIT
trap 'exit 130' INT TERM
trap 'echo "FAIL: run-tests.sh line $LINENO: a command failed (exit status $?)" >&2' ERR

server_log_tail() {
  echo "-- last lines of the server's log:"
  tail -n 40 "$work/server.log" || true
}

port="$("$python" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')"
url="http://127.0.0.1:$port"
echo "== server: $bin serve on $url (cpu backend, 1 worker, $weights)"
"$bin" serve --addr "127.0.0.1:$port" --backend cpu --workers 1 --weights "$weights" \
  >"$work/server.log" 2>&1 &
server_pid=$!

# The venv is made while the server loads its weights.
spec="$work/client"
mkdir -p "$spec"
cp -R "$here/pyproject.toml" "$here/README.md" "$here/src" "$spec/"
rm -rf "$spec/src/"*.egg-info
if [ -n "$extras" ]; then spec="$spec[$extras]"; fi
echo "== venv: $python -m venv; pip install ./clients/python${extras:+[$extras]}"
"$python" -m venv "$work/venv"
"$work/venv/bin/python" -m pip install -q --disable-pip-version-check "$spec"
"$work/venv/bin/python" - <<'EOF'
import importlib.metadata as metadata
import trigrasp_client
required = [r for r in metadata.requires("trigrasp-client") or [] if "extra ==" not in r]
assert not required, f"the client must need only the standard library, it requires {required}"
print(f"   trigrasp_client {trigrasp_client.__version__} from {trigrasp_client.__file__}; "
      "required dependencies: none")
EOF

echo "== waiting for $url/health/ready (at most ${ready_timeout} s)"
start=$SECONDS
until "$work/venv/bin/python" -c '
import sys, urllib.request
try:
    urllib.request.urlopen(sys.argv[1] + "/health/ready", timeout=2).close()
except Exception:
    sys.exit(1)' "$url"; do
  if ! kill -0 "$server_pid" 2>/dev/null; then
    echo "FAIL: the server exited before it was ready"
    server_log_tail
    exit 1
  fi
  if [ $((SECONDS - start)) -ge "$ready_timeout" ]; then
    echo "FAIL: the server was not ready within ${ready_timeout} s"
    server_log_tail
    exit 1
  fi
  sleep 0.25
done
echo "   ready after $((SECONDS - start)) s"

echo "== tests (unit + integration, TRIGRASP_URL=$url)"
rc=0
(cd "$work" && TRIGRASP_URL="$url" "$work/venv/bin/python" "$here/tests/run.py" --require-integration) || rc=$?

if ! kill -0 "$server_pid" 2>/dev/null; then
  echo "FAIL: the server died during the tests"
  rc=1
fi
stop_server
if [ "$rc" -ne 0 ]; then
  server_log_tail
  echo "== Python client tests FAILED"
else
  echo "== Python client tests passed"
fi
exit "$rc"
