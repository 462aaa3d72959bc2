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
# shellcheck source=scripts/live-server.sh
. "$repo/scripts/live-server.sh"
bin="$(live_server_binary "clients/python/run-tests.sh TRIGRASP_BINARY" "$@")"
weights="$repo/weights/gnac-mbv2.safetensors"
python="${PYTHON:-python3}"
ready_timeout="${TRIGRASP_READY_TIMEOUT_S:-120}"
extras="${TRIGRASP_CLIENT_EXTRAS:-}"
export PYTHONDONTWRITEBYTECODE=1

work="$(mktemp -d)"
# shellcheck disable=SC2329 # run by the EXIT trap
cleanup() {
  live_server_stop
  rm -rf "$work"
}
trap cleanup EXIT
trap 'exit 130' INT TERM
trap 'echo "FAIL: run-tests.sh line $LINENO: a command failed (exit status $?)" >&2' ERR

port="$(PYTHON="$python" live_server_free_port)"
url="http://127.0.0.1:$port"
echo "== server: $bin serve on $url (cpu backend, 1 worker, $weights)"
live_server_start "$work/server.log" \
  "$bin" serve --addr "127.0.0.1:$port" --backend cpu --workers 1 --weights "$weights"

# The venv is made while the server loads its weights.
spec="$work/client"
mkdir -p "$spec"
cp -R "$here/pyproject.toml" "$here/README.md" "$here/src" "$spec/"
rm -rf "$spec/src/"*.egg-info
if [ -n "$extras" ]; then spec="${spec}[$extras]"; fi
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

PYTHON="$work/venv/bin/python" live_server_wait_ready "$url/health/ready" "$ready_timeout"

echo "== tests (unit + integration, TRIGRASP_URL=$url)"
rc=0
(cd "$work" && TRIGRASP_URL="$url" "$work/venv/bin/python" "$here/tests/run.py" --require-integration) || rc=$?

if ! live_server_alive; then
  echo "FAIL: the server died during the tests"
  rc=1
fi
live_server_stop
if [ "$rc" -ne 0 ]; then
  live_server_log_tail
  echo "== Python client tests FAILED"
else
  echo "== Python client tests passed"
fi
exit "$rc"
