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
# shellcheck source=scripts/live-server.sh
. "$repo/scripts/live-server.sh"
bin="$(live_server_binary "clients/triton/run-tests.sh TRIGRASP_BINARY" "$@")"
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
# shellcheck disable=SC2329 # run by the EXIT trap
cleanup() {
  live_server_stop
  rm -rf "$work"
}
trap cleanup EXIT
trap 'exit 130' INT TERM
trap 'echo "FAIL: run-tests.sh line $LINENO: a command failed (exit status $?)" >&2' ERR

export PYTHON="$python"
port="$(live_server_free_port)"
grpc_port="$(live_server_free_port)"
while [ "$grpc_port" = "$port" ]; do grpc_port="$(live_server_free_port)"; done
url="http://127.0.0.1:$port"
echo "== server: $bin serve on $url, gRPC on 127.0.0.1:$grpc_port (cpu backend, 1 worker)"
live_server_start "$work/server.log" "$bin" serve --addr "127.0.0.1:$port" \
  --grpc-addr "127.0.0.1:$grpc_port" --backend cpu --workers 1 --weights "$weights"

# The venv is made (or checked) while the server loads its weights.
if ! "$venv/bin/python" -c 'import tritonclient.http, tritonclient.grpc, numpy, PIL' 2>/dev/null; then
  echo "== venv $venv: pip install tritonclient[http,grpc] numpy pillow"
  rm -rf "$venv"
  "$python" -m venv "$venv"
  "$venv/bin/python" -m pip install -q --disable-pip-version-check \
    'tritonclient[http,grpc]' numpy pillow
fi
"$venv/bin/python" -c 'import importlib.metadata as m; print("   tritonclient", m.version("tritonclient"), "grpcio", m.version("grpcio"))'

PYTHON="$venv/bin/python" live_server_wait_ready "$url/v2/health/ready" "$ready_timeout"

rc=0
TRIGRASP_URL="$url" TRIGRASP_GRPC="127.0.0.1:$grpc_port" TRIGRASP_FRAME="$frame" \
  "$venv/bin/python" "$here/test_triton.py" || rc=$?

if ! live_server_alive; then
  echo "FAIL: the server died during the tests"
  rc=1
fi
live_server_stop
if [ "$rc" -ne 0 ]; then
  live_server_log_tail
  echo "== tritonclient tests FAILED"
else
  echo "== tritonclient tests passed"
fi
exit "$rc"
