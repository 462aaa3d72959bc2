"""The Python peers of bench/run: GNAC's PyTorch twin (train/gnac) run by PyTorch, by ONNX Runtime
and by OpenVINO on the shipped weights, one system per process so that each one's peak RSS is its own.

    peers.py check-env                      exit 0 when this interpreter has bench/requirements.txt
    peers.py export --weights W --size S --out M.onnx
    peers.py run SYSTEM --weights W --input X.f32 --size S [--onnx M.onnx] [--reference Y.f32] ...

`run` prints one JSON object: the forward pass's median, min, max, p90 (ms) and runs after
warm-up, the setup time (load, compile), the largest absolute difference of the outputs from
`--reference` (trigrasp's outputs on the same input, raw little-endian f32: confidence, angle,
width), versions, or `error` with the reason when the system could not run, or `unsupported` with
the reason when this CPU lacks what the system needs (OpenVINO bf16 without BF16 among the CPU
plugin's OPTIMIZATION_CAPABILITIES). SYSTEM is one of SYSTEMS. Only the torch systems and `export`
import torch; `onnxruntime` imports numpy and onnxruntime alone, the `openvino-*` systems numpy
and openvino alone (both read the ONNX file `export` wrote).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
import traceback
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
REQUIREMENTS = ROOT / "bench" / "requirements.txt"

SYSTEMS = {
    "torch-eager": "PyTorch eager fp32, NCHW",
    "torch-eager-cl": "PyTorch eager fp32, channels-last",
    "torch-compile-bf16": "PyTorch torch.compile (inductor, freezing), bf16 autocast, channels-last",
    "onnxruntime": "ONNX Runtime fp32 (CPU provider, all graph optimisations)",
    "openvino-f32": "OpenVINO fp32 (CPU plugin, PERFORMANCE_HINT=LATENCY, INFERENCE_PRECISION_HINT=f32)",
    "openvino-bf16": "OpenVINO bf16 (CPU plugin, PERFORMANCE_HINT=LATENCY, INFERENCE_PRECISION_HINT=bf16)",
}


class Unsupported(Exception):
    """This CPU lacks what the system needs: recorded as `unsupported`, not as a failure."""


def pinned() -> dict[str, str]:
    """name -> version of every `name==version` line of bench/requirements.txt."""
    pins = {}
    for line in REQUIREMENTS.read_text().splitlines():
        m = re.match(r"^([A-Za-z0-9_.-]+)==([^\s#]+)", line.strip())
        if m:
            pins[m.group(1)] = m.group(2)
    return pins


def check_env() -> int:
    """0 when every pinned package is installed at its version, else 1 (and what differs)."""
    wrong = []
    for name, version in pinned().items():
        try:
            have = metadata.version(name)
        except metadata.PackageNotFoundError:
            have = None
        if have is None or have.split("+")[0] != version:
            wrong.append(f"{name}: want {version}, have {have}")
    for w in wrong:
        print(w, file=sys.stderr)
    return 1 if wrong else 0


def spread(times_ms: list[float]) -> dict:
    """median (upper middle), min, max, p90 (nearest rank) and count, as trigrasp reports them."""
    t = sorted(times_ms)
    n = len(t)
    return {"median_ms": t[n // 2], "min_ms": t[0], "max_ms": t[-1],
            "p90_ms": t[max(1, -(-9 * n // 10)) - 1], "runs": n}


def timed(fn, warmup: int, runs: int) -> tuple[dict, object]:
    """Calls fn() `warmup` times untimed, then `runs` times timed; (spread, last result)."""
    out = None
    for _ in range(warmup):
        out = fn()
    times = []
    for _ in range(runs):
        start = time.perf_counter_ns()
        out = fn()
        times.append((time.perf_counter_ns() - start) / 1e6)
    return spread(times), out


def load_twin(weights: Path):
    """The eval-mode PyTorch twin computing exactly the weights file's network (fp32)."""
    sys.path.insert(0, str(ROOT / "train"))
    from gnac.export import load_folded  # noqa: E402  (train/ is not a package on sys.path)

    model, _ = load_folded(weights)
    return model.float().eval()


def read_f32(path: Path, shape=None):
    import numpy as np

    a = np.fromfile(path, dtype="<f4")
    return a.reshape(shape) if shape is not None else a


