#!/usr/bin/env bash
# bench/gpu as CI runs it: the whole one-call GPU benchmark on Mesa's software adapter, its PyTorch
# rows on the CPU, at a small input so it takes about two minutes, then checks of what it wrote.
# It is the script a GPU host runs (the same code path up to the adapter and CUDA), so it cannot
# arrive there broken.
#
#   tests/bench_gpu/run.sh TRIGRASP_BINARY
#
# The Python side: bench/requirements.txt (torch from PyPI runs on the CPU), in the venv
# bench/run uses (bench/venv.sh: TRIGRASP_BENCH_VENV, .venv or bench/.venv), made when it lacks a
# pinned version.
set -euo pipefail
cd "$(dirname "$0")/../.."
binary=${1:?usage: tests/bench_gpu/run.sh TRIGRASP_BINARY}
# shellcheck source=bench/venv.sh
. bench/venv.sh
bench_venv
out=$(mktemp -d -t trigrasp-bench-gpu.XXXXXX)
runtime=$(mktemp -d -t trigrasp-bench-gpu-xdg.XXXXXX)
chmod 700 "$runtime"
trap 'rm -rf "$out" "$runtime"' EXIT
echo "== bench/gpu --adapter software --quick --size 64 --trigrasp-batches 1,2"
set +e
XDG_RUNTIME_DIR=$runtime bench/gpu --adapter software --quick --size 64 --trigrasp-batches 1,2 \
  --trigrasp "$binary" --python "$venv/bin/python" --out-dir "$out"
rc=$?
set -e
[ "$rc" = 0 ] || { echo "bench/gpu: exit $rc (0: every row measured)" >&2; exit 1; }
"$venv/bin/python" - "$out" <<'PY'
import json, sys
from pathlib import Path

out = Path(sys.argv[1])
doc = json.loads((out / "benchmarks-gpu.json").read_text())
md = (out / "benchmarks-gpu.md").read_text()
rows = {(r["system"], r["batch"]): r for r in doc["rows"]}
failures = []

def need(system, batch=1, diff=None):
    r = rows.get((system, batch))
    if r is None or "median_ms" not in r:
        failures.append(f"{system} @ batch {batch}: {r and (r.get('error') or r.get('not_measured'))}")
        return
    if not (r["median_ms"] > 0 and r["images_per_s"] > 0):
        failures.append(f"{system} @ batch {batch}: times {r['median_ms']} ms, {r['images_per_s']} images/s")
    if diff is not None and not (r.get("max_abs_diff") is not None and r["max_abs_diff"] <= diff):
        failures.append(f"{system}: max |diff| {r.get('max_abs_diff')} above {diff}")

need("trigrasp software f32", diff=1e-3)
need("trigrasp software f32 detector")
need("trigrasp software f32", batch=2)
need("trigrasp software f32 detector", batch=2)
f16 = rows.get(("trigrasp software f16", 1), {})
if "median_ms" in f16:
    need("trigrasp software f16", diff=0.1)
    need("trigrasp software f16 detector")
elif "not available" not in (f16.get("not_measured") or ""):
    failures.append(f"trigrasp software f16: neither measured nor said unavailable: {f16}")
need("pytorch cpu eager fp32", diff=1e-3)
if not any(s.startswith("pytorch cpu compiled") and "median_ms" in r for (s, _), r in rows.items()):
    failures.append("no compiled PyTorch row measured")
if not doc.get("profiles") or not doc.get("traffic"):
    failures.append("no per-node profile or traffic section")
for line in ("| trigrasp software f32 |", "## Images/s: batch 1 and the best batch"):
    if line not in md:
        failures.append(f"benchmarks-gpu.md lacks {line!r}")
if failures:
    print("bench/gpu checks FAILED:\n  " + "\n  ".join(failures), file=sys.stderr)
    sys.exit(1)
print(f"bench/gpu checks: {len(doc['rows'])} rows, every check passed")
PY
