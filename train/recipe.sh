#!/usr/bin/env bash
# The training recipe of the per-split models and the shipped all-data model (docs/accuracy.md).
# Usage, from train/ with the venv of train/README.md:
#   ./recipe.sh iw|ow|all [--chunk-min N] [--threads T]
# (iw, ow: the per-split models, whose test sets measure the recipe; all: the shipped model,
# trained the same way on every labelled id)
# The run's state lives in state/recipe-<split>/ (committed: f16 weights + progress, about 10 MB,
# overwritten by every chunk; gnac/run_state.py) and its full checkpoint with the optimizer in
# $TRIGRASP_CHECKPOINTS/recipe-<split>/last.pt (default ~/.cache/trigrasp/checkpoints; never
# committed). Each call carries the run on from its state: exactly when the full checkpoint is at
# the committed position, else warm from the committed weights. With --chunk-min N it trains for
# N minutes, validates, writes the state and exits 0 within them; SIGTERM writes the state at once.
# The log goes to runs/recipe-<split>/log.txt (ignored) and, per chunk, into the state's progress.
# ./recipe.sh --print-args iw|ow|all: the recipe's gnac.train arguments, one a line (no --threads,
# --export, --name, --state-dir): train/gpu reads them from here, so the two cannot drift.
set -euo pipefail
cd "$(dirname "$0")"
recipe_args() {  # the recipe of split $1
  printf '%s\n' --split "$1" --select last --aspp-rates 1,3,6,9 \
    --epochs 60 --milestones 30,45,54 --val-every 5 --seed 42 --scale-range 0.6,1.7 --log-scale \
    --model-id "gnac-mbv2-aspp1369-$1-v4"
}
usage="usage: recipe.sh iw|ow|all [--chunk-min N] [--threads T]"
if [ "${1:-}" = --print-args ]; then
  recipe_args "${2:?usage: recipe.sh --print-args iw|ow|all}"
  exit 0
fi
split=${1:?$usage}
shift
case "$split" in iw|ow|all) ;; *) echo "$usage" >&2; exit 2 ;; esac
threads=2
chunk=()
while [ $# -gt 0 ]; do
  case "$1" in
    --chunk-min) chunk=(--chunk-min "${2:?$usage}"); shift 2 ;;
    --threads) threads=${2:?$usage}; shift 2 ;;
    [0-9]*) threads=$1; shift ;;  # the older positional form: recipe.sh SPLIT THREADS
    *) echo "$usage" >&2; exit 2 ;;
  esac
done
python=${PYTHON:-../.venv/bin/python}
name="recipe-$split"
checkpoints="${TRIGRASP_CHECKPOINTS:-$HOME/.cache/trigrasp/checkpoints}/$name"
mkdir -p "runs/$name" "$checkpoints"
export OMP_WAIT_POLICY=PASSIVE PYTHONUNBUFFERED=1
# Started with setsid (its own session), the chunk has an autogroup of its own, and the kernel
# shares the CPU between autogroups before it looks at nice: give the group this process's nice,
# so `nice -n 19` really yields to builds and benchmarks.
if [ -w /proc/self/autogroup ]; then nice > /proc/self/autogroup 2>/dev/null || true; fi
mapfile -t args < <(recipe_args "$split")
# exec: a SIGTERM sent to this script's process reaches gnac.train itself
exec "$python" -m gnac.train --name "$name" "${args[@]}" --threads "$threads" \
  --state-dir "state/$name" --checkpoint-dir "$checkpoints" \
  --export "runs/$name/weights.safetensors" "${chunk[@]}" >> "runs/$name/log.txt" 2>&1