def max_abs_diff(outputs, reference: Path | None) -> float | None:
    """Largest |a - b| between the concatenated outputs and the reference file."""
    if reference is None:
        return None
    import numpy as np

    flat = np.concatenate([np.asarray(o, dtype=np.float32).reshape(-1) for o in outputs])
    ref = read_f32(reference)
    if ref.shape != flat.shape:
        raise ValueError(f"reference holds {ref.size} values, the outputs {flat.size}")
    return float(np.max(np.abs(flat - ref)))


def torch_system(system: str, args) -> tuple[dict, object, dict]:
    """(spread, outputs as numpy, extra facts) of one torch system."""
    import torch

    torch.set_num_threads(args.threads)
    torch.set_num_interop_threads(1)
    start = time.perf_counter()
    model = load_twin(args.weights)
    x = torch.from_numpy(read_f32(args.input, (1, 3, args.size, args.size)).copy())
    extra = {"torch": torch.__version__, "threads": torch.get_num_threads(),
             # What ATEN_CPU_CAPABILITY (the AVX2-only rows) left PyTorch's own kernels.
             "cpu_capability": torch.backends.cpu.get_cpu_capability()}
    if system in ("torch-eager-cl", "torch-compile-bf16"):
        model = model.to(memory_format=torch.channels_last)
        x = x.contiguous(memory_format=torch.channels_last)
    if system == "torch-compile-bf16":
        import torch._inductor.config as inductor

        inductor.freezing = True  # constant weights folded and prepacked: PyTorch's CPU inference recipe
        compiled = torch.compile(model)

        def forward():
            with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
                return compiled(x)

        compile_start = time.perf_counter()
        forward()  # compiles
        extra["compile_s"] = time.perf_counter() - compile_start
    else:
        def forward():
            with torch.inference_mode():
                return model(x)
    extra["setup_s"] = time.perf_counter() - start
    stats, out = timed(forward, args.warmup, args.runs)
    return stats, [o.float().numpy() for o in out], extra


def onnxruntime_system(args) -> tuple[dict, object, dict]:
    """(spread, outputs, extra facts) of ONNX Runtime on the exported model."""
    import onnxruntime as ort

    start = time.perf_counter()
    options = ort.SessionOptions()
    options.intra_op_num_threads = args.threads
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    session = ort.InferenceSession(str(args.onnx), options, providers=["CPUExecutionProvider"])
    name = session.get_inputs()[0].name
    x = read_f32(args.input, (1, 3, args.size, args.size)).copy()
    extra = {"onnxruntime": ort.__version__, "threads": args.threads, "setup_s": time.perf_counter() - start}
    stats, out = timed(lambda: session.run(None, {name: x}), args.warmup, args.runs)
    return stats, out, extra


def openvino_system(precision: str, args) -> tuple[dict, object, dict]:
    """(spread, outputs, extra facts) of OpenVINO's CPU plugin on the exported model, compiled
    for latency on `args.threads` threads with inference precision `precision` (f32 or bf16)."""
    import openvino as ov

    start = time.perf_counter()
    core = ov.Core()
    capabilities = [str(c) for c in core.get_property("CPU", "OPTIMIZATION_CAPABILITIES")]
    extra = {"openvino": metadata.version("openvino"), "openvino_build": ov.get_version(),
             "cpu_capabilities": capabilities}
    if precision == "bf16" and "BF16" not in capabilities:
        raise Unsupported("this CPU has no BF16 among OpenVINO's CPU OPTIMIZATION_CAPABILITIES "
                          f"({', '.join(capabilities)})")
    config = {"PERFORMANCE_HINT": "LATENCY", "INFERENCE_NUM_THREADS": args.threads,
              "INFERENCE_PRECISION_HINT": precision}
    compiled = core.compile_model(core.read_model(str(args.onnx)), "CPU", config)
    # What the plugin settled on, to show the hints were taken as given.
    for key in ("PERFORMANCE_HINT", "INFERENCE_NUM_THREADS", "INFERENCE_PRECISION_HINT", "NUM_STREAMS"):
        value = compiled.get_property(key)
        extra[key.lower()] = value.get_type_name() if isinstance(value, ov.Type) else str(value)
    if extra["inference_precision_hint"] != precision:
        raise RuntimeError(f"asked for INFERENCE_PRECISION_HINT {precision}, the compiled model has "
                           f"{extra['inference_precision_hint']}")
    # The kernels each node compiled to (jit_avx512_FP32, brgconv_avx512_amx, jit_avx2...): what
    # ONEDNN_MAX_CPU_ISA (the AVX2-only rows) really limited, counted by name.
    kinds: dict[str, int] = {}
    for op in compiled.get_runtime_model().get_ops():
        info = op.get_rt_info()
        if "primitiveType" in info:
            kind = info["primitiveType"].astype(str)
            kinds[kind] = kinds.get(kind, 0) + 1
    extra["primitive_types"] = dict(sorted(kinds.items(), key=lambda kv: -kv[1]))
    request = compiled.create_infer_request()
    x = read_f32(args.input, (1, 3, args.size, args.size)).copy()
    extra.update(threads=args.threads, setup_s=time.perf_counter() - start)
    # The reference's order (export's output names), else the graph's.
    by_name = {name: o for o in compiled.outputs for name in o.get_names()}
    wanted = ("confidence", "angle", "width")
    outputs = [by_name[n] for n in wanted] if all(n in by_name for n in wanted) else list(compiled.outputs)

    def forward():
        result = request.infer({0: x})
        return [result[o] for o in outputs]

    stats, out = timed(forward, args.warmup, args.runs)
    return stats, out, extra


