# Sourced by bench/run and tests/bench_gpu/run.sh (from the repository root): bench_venv sets
# $venv to the Python environment of bench/requirements.txt, making it when it lacks a pinned
# version: $TRIGRASP_BENCH_VENV when set, else .venv when it already holds every pinned version,
# else bench/.venv.
# shellcheck shell=bash

venv_ok() { [ -x "$1/bin/python" ] && "$1/bin/python" bench/peers.py check-env 2>/dev/null; }

bench_venv() {
  if [ -n "${TRIGRASP_BENCH_VENV:-}" ]; then
    venv="$TRIGRASP_BENCH_VENV"
  elif venv_ok .venv; then
    venv=.venv
  else
    venv=bench/.venv
  fi
  if ! venv_ok "$venv"; then
    echo "bench: installing bench/requirements.txt into $venv (several GB with torch's CUDA packages)" >&2
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet -r bench/requirements.txt >&2
    "$venv/bin/python" bench/peers.py check-env
  fi
}
