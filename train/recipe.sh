#!/usr/bin/env bash
# The training recipe of the per-split models and the shipped all-data model (docs/accuracy.md).
# Usage, from train/ with the venv of train/README.md: ./recipe.sh iw|ow|all [threads]
# (iw, ow: the per-split models, whose test sets measure the recipe; all: the shipped model,
# trained the same way on every labelled id)
# Starts runs/recipe-<split>/, or resumes it from its last.pt when one is there: a long schedule
# runs in several pieces (a session's time is short), always with these same arguments.
# ./recipe.sh --print-args iw|ow|all: the recipe's gnac.train arguments, one a line (no --threads,
# --export, --name, --resume): train/gpu reads them from here, so the two cannot drift.
set -euo pipefail
cd "$(dirname "$0")"
recipe_args() {  # the recipe of split $1
  printf '%s\n' --split "$1" --select last --aspp-rates 1,3,6,9 \
    --epochs 60 --milestones 30,45,54 --val-every 5 --seed 42 --scale-range 0.6,1.7 --log-scale \
    --model-id "gnac-mbv2-aspp1369-$1-v4"
}
if [ "${1:-}" = --print-args ]; then
  recipe_args "${2:?usage: recipe.sh --print-args iw|ow|all}"
  exit 0
fi
split=${1:?usage: recipe.sh iw|ow|all [threads]}
threads=${2:-2}
python=${PYTHON:-../.venv/bin/python}
name="recipe-$split"
mkdir -p "runs/$name"
# A machine keeps $HOME between sessions but not the work tree's ignored files: take the last
# checkpoint back from the copy kept there when this checkout has none.
backup="${TRIGRASP_RUNS_BACKUP:-$HOME/.cache/trigrasp/runs}/$name"
if [ ! -f "runs/$name/last.pt" ] && [ -f "$backup/last.pt" ]; then
  cp -p "$backup"/* "runs/$name/"
fi
resume=()
[ -f "runs/$name/last.pt" ] && resume=(--resume auto)
export OMP_WAIT_POLICY=PASSIVE
mapfile -t args < <(recipe_args "$split")
exec "$python" -m gnac.train --name "$name" "${args[@]}" \
  --threads "$threads" --export "runs/$name/weights.safetensors" "${resume[@]}" >> "runs/$name/log.txt" 2>&1