def export(args) -> dict:
    """Exports the twin with the weights to ONNX at [1, 3, size, size]; tries the dynamo
    exporter first, then the TorchScript one; returns which one wrote the file."""
    import torch

    model = load_twin(args.weights)
    x = torch.zeros(1, 3, args.size, args.size)
    names = {"input_names": ["input"], "output_names": ["confidence", "angle", "width"]}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    failures = {}
    for exporter, dynamo in (("dynamo", True), ("torchscript", False)):
        try:
            torch.onnx.export(model, (x,), str(args.out), dynamo=dynamo, **names)
            return {"exporter": exporter, "torch": torch.__version__, "failed": failures}
        except Exception as e:  # noqa: BLE001  (the next exporter gets its chance; both reasons are reported)
            failures[exporter] = f"{type(e).__name__}: {e}"[:500]
    raise RuntimeError(f"ONNX export failed: {failures}")


def run(args) -> dict:
    result = {"system": args.system, "what": SYSTEMS[args.system]}
    try:
        if args.system == "onnxruntime":
            stats, out, extra = onnxruntime_system(args)
        elif args.system.startswith("openvino-"):
            stats, out, extra = openvino_system(args.system.removeprefix("openvino-"), args)
        else:
            stats, out, extra = torch_system(args.system, args)
        result.update(stats)
        result.update(extra)
        result["max_abs_diff"] = max_abs_diff(out, args.reference)
    except Unsupported as e:
        result["unsupported"] = str(e)
    except Exception as e:  # noqa: BLE001  (a peer that cannot run is recorded as such, not faked)
        result["error"] = f"{type(e).__name__}: {e}"[:2000]
        result["traceback"] = traceback.format_exc()[-4000:]
    return result


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    sub.add_parser("check-env", help="exit 0 when bench/requirements.txt is installed here")
    ex = sub.add_parser("export", help="export the PyTorch twin with the weights to ONNX")
    ex.add_argument("--weights", type=Path, required=True)
    ex.add_argument("--size", type=int, default=320)
    ex.add_argument("--out", type=Path, required=True)
    rn = sub.add_parser("run", help="time one system's forward pass")
    rn.add_argument("system", choices=sorted(SYSTEMS))
    rn.add_argument("--weights", type=Path, required=True)
    rn.add_argument("--input", type=Path, required=True, help="[1,3,S,S] raw little-endian f32")
    rn.add_argument("--size", type=int, default=320)
    rn.add_argument("--onnx", type=Path, help="the exported model (onnxruntime, openvino-*)")
    rn.add_argument("--reference", type=Path, help="trigrasp's outputs on the same input")
    rn.add_argument("--threads", type=int, default=2)
    rn.add_argument("--warmup", type=int, default=5)
    rn.add_argument("--runs", type=int, default=50)
    args = ap.parse_args()
    if args.command == "check-env":
        return check_env()
    if args.command == "export":
        print(json.dumps(export(args)))
        return 0
    print(json.dumps(run(args)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
