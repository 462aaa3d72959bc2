#!/usr/bin/env bash
# The schema-driven API tester (Schemathesis, from PyPI, in its own venv) against a live server:
#
#   tests/schemathesis/run.sh TRIGRASP_BINARY [more `st run` options]
#
# Starts TRIGRASP_BINARY serve (the small test model, cpu backend) on a free loopback port, runs
# every check of `st run` over /openapi.json (all operations but the v2 inference ones, below) (tests/schemathesis/schemathesis.toml says which
# answers a schema-valid request may get), stops the server, and fails on any failure.
# The hooks of real_png.py add an explicit example to POST /v1/grasps, a real camera frame
# (${TRIGRASP_SCHEMATHESIS_PNG:-../shared/data/cornell/unlabelled/pcd0251r.png}), which must get
# 200 with its grasps (their check `real_png_gets_200`, which also fails the run if it was never sent).
# The venv is cached at ${TRIGRASP_SCHEMATHESIS_VENV:-$HOME/.cache/trigrasp/schemathesis-venv}.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
if [ $# -lt 1 ]; then
  echo "usage: tests/schemathesis/run.sh TRIGRASP_BINARY [st run options]" >&2
  exit 2
fi
bin="$1"
shift
version=4.32.5
venv="${TRIGRASP_SCHEMATHESIS_VENV:-$HOME/.cache/trigrasp/schemathesis-venv}"
if ! "$venv/bin/st" --version 2>/dev/null | grep -q "$version"; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet --disable-pip-version-check "schemathesis==$version"
fi
png="${TRIGRASP_SCHEMATHESIS_PNG:-$repo/../shared/data/cornell/unlabelled/pcd0251r.png}"
if [ ! -f "$png" ]; then
  echo "tests/schemathesis/run.sh: the example PNG $png is missing" >&2
  exit 2
fi
# shellcheck source=scripts/live-server.sh
. "$repo/scripts/live-server.sh"
port=$(live_server_free_port)
log="$(mktemp)"
trap 'live_server_stop; rm -f "$log"' EXIT
live_server_start "$log" "$bin" serve --addr "127.0.0.1:$port" --backend cpu \
  --weights "$repo/tests/golden/mbv2_aspp1246/weights.safetensors"
live_server_wait_ready "http://127.0.0.1:$port/health/ready" 120
# The KServe v2 inference operations are left out: their bodies are the protocol's tensors,
# whose constraints (a shape that goes with the datatype, the binary extension's byte counts)
# a JSON schema cannot state; tritonclient (the protocol's reference client,
# clients/triton/run-tests.sh) and tests/kserve.rs test them. Every other route, the /v2 health
# and metadata ones included, is checked.
TRIGRASP_SCHEMATHESIS_PNG="$png" SCHEMATHESIS_HOOKS="$here/real_png.py" \
  "$venv/bin/st" --config-file "$here/schemathesis.toml" run "http://127.0.0.1:$port/openapi.json" \
  --exclude-path-regex '/infer$' --checks all --max-examples "${TRIGRASP_SCHEMATHESIS_EXAMPLES:-100}" --workers 2 --seed 1 \
  --no-color "$@"
