#!/usr/bin/env bash
# Triton's client against a live trigrasp server, over the KServe v2 HTTP and gRPC protocols:
#
#   clients/triton/run-tests.sh TRIGRASP_BINARY
#
# Starts `TRIGRASP_BINARY serve` on free 127.0.0.1 ports (HTTP and --grpc-addr; cpu backend, 1
# worker, the shipped weights), makes or reuses the test venv clients/triton/.venv (gitignored)
# with tritonclient[http,grpc], numpy and pillow from PyPI, waits for /v2/health/ready
# (bounded), runs test_triton.py (health, metadata, inference of a Cornell frame over both
# transports; the grasps must equal POST /v1/grasps's), stops the server with SIGTERM and
# exits non-zero when anything failed.
#
# Environment: PYTHON (default python3), TRIGRASP_TRITON_VENV (default clients/triton/.venv),
# TRIGRASP_READY_TIMEOUT_S (default 120), TRIGRASP_FRAMES_DIR (Cornell frames; default
# ../shared/data/cornell/unlabelled beside the repository).
set -euo pipefail

here="$(cd "$(dirname "$0")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
if [ $# -ne 1 ]; then
  echo "usage: clients/triton/run-tests.sh TRIGRASP_BINARY" >&2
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
venv="${TRIGRASP_TRITON_VENV:-$here/.venv}"
ready_timeout="${TRIGRASP_READY_TIMEOUT_S:-120}"
frames="${TRIGRASP_FRAMES_DIR:-$repo/../shared/data/cornell/unlabelled}"
export PYTHONDONTWRITEBYTECODE=1

frame="$(find "$frames" -maxdepth 1 -name '*.png' | sort | head -n 1)"
if [ -z "$frame" ]; then
  echo "FAIL: no Cornell frame (*.png) in $frames" >&2
  exit 1
fi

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

free_port() {
  "$python" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}
port="$(free_port)"
grpc_port="$(free_port)"
while [ "$grpc_port" = "$port" ]; do grpc_port="$(free_port)"; done
url="http://127.0.0.1:$port"
echo "== server: $bin serve on $url, gRPC on 127.0.0.1:$grpc_port (cpu backend, 1 worker)"
"$bin" serve --addr "127.0.0.1:$port" --grpc-addr "127.0.0.1:$grpc_port" --backend cpu \
  --workers 1 --weights "$weights" >"$work/server.log" 2>&1 &
server_pid=$!

# The venv is made (or checked) while the server loads its weights.
if ! "$venv/bin/python" -c 'import tritonclient.http, tritonclient.grpc, numpy, PIL' 2>/dev/null; then
  echo "== venv $venv: pip install tritonclient[http,grpc] numpy pillow"
  rm -rf "$venv"
  "$python" -m venv "$venv"
  "$venv/bin/python" -m pip install -q --disable-pip-version-check \
    'tritonclient[http,grpc]' numpy pillow
fi
"$venv/bin/python" -c 'import importlib.metadata as m; print("   tritonclient", m.version("tritonclient"), "grpcio", m.version("grpcio"))'

echo "== waiting for $url/v2/health/ready (at most ${ready_timeout} s)"
start=$SECONDS
until "$venv/bin/python" -c '
import sys, urllib.request
try:
    urllib.request.urlopen(sys.argv[1] + "/v2/health/ready", timeout=2).close()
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

rc=0
TRIGRASP_URL="$url" TRIGRASP_GRPC="127.0.0.1:$grpc_port" TRIGRASP_FRAME="$frame" \
  "$venv/bin/python" "$here/test_triton.py" || rc=$?

if ! kill -0 "$server_pid" 2>/dev/null; then
  echo "FAIL: the server died during the tests"
  rc=1
fi
stop_server
if [ "$rc" -ne 0 ]; then
  server_log_tail
  echo "== tritonclient tests FAILED"
else
  echo "== tritonclient tests passed"
fi
exit "$rc"
