#!/usr/bin/env bash
# The schema-driven API tester (Schemathesis, from PyPI, in its own venv) against a live server:
#
#   tests/schemathesis/run.sh TRIGRASP_BINARY [more `st run` options]
#
# Starts TRIGRASP_BINARY serve (the small test model, cpu backend) on a free loopback port, runs
# every check of `st run` over /openapi.json (all operations but the v2 inference ones, below) (tests/schemathesis/schemathesis.toml says which
# answers a schema-valid request may get), stops the server, and fails on any failure.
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
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
log="$(mktemp)"
"$bin" serve --addr "127.0.0.1:$port" --backend cpu \
  --weights "$repo/tests/golden/mbv2_aspp1246/weights.safetensors" >"$log" 2>&1 &
pid=$!
trap 'kill "$pid" 2>/dev/null || true; wait "$pid" 2>/dev/null || true; rm -f "$log"' EXIT
ready() {
  python3 -c 'import sys, urllib.request; urllib.request.urlopen(sys.argv[1], timeout=2)' \
    "http://127.0.0.1:$port/health/ready" >/dev/null 2>&1
}
for _ in $(seq 1 600); do
  if ready; then
    break
  fi
  if ! kill -0 "$pid" 2>/dev/null; then
    echo "schemathesis: the server exited:" >&2
    cat "$log" >&2
    exit 1
  fi
  sleep 0.2
done
ready || { echo "schemathesis: the server did not become ready" >&2; exit 1; }
# The KServe v2 inference operations are left out: their bodies are the protocol's tensors,
# whose constraints (a shape that goes with the datatype, the binary extension's byte counts)
# a JSON schema cannot state; tritonclient (the protocol's reference client,
# clients/triton/run-tests.sh) and tests/kserve.rs test them. Every other route, the /v2 health
# and metadata ones included, is checked.
"$venv/bin/st" --config-file "$here/schemathesis.toml" run "http://127.0.0.1:$port/openapi.json" \
  --exclude-path-regex '/infer$' --checks all --max-examples "${TRIGRASP_SCHEMATHESIS_EXAMPLES:-100}" --workers 2 --seed 1 \
  --no-color "$@"
