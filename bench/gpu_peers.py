"""bench/gpu's driver and its PyTorch worker: GNAC on one GPU, trigrasp's WGSL kernels (wgpu)
against PyTorch CUDA, on the same weights and the same input tensor, in one run.

    gpu_peers.py drive [--adapter hardware|software] [--quick] [--runs N] ...   (what bench/gpu runs)
    gpu_peers.py worker --device cuda|cpu --systems S,... --input X.f32 ...    one JSON line per event
    gpu_peers.py probe --device cuda|cpu                                        torch and CUDA facts, one JSON line

`drive` needs the standard library and numpy alone; it starts the workers with its own
interpreter (bench/gpu's `--python`). Steps, each printed with its elapsed time:

 1. the Vulkan loader: when `ldconfig -p` lists no libvulkan, the carried `.gl/*.deb` are unpacked
    into / (root only; the device README's recipe) and ldconfig rerun;
 2. the adapter: `trigrasp devices --adapter A`; for hardware, when none is found and the NVIDIA
    container's ICD file exists, again with VK_DRIVER_FILES and __EGL_VENDOR_LIBRARY_FILENAMES
    set to it; the card from `nvidia-smi` where there is one;
 3. trigrasp cpu (native f32), a few runs: saves the input tensor every system gets and the
    outputs the gpu row is checked against;
 4. trigrasp on the adapter (`--backend gpu`, or `software` with `--adapter software`) in f32,
    saving its outputs, the reference of every PyTorch row: the forward, the detector's inference
    (confidence map read back, heads gathered at 5 peaks), the per-node table (`--nodes`: GPU
    timestamp queries, or the binary's reason there are none) and the forward's dispatches and
    bytes (`traffic`); then f16 the same way when `--precision f16` at 32x32 runs, else rows saying
    "not available: <the binary's error>";
 5. PyTorch eager fp32 and fp16 (bf16 autocast on the CPU), batches 1, 8 and 32, one worker process;
 6. PyTorch torch.compile in fp16, `--compile-mode` reduce-overhead (default), max-autotune or
    both (CUDA graphs either way), a worker process each, their batches as the time budget allows
    (each new batch size compiles again);
 7. the report: OUT/benchmarks-gpu.md and OUT/benchmarks-gpu.json (OUT: docs/, or
    bench/out/gpu-software/ with --adapter software, or --out-dir).

Workers stream one JSON object per line (env, start, row, skip, fatal) so that a worker killed
at the time budget keeps the rows it finished.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from datetime import datetime, timezone
from pathlib import Path

BENCH = Path(__file__).resolve().parent
ROOT = BENCH.parent
WEIGHTS = ROOT / "weights" / "gnac-mbv2.safetensors"
# The frame bench/run uses; on a GPU host (no ../shared there) copy it to bench/out/pcd0251r.png
# and carry that path.
FRAMES = (ROOT.parent / "shared" / "data" / "cornell" / "unlabelled" / "pcd0251r.png",
          ROOT / "bench" / "out" / "pcd0251r.png")
NVIDIA_ICD = Path("/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json")
NVIDIA_EGL = Path("/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json")

# The PyTorch systems: name -> (dtype, torch.compile mode or None for eager, channels_last). "half" is
# `.half()` model and input on CUDA; on the CPU it becomes bf16 autocast (fp16 is not timed on the CPU).
# Both compile modes capture CUDA graphs on CUDA; max-autotune also searches kernel configurations.
TORCH_SYSTEMS = {
    "eager-fp32": ("float32", None, False),
    "eager-fp16": ("half", None, True),
    "compile-fp16": ("half", "reduce-overhead", True),
    "compile-fp16-max-autotune": ("half", "max-autotune", True),
}
# Seconds kept free for each compiled worker still to come (a first compile and its runs).
COMPILE_RESERVE_S = 150.0
# --compile-mode -> the compiled systems it runs, in order.
COMPILE_MODES = {
    "reduce-overhead": ["compile-fp16"],
    "max-autotune": ["compile-fp16-max-autotune"],
    "both": ["compile-fp16", "compile-fp16-max-autotune"],
}


class Fatal(Exception):
    """A reason to stop with a message, not a traceback."""


def emit(obj: dict) -> None:
    print(json.dumps(obj), flush=True)


# ================================================================ worker (imports torch)

def row_name(system: str, device: str) -> str:
    dtype, mode, cl = TORCH_SYSTEMS[system]
    if device == "cuda":
        if mode:
            return f"pytorch compiled fp16 ({mode}: CUDA graphs)"
        return "pytorch eager fp32 (TF32 off)" if dtype == "float32" else "pytorch eager fp16"
    if mode:
        return f"pytorch cpu compiled bf16 autocast ({mode}; no CUDA graphs on the CPU)"
    return "pytorch cpu eager fp32" if dtype == "float32" else "pytorch cpu eager bf16 autocast"


def probe(args) -> int:
    try:
        import torch
    except Exception as e:  # noqa: BLE001  (reported, not raised)
        emit({"event": "env", "error": f"cannot import torch: {type(e).__name__}: {e}"})
        return 0
    facts = {"event": "env", "torch": torch.__version__, "cuda_build": torch.version.cuda,
             "cuda_available": torch.cuda.is_available(), "threads": torch.get_num_threads()}
    if facts["cuda_available"]:
        facts["cuda_device"] = torch.cuda.get_device_name(0)
        facts["cudnn"] = torch.backends.cudnn.version()
        facts["cuda_capability"] = ".".join(map(str, torch.cuda.get_device_capability(0)))
    emit(facts)
    return 0


def worker(args) -> int:
    """Times each system at each batch; one JSON line per event. Never raises for a system that
    fails: the row says `error`."""
    sys.path.insert(0, str(BENCH))
    from peers import load_twin, max_abs_diff, read_f32, spread  # noqa: E402  (stdlib-only imports at load)

    import torch

    device = args.device
    facts = {"event": "env", "torch": torch.__version__, "cuda_build": torch.version.cuda,
             "cuda_available": torch.cuda.is_available(), "threads": torch.get_num_threads()}
    if device == "cuda":
        if not torch.cuda.is_available():
            emit({**facts, "event": "fatal", "error": f"PyTorch {torch.__version__} sees no CUDA device"})
            return 0
        facts.update(cuda_device=torch.cuda.get_device_name(0), cudnn=torch.backends.cudnn.version())
        # fp32 means fp32 (trigrasp's f32 kernels are plain f32): no TF32 in convolutions or matmuls.
        torch.backends.cudnn.allow_tf32 = False
        torch.backends.cuda.matmul.allow_tf32 = False
        torch.backends.cudnn.benchmark = True  # cuDNN picks its fastest algorithm per shape (in warm-up)
    emit(facts)
    sync = torch.cuda.synchronize if device == "cuda" else (lambda: None)
    deadline = args.deadline or float("inf")

    base = load_twin(args.weights)
    x1 = torch.from_numpy(read_f32(args.input, (1, 3, args.size, args.size)).copy())

    for system in args.systems:
        dtype, mode, channels_last = TORCH_SYSTEMS[system]
        compiled = mode is not None
        name = row_name(system, device)
        half_on_cpu = dtype == "half" and device == "cpu"
        try:
            model = load_twin(args.weights) if compiled or dtype != "float32" else base
            model = model.to(device)
            if dtype == "half" and device == "cuda":
                model = model.half()
            if channels_last:
                model = model.to(memory_format=torch.channels_last)
            if compiled:
                model = torch.compile(model, mode=mode, dynamic=False)
        except Exception as e:  # noqa: BLE001
            emit({"event": "row", "system": name, "batch": args.batches[0], "error": f"{type(e).__name__}: {e}"[:1500],
                  "traceback": traceback.format_exc()[-3000:]})
            continue
        last = None  # (batch, seconds the whole measurement took, compile seconds)
        for batch in (args.compile_batches if compiled else args.batches):
            if last is not None:
                lb, lwall, lcomp = last
                estimate = lcomp + (lwall - lcomp) * batch / lb
                if time.time() + estimate > deadline:
                    emit({"event": "skip", "system": name, "batch": batch,
                          "reason": f"the time budget: about {estimate:.0f} s needed, "
                                    f"{max(0.0, deadline - time.time()):.0f} s left"})
                    continue
            emit({"event": "start", "system": name, "batch": batch})
            began = time.perf_counter()
            try:
                x = x1.repeat(batch, 1, 1, 1).to(device)
                if dtype == "half" and device == "cuda":
                    x = x.half()
                if channels_last:
                    x = x.contiguous(memory_format=torch.channels_last)

                def forward():
                    with torch.inference_mode():
                        if compiled:
                            torch.compiler.cudagraph_mark_step_begin()
                        if half_on_cpu:
                            with torch.autocast("cpu", dtype=torch.bfloat16):
                                return model(x)
                        return model(x)

                compile_s = 0.0
                if compiled:  # the first call at a new shape compiles (and captures the CUDA graph later)
                    sync()
                    t = time.perf_counter()
                    forward()
                    sync()
                    compile_s = time.perf_counter() - t
                out = None
                for _ in range(args.warmup):
                    out = forward()
                sync()
                times = []
                for _ in range(args.runs):
                    sync()
                    t = time.perf_counter_ns()
                    out = forward()
                    sync()
                    times.append((time.perf_counter_ns() - t) / 1e6)
                stats = spread(times)
                row = {"event": "row", "system": name, "batch": batch, **stats,
                       "images_per_s": batch / (stats["median_ms"] / 1000), "warmup": args.warmup}
                if compiled:
                    row["compile_s"] = compile_s
                if batch == 1:
                    row["max_abs_diff"] = max_abs_diff([o.float().cpu().numpy() for o in out], args.reference)
                del out, x
                if batch == 1 and device == "cuda":
                    # What trigrasp's times include: the input's upload from host memory and the three
                    # maps' read-back (each in the row's own dtype), around the same forward pass.
                    def forward_io():
                        with torch.inference_mode():
                            xd = x1.to(device)
                            if dtype == "half":
                                xd = xd.half()
                            if channels_last:
                                xd = xd.contiguous(memory_format=torch.channels_last)
                            if compiled:
                                torch.compiler.cudagraph_mark_step_begin()
                            return [o.cpu() for o in model(xd)]

                    try:
                        for _ in range(min(args.warmup, 3)):
                            forward_io()
                        io = []
                        for _ in range(args.runs):
                            sync()
                            t = time.perf_counter_ns()
                            forward_io()
                            sync()
                            io.append((time.perf_counter_ns() - t) / 1e6)
                        io_stats = spread(io)
                        row["with_host_io"] = {k: io_stats[k] for k in ("median_ms", "p90_ms", "runs")}
                    except Exception as e:  # noqa: BLE001  (the row itself stands)
                        row["with_host_io_error"] = f"{type(e).__name__}: {e}"[:800]
                wall = time.perf_counter() - began
                row["wall_s"] = wall
                last = (batch, wall, compile_s)
                emit(row)
            except Exception as e:  # noqa: BLE001  (out of memory at a large batch, a compiler failure...)
                emit({"event": "row", "system": name, "batch": batch, "error": f"{type(e).__name__}: {e}"[:1500],
                      "traceback": traceback.format_exc()[-3000:]})
            finally:
                if device == "cuda":
                    torch.cuda.empty_cache()
        del model
    return 0


# ================================================================ driver (stdlib + numpy)

T0 = time.perf_counter()


def log(message: str) -> None:
    print(f"[bench/gpu {time.perf_counter() - T0:6.1f} s] {message}", file=sys.stderr, flush=True)


class Steps:
    """Each step's name, seconds and outcome, printed as it ends and kept for the report."""

    def __init__(self) -> None:
        self.done: list[dict] = []

    def __call__(self, name: str):
        steps = self

        class Step:
            def __enter__(self):
                self.t = time.perf_counter()
                self.outcome = "done"
                log(f"{name} ...")
                return self

            def __exit__(self, kind, value, tb):
                seconds = time.perf_counter() - self.t
                if kind is not None and not issubclass(kind, Fatal):
                    self.outcome = f"failed: {kind.__name__}: {value}"
                steps.done.append({"step": name, "seconds": round(seconds, 1), "outcome": self.outcome})
                log(f"{name}: {self.outcome} ({seconds:.1f} s)")
                return False

        return Step()


def run(cmd: list[str], timeout: float, env: dict) -> subprocess.CompletedProcess:
    try:
        return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env, cwd=ROOT)
    except subprocess.TimeoutExpired as e:
        out = e.stdout.decode(errors="replace") if isinstance(e.stdout, bytes) else (e.stdout or "")
        return subprocess.CompletedProcess(cmd, 124, out, f"killed after {timeout:.0f} s")
    except OSError as e:
        return subprocess.CompletedProcess(cmd, 127, "", f"{type(e).__name__}: {e}")


def failure(p: subprocess.CompletedProcess) -> str:
    text = (p.stderr.strip() or p.stdout.strip())
    return f"exit {p.returncode}: {text[-700:]}"


def stream(cmd: list[str], timeout: float, env: dict, on_event) -> tuple[int, str]:
    """Runs a worker, handing each JSON line of its stdout to on_event as it comes; killed after
    `timeout`. (exit code, stderr tail); 124 when killed."""
    with tempfile.TemporaryFile(mode="w+") as err:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True, cwd=ROOT, env=env)

        def reader():
            for line in proc.stdout:
                line = line.strip()
                if line.startswith("{"):
                    try:
                        on_event(json.loads(line))
                    except json.JSONDecodeError:
                        pass

        thread = threading.Thread(target=reader, daemon=True)
        thread.start()
        try:
            rc = proc.wait(timeout=max(1.0, timeout))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            rc = 124
        thread.join(timeout=10)
        err.seek(0)
        tail = err.read()[-2000:]
    return rc, tail


def read_f32_np(path: Path):
    import numpy as np

    return np.fromfile(path, dtype="<f4")


def diff(a: Path, b: Path) -> float | None:
    if not (a.exists() and b.exists()):
        return None
    import numpy as np

    x, y = read_f32_np(a), read_f32_np(b)
    return float(np.max(np.abs(x - y))) if x.shape == y.shape else None


def shown(path) -> str:
    try:
        return str(Path(path).resolve().relative_to(ROOT))
    except ValueError:
        return str(path)


class Drive:
    def __init__(self, args) -> None:
        self.a = args
        self.steps = Steps()
        self.rows: list[dict] = []
        self.notes: list[str] = []
        self.facts: dict = {"adapter_kind": args.adapter}
        self.env = dict(os.environ)
        if not self.env.get("XDG_RUNTIME_DIR"):
            runtime = Path(tempfile.mkdtemp(prefix="bench-gpu-xdg-"))
            runtime.chmod(0o700)
            self.env["XDG_RUNTIME_DIR"] = str(runtime)
        self.scratch = Path(tempfile.mkdtemp(prefix="bench-gpu-"))
        self.input = self.scratch / "input.f32"
        self.cpu_out = self.scratch / "trigrasp-cpu.f32"
        self.adapter_out = self.scratch / f"trigrasp-{args.backend}.f32"
        self.deadline = time.time() + args.budget_s if args.budget_s else None
        self.profiles: list[dict] = []  # per trigrasp precision: how its nodes were timed, stages, nodes
        self.traffic: list[dict] = []  # per trigrasp precision: one forward's dispatches and bytes
        self.missing: list[str] = []  # rows that should have been measured and were not

    def left(self) -> float:
        return float("inf") if self.deadline is None else self.deadline - time.time()

    def add(self, row: dict) -> None:
        self.rows.append(row)
        if "median_ms" in row:
            said = (f"{row['median_ms']:.2f} ms median, p90 {row['p90_ms']:.2f}, {rate(row['images_per_s'])} images/s"
                    + (f", max |diff| {row['max_abs_diff']:.3g}" if row.get("max_abs_diff") is not None else ""))
        else:
            said = row.get("not_measured") or f"FAILED: {row.get('error', '')[:300]}"
        log(f"  {row['system']} @ batch {row['batch']}: {said}")

    # ------------------------------------------------------------ steps 1-2
    def loader(self) -> None:
        with self.steps("Vulkan loader") as st:
            ldconfig = shutil.which("ldconfig") or "/sbin/ldconfig"

            def has_loader() -> bool:
                p = run([ldconfig, "-p"], 30, self.env)
                return p.returncode == 0 and "libvulkan.so" in p.stdout

            if has_loader():
                st.outcome = self.facts["loader"] = "libvulkan found by ldconfig"
                return
            debs = sorted(self.a.gl_dir.glob("*.deb")) if self.a.gl_dir.is_dir() else []
            if not debs:
                st.outcome = self.facts["loader"] = (f"no libvulkan on this machine and no {shown(self.a.gl_dir)}/*.deb "
                                                     "carried: the adapter step will find none")
                return
            if os.geteuid() != 0:
                st.outcome = self.facts["loader"] = (f"no libvulkan; {len(debs)} .deb in {shown(self.a.gl_dir)} not "
                                                     "unpacked (only as root)")
                return
            for deb in debs:
                p = run(["dpkg", "-x", str(deb), "/"], 120, self.env)
                if p.returncode != 0:
                    raise Fatal(f"dpkg -x {deb} / failed: {failure(p)}")
            run([ldconfig], 120, self.env)
            found = has_loader()
            st.outcome = self.facts["loader"] = (f"unpacked {len(debs)} .deb from {shown(self.a.gl_dir)} "
                                                 f"({', '.join(d.name.split('_')[0] for d in debs)}); ldconfig "
                                                 + ("now finds libvulkan" if found else "still finds no libvulkan"))

    def adapter(self) -> None:
        a = self.a
        with self.steps(f"adapter (trigrasp devices --adapter {a.adapter})") as st:
            cmd = [a.trigrasp, "devices", "--adapter", a.adapter]
            p = run(cmd, 120, self.env)
            if p.returncode != 0 and a.adapter == "hardware" and NVIDIA_ICD.exists() \
                    and not self.env.get("VK_DRIVER_FILES"):
                log(f"  no adapter ({failure(p)[:200]}); again with VK_DRIVER_FILES={NVIDIA_ICD}")
                self.env.update(VK_DRIVER_FILES=str(NVIDIA_ICD), __EGL_VENDOR_LIBRARY_FILENAMES=str(NVIDIA_EGL))
                p = run(cmd, 120, self.env)
                if p.returncode == 0:
                    self.facts["driver_env"] = (f"VK_DRIVER_FILES={NVIDIA_ICD} __EGL_VENDOR_LIBRARY_FILENAMES="
                                                f"{NVIDIA_EGL} (no driver found without them)")
            if p.returncode == 0:
                lines = p.stdout.strip().splitlines()
                self.facts["adapter"] = lines[0].removeprefix("adapter: ").strip() if lines else "?"
                self.facts["adapter_lines"] = lines
                st.outcome = f"found: {self.facts['adapter']}"
            else:
                message = (p.stderr.strip() or p.stdout.strip() or f"exit {p.returncode}").splitlines()[-1]
                self.facts["adapter"] = None
                self.facts["adapter_error"] = message.removeprefix("error: ")
                st.outcome = f"none: {self.facts['adapter_error'][:300]}"
            if shutil.which("nvidia-smi"):
                q = run(["nvidia-smi", "--query-gpu=name,driver_version", "--format=csv,noheader"],
                        60, self.env)
                if q.returncode == 0 and q.stdout.strip():
                    self.facts["nvidia_smi"] = q.stdout.strip().splitlines()[0]
                    log(f"  nvidia-smi: {self.facts['nvidia_smi']}")

    def torch_probe(self) -> dict:
        got: dict = {}
        cmd = [sys.executable, str(BENCH / "gpu_peers.py"), "probe"]
        rc, tail = stream(cmd, 180, self.env, lambda ev: got.update(ev))
        return got if got else {"error": f"probe exit {rc}: {tail[-400:]}"}

    # ------------------------------------------------------------ steps 3-4
    def bench_model(self, backend: str, runs: int, warmup: int, extra: list[str], timeout: float,
                    size: int | None = None) -> dict:
        a = self.a
        cmd = [a.trigrasp, "bench", "model", "--backend", backend, "--size", str(size or a.size), "--runs", str(runs),
               "--warmup", str(warmup), "--layer-runs", "0", "--gemm-size", "0", "--weights", str(a.weights),
               "--json", *(["--image", str(a.frame)] if a.frame else []), *extra]
        p = run(cmd, timeout, self.env)
        if p.returncode != 0:
            raise RuntimeError(failure(p))
        report = json.loads(p.stdout)
        if size is None:
            self.facts.setdefault("model_id", report.get("model_id"))
            self.facts.setdefault("macs", report.get("macs"))
            self.facts.setdefault("input", report.get("input"))
        return report

    @staticmethod
    def timing(b: dict) -> dict:
        out = {k: b[k] for k in ("median_ms", "min_ms", "max_ms", "p90_ms", "runs")}
        out["images_per_s"] = 1000.0 / b["median_ms"]
        return out

    def trigrasp_cpu(self) -> None:
        a = self.a
        with self.steps("trigrasp cpu (the input tensor and a reference)"):
            try:
                r = self.bench_model("cpu", a.cpu_runs, a.cpu_warmup,
                                     ["--save-input", str(self.input), "--save-outputs", str(self.cpu_out)], 600)
            except (RuntimeError, ValueError) as e:
                raise Fatal(f"trigrasp bench model --backend cpu failed, so there is no input tensor: {e}") from None
            b = r["backends"][0]
            self.add({"system": "trigrasp cpu (native f32; reference)", "batch": 1, **self.timing(b),
                      "description": b["description"], "warmup": a.cpu_warmup})

    def trigrasp_adapter(self) -> None:
        a = self.a
        be = a.backend
        label = f"trigrasp {be} f32"
        if not self.facts.get("adapter"):
            why = f"not measured: no {a.adapter} adapter ({self.facts.get('adapter_error', '?')})"
            for name in (label, f"{label} detector", f"trigrasp {be} f16"):
                self.add({"system": name, "batch": 1, "not_measured": why})
                self.missing.append(name)
            self.notes.append(f"`{label}`: {why}.")
            return
        self.trigrasp_precision("f32", self.adapter_out, lambda: self.cpu_out)
        # f16: only where the binary and the adapter offer it; the binary says why not.
        f16 = f"trigrasp {be} f16"
        with self.steps(f"trigrasp {be} f16: available? (--precision f16 at 32x32)") as st:
            probe = run([a.trigrasp, "bench", "model", "--backend", be, "--precision", "f16", "--size", "32",
                         "--runs", "1", "--warmup", "1", "--layer-runs", "0", "--gemm-size", "0",
                         "--weights", str(a.weights), "--json"], 300, self.env)
            if probe.returncode != 0:
                lines = (probe.stderr.strip() or probe.stdout.strip() or f"exit {probe.returncode}").splitlines()
                said = next((ln for ln in lines if ln.startswith("error:")), lines[-1])  # clap adds a --help line
                why = one_line(said.removeprefix("error: "))
                st.outcome = f"no: {why[:300]}"
                self.add({"system": f16, "batch": 1, "not_measured": f"not available: {why}"})
                self.add({"system": f"{f16} detector", "batch": 1, "not_measured": f"not available: {why}"})
                self.notes.append(f"`{f16}`: not available: `trigrasp bench model --backend {be} --precision f16` "
                                  f"answers `{why[:600]}`.")
                return
            st.outcome = "yes"
        self.trigrasp_precision("f16", self.scratch / f"trigrasp-{be}-f16.f32", self.reference)

    def trigrasp_precision(self, precision: str, dump: Path, reference) -> None:
        """trigrasp on the adapter at one precision: the forward row, the detector row, the per-node
        table (`--nodes`: GPU timestamps where the adapter has them, else the reason) and the
        forward's dispatches and bytes."""
        a = self.a
        be = a.backend
        label = f"trigrasp {be} {precision}"
        with self.steps(f"{label} ({a.trigrasp_runs} runs after {a.trigrasp_warmup} warm-up; detector; nodes)") as st:
            try:
                more = [b for b in a.trigrasp_batches if b > 1]
                r = self.bench_model(be, a.trigrasp_runs, a.trigrasp_warmup,
                                     ["--precision", precision, "--save-outputs", str(dump), "--nodes",
                                      *(["--batches", ",".join(map(str, more))] if more else [])],
                                     max(60, min(600, self.left())))
            except (RuntimeError, ValueError) as e:
                self.add({"system": label, "batch": 1, "error": str(e)[:1500]})
                self.missing.append(label)
                st.outcome = "failed (see notes)"
                return
            b = r["backends"][0]
            self.add({"system": label, "batch": 1, **self.timing(b), "max_abs_diff": diff(dump, reference()),
                      "description": b["description"], "warmup": a.trigrasp_warmup})
            peaks = b.get("heads_at_peaks")
            detector = f"{label} detector"
            if peaks:
                self.add({"system": detector, "batch": 1, **self.timing(peaks), "description": b["description"],
                          "warmup": a.trigrasp_warmup})
            else:
                self.add({"system": detector, "batch": 1, "not_measured": "the binary gave no detector timing"})
                self.missing.append(detector)
            for t in b.get("batches") or []:
                self.add({"system": label, "batch": t["batch"], **self.timing(t["forward"]),
                          "images_per_s": t["forward_images_per_s"], "description": b["description"],
                          "warmup": a.trigrasp_warmup})
                self.add({"system": f"{label} detector", "batch": t["batch"], **self.timing(t["detector"]),
                          "images_per_s": t["detector_images_per_s"], "description": b["description"],
                          "warmup": a.trigrasp_warmup})
            self.facts.setdefault("trigrasp_adapter_description", b["description"])
            profile = {"precision": precision, "clock": b.get("profile_clock"), "why_not": b.get("no_profile"),
                       "stages": b.get("detector_stages"), "nodes": b.get("detector_nodes")}
            self.profiles.append(profile)
            if profile["nodes"]:
                st.outcome = f"done; nodes timed by {profile['clock']}"
            else:
                why = profile["why_not"] or "the binary gave no node table"
                st.outcome = f"done; no node table: {why[:200]}"
                self.notes.append(f"Per-node table of `{label}`: not available: {why}.")
            if b.get("traffic"):
                self.traffic.append({"precision": precision, **b["traffic"]})

    def reference(self) -> Path:
        return self.adapter_out if self.adapter_out.exists() else self.cpu_out

    # ------------------------------------------------------------ steps 5-6
    def torch_rows(self, systems: list[str], what: str, grace: float, reserve: float = 0.0) -> None:
        """One worker for `systems`; its later batches must end `reserve` seconds before the deadline
        (time kept for the next worker); the worker is killed `grace` seconds after the deadline."""
        a = self.a
        ref = self.reference()
        cmd = [sys.executable, str(BENCH / "gpu_peers.py"), "worker", "--device", a.torch_device,
               "--systems", ",".join(systems), "--weights", str(a.weights), "--input", str(self.input),
               "--reference", str(ref), "--size", str(a.size), "--runs", str(a.torch_runs),
               "--warmup", str(a.torch_warmup), "--batches", ",".join(map(str, a.batches)),
               "--compile-batches", ",".join(map(str, a.compile_batches))]
        if self.deadline is not None:
            cmd += ["--deadline", f"{self.deadline - reserve:.3f}"]
        started: dict = {}

        def on_event(ev: dict) -> None:
            kind = ev.pop("event", None)
            if kind == "env":
                self.facts.setdefault("torch", ev)
                log(f"  PyTorch {ev.get('torch')} (CUDA build {ev.get('cuda_build')}, CUDA available: "
                    f"{ev.get('cuda_available')}{', ' + ev['cuda_device'] if ev.get('cuda_device') else ''})")
            elif kind == "fatal":
                self.facts.setdefault("torch", ev)
                started["fatal"] = ev["error"]
            elif kind == "start":
                started["current"] = (ev["system"], ev["batch"])
                log(f"  {ev['system']} @ batch {ev['batch']} ...")
            elif kind == "skip":
                self.add({"system": ev["system"], "batch": ev["batch"], "not_measured": f"skipped: {ev['reason']}"})
            elif kind == "row":
                started.pop("current", None)
                if "error" in ev:
                    self.missing.append(f"{ev['system']} @ batch {ev['batch']}")
                self.add(ev)

        with self.steps(what) as st:
            timeout = self.left() + grace
            if timeout < 20:
                st.outcome = "not started: the time budget is spent"
                for sys_ in systems:
                    name = row_name(sys_, a.torch_device)
                    self.add({"system": name, "batch": 1, "not_measured": "not started: the time budget (--budget-s) "
                                                                         "was spent before this step"})
                    self.missing.append(name)
                return
            rc, tail = stream(cmd, min(timeout, a.worker_timeout), self.env, on_event)
            if "fatal" in started:
                st.outcome = f"not measured: {started['fatal']}"
                for s in systems:
                    name = row_name(s, a.torch_device)
                    self.add({"system": name, "batch": 1, "not_measured": started["fatal"]})
                    self.missing.append(name)
                return
            errors = [r for r in self.rows if "error" in r and r["system"] in {row_name(x, a.torch_device) for x in systems}]
            if errors:
                st.outcome = f"{len(errors)} row(s) failed (see notes)"
            if "current" in started:
                name, batch = started["current"]
                if rc == 124 and any(r["system"] == name and "median_ms" in r for r in self.rows):
                    # A later batch size of a system that has its rows: the budget's doing, not a failure.
                    self.add({"system": name, "batch": batch, "not_measured": "skipped: killed at the time budget"})
                else:
                    why = (f"killed at the time budget (worker exit {rc})" if rc == 124
                           else f"the worker died (exit {rc}): {tail.strip()[-600:]}")
                    self.add({"system": name, "batch": batch, "error": why})
                    self.missing.append(f"{name} @ batch {batch}")
            elif rc != 0:
                self.notes.append(f"{what}: the worker exited {rc}: `{tail.strip()[-600:]}`")
                if not any(r["system"] in {row_name(s, a.torch_device) for s in systems} for r in self.rows):
                    for s in systems:
                        self.add({"system": row_name(s, a.torch_device), "batch": 1,
                                  "error": f"worker exit {rc}: {tail.strip()[-600:]}"})
                        self.missing.append(row_name(s, a.torch_device))
        if ref == self.cpu_out and a.backend:
            self.notes.append(f"PyTorch's max |diff| is against trigrasp cpu's outputs: trigrasp {a.backend} gave none.")

    # ------------------------------------------------------------ all
    def go(self) -> int:
        a = self.a
        log(f"bench/gpu --adapter {a.adapter}: trigrasp {shown(a.trigrasp)}, Python {sys.executable}, "
            f"out {shown(a.out_dir)}, budget {'none' if not a.budget_s else f'{a.budget_s:.0f} s'}")
        self.loader()
        self.adapter()
        if a.adapter == "hardware" and not self.facts.get("adapter"):
            # Decide now: without the adapter a GPU report is still worth having when PyTorch has CUDA.
            with self.steps("PyTorch CUDA probe (no hardware adapter)") as st:
                env = self.torch_probe()
                self.facts["torch"] = env
                st.outcome = ("CUDA: " + env["cuda_device"]) if env.get("cuda_available") else \
                    ("no CUDA device" if "error" not in env else env["error"][:300])
            if not env.get("cuda_available"):
                raise Fatal(
                    f"no hardware GPU adapter here (trigrasp devices --adapter hardware: "
                    f"{self.facts.get('adapter_error')}) and PyTorch sees no CUDA device "
                    f"({env.get('error') or 'torch ' + str(env.get('torch')) + ', CUDA available: False'}): nothing to "
                    f"measure on a GPU, nothing written. On a machine without a GPU, test this script with "
                    f"`bench/gpu --adapter software`.")
            log("  no hardware adapter, but PyTorch has CUDA: trigrasp's GPU rows are recorded as not measured")
        self.trigrasp_cpu()
        self.trigrasp_adapter()
        compiled = [] if a.no_compile else COMPILE_MODES[a.compile_mode]
        half = "fp16" if a.torch_device == "cuda" else "bf16 autocast (CPU)"
        self.torch_rows(["eager-fp32", "eager-fp16"], f"PyTorch eager fp32 and {half}", grace=30,
                        reserve=COMPILE_RESERVE_S * len(compiled))
        if a.no_compile:
            self.notes.append("PyTorch compiled: skipped (--no-compile).")
        for i, system in enumerate(compiled):
            mode = TORCH_SYSTEMS[system][1]
            later = len(compiled) - 1 - i  # workers still to come, each kept COMPILE_RESERVE_S
            self.torch_rows([system], f"PyTorch torch.compile {mode} {half}" +
                            (" (CUDA graphs)" if a.torch_device == "cuda" else ""), grace=15,
                            reserve=COMPILE_RESERVE_S * later)
        return self.write()

    def write(self) -> int:
        a = self.a
        a.out_dir.mkdir(parents=True, exist_ok=True)
        wall = time.perf_counter() - T0
        machine = {"cpu": cpu_model(), "cores": os.cpu_count(), "os": f"{platform.system()} {platform.release()}",
                   "python": platform.python_version(), "loadavg": Path("/proc/loadavg").read_text().split()[:3]}
        doc = {"date": a.started.isoformat(timespec="seconds"), "command": a.command, "adapter_kind": a.adapter,
               "card": self.facts.get("nvidia_smi"), "adapter": self.facts.get("adapter"),
               "adapter_error": self.facts.get("adapter_error"), "loader": self.facts.get("loader"),
               "driver_env": self.facts.get("driver_env"), "torch": self.facts.get("torch"),
               "model_id": self.facts.get("model_id"), "macs": self.facts.get("macs"), "size": a.size,
               "input": self.facts.get("input"), "weights": shown(a.weights), "trigrasp": shown(a.trigrasp),
               "machine": machine, "rows": self.rows, "best": best_rows(self.rows), "profiles": self.profiles,
               "traffic": self.traffic, "notes": self.notes,
               "steps": self.steps.done, "wall_s": round(wall, 1), "missing": self.missing}
        md, js = a.out_dir / "benchmarks-gpu.md", a.out_dir / "benchmarks-gpu.json"
        md.write_text(render(doc, a))
        js.write_text(json.dumps(doc, indent=2) + "\n")
        log(f"wrote {shown(md)} and {shown(js)} in {wall:.0f} s")
        print(table(doc))
        if self.missing:
            log(f"not measured or failed: {', '.join(self.missing)} (exit 3; the report says why)")
            return 3
        return 0


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "?"


def one_line(text: str) -> str:
    return " ".join(text.split()).replace("`", "'")


def fmt(v, digits=2) -> str:
    return "" if v is None else f"{v:.{digits}f}"


def rate(v: float) -> str:
    """images/s: three significant digits below 100."""
    return f"{v:.0f}" if v >= 100 else f"{v:.3g}"


def fmt_diff(v) -> str:
    return "" if v is None else ("0" if v == 0 else f"{v:.3g}")


def best_rows(rows: list[dict]) -> list[dict]:
    """Per system measured: its batch-1 images/s and its best batch with that batch's images/s."""
    out: dict = {}
    for r in rows:
        if "images_per_s" not in r:
            continue
        o = out.setdefault(r["system"], {"system": r["system"], "batch_1_images_per_s": None,
                                         "best_batch": r["batch"], "best_images_per_s": r["images_per_s"]})
        if r["batch"] == 1:
            o["batch_1_images_per_s"] = r["images_per_s"]
        if r["images_per_s"] > o["best_images_per_s"]:
            o.update(best_batch=r["batch"], best_images_per_s=r["images_per_s"])
    return list(out.values())


def mb(b) -> str:
    return f"{b / 1e6:.3f}" if b < 1e7 else f"{b / 1e6:.1f}"


def table(doc: dict) -> str:
    """The markdown table of the rows; each system's best images/s marked."""
    best: dict = {}
    for r in doc["rows"]:
        if "images_per_s" in r and r["images_per_s"] > best.get(r["system"], (0, 0))[1]:
            best[r["system"]] = (r["batch"], r["images_per_s"])
    measured = [r["system"] for r in doc["rows"] if "median_ms" in r]
    multi = {n for n in measured if measured.count(n) > 1}
    L = ["| system | batch | median ms | p90 ms | images/s | max abs diff |", "|---|---:|---:|---:|---:|---:|"]
    for r in doc["rows"]:
        b = str(r["batch"])
        if r["system"] in multi and best.get(r["system"], (None,))[0] == r["batch"]:
            b += " (best)"
        if "median_ms" in r:
            L.append(f"| {r['system']} | {b} | {r['median_ms']:.2f} | {r['p90_ms']:.2f} | {rate(r['images_per_s'])} "
                     f"| {fmt_diff(r.get('max_abs_diff'))} |")
        elif "not_measured" in r:
            L.append(f"| {r['system']} | {b} | {one_line(r['not_measured']).replace('|', '/')} | | | |")
        else:
            L.append(f"| {r['system']} | {b} | failed (see notes) | | | |")
    return "\n".join(L)


def render(doc: dict, a) -> str:
    software = a.adapter == "software"
    torch_env = doc.get("torch") or {}
    card = doc.get("card") or (torch_env.get("cuda_device") if torch_env.get("cuda_available") else None)
    title = ("GNAC on Mesa's software adapter and the CPU: bench/gpu's test run" if software
             else "GNAC on one GPU: trigrasp (WGSL on wgpu) against PyTorch CUDA")
    L = [f"# {title}", ""]
    if software:
        L += ["A run of `bench/gpu --adapter software` on a machine without a GPU: trigrasp's WGSL kernels on Mesa's "
              "software Vulkan adapter (llvmpipe), PyTorch on the CPU, fp16 replaced by bf16 autocast (CPU: fp16 not "
              "timed), no CUDA graphs. It checks the script end to end; its times say nothing about a GPU.", ""]
    L += [f"- Card: **{card or ('none: a software-adapter run' if software else 'none found')}**"
          + (" (nvidia-smi: name, driver version)" if doc.get("card") else ""),
          f"- trigrasp's adapter: {doc.get('adapter') or 'none (' + str(doc.get('adapter_error')) + ')'}",
          f"- Vulkan loader: {doc.get('loader')}" + (f"; driver: {doc['driver_env']}" if doc.get("driver_env") else ""),
          f"- PyTorch: {torch_env.get('torch', '?')} (CUDA build {torch_env.get('cuda_build')}, "
          f"cuDNN {torch_env.get('cudnn', '-')}, on {'CUDA' if a.torch_device == 'cuda' else 'the CPU, ' + str(torch_env.get('threads')) + ' threads'})",
          f"- Machine: {doc['machine']['cpu']}, {doc['machine']['cores']} cores, {doc['machine']['os']}, "
          f"load average {' '.join(doc['machine']['loadavg'])} at the end",
          f"- Date: {doc['date']}; the whole run {doc['wall_s']:.0f} s",
          f"- Command: `{doc['command']}`",
          "",
          f"Model `{doc.get('model_id')}` ({(doc.get('macs') or 0) / 1e9:.2f} GMAC per image at {a.size}x{a.size}), "
          f"weights `{doc['weights']}`, binary `{doc['trigrasp']}`. Every system gets the same input tensor: "
          f"{doc.get('input') or '?'}, preprocessed by trigrasp and saved by `trigrasp bench model --save-input`; "
          "a batch of B repeats it B times. Times are one forward pass each, after untimed warm-ups (trigrasp's "
          "include the input's upload and the read-back of the three output maps to the host; " +
          ("PyTorch's are `torch.cuda.synchronize()` to `torch.cuda.synchronize()` around each call, input already on "
           "the device and outputs left there: the table after this one adds the host copies). "
           if a.torch_device == "cuda" else "PyTorch's are each call's wall time on the CPU). ") +
          "images/s = batch / median seconds. "
          f"`max abs diff`: the largest absolute difference over all three output maps (confidence, angle, width) "
          f"of batch 1 from trigrasp {a.backend} f32's outputs on that input; trigrasp {a.backend}'s own is from "
          "trigrasp cpu's.", "", table(doc), ""]
    io = [r for r in doc["rows"] if r.get("with_host_io")]
    if io:
        L += ["## Batch 1 with the host copies", "",
              "PyTorch's batch-1 rows again, timed from a host (CPU) input tensor to the three maps back in host "
              "memory (`.to('cuda')`, forward, `.cpu()` of each output, in the row's dtype): what trigrasp's times "
              "include.", "", "| system | median ms | p90 ms | images/s |", "|---|---:|---:|---:|"]
        for r in doc["rows"]:
            if r["system"].startswith(f"trigrasp {a.backend}") and r["batch"] == 1 and "median_ms" in r:
                L.append(f"| {r['system']} (as above) | {r['median_ms']:.2f} | {r['p90_ms']:.2f} | {rate(r['images_per_s'])} |")
        for r in io:
            h = r["with_host_io"]
            L.append(f"| {r['system']}, with host copies | {h['median_ms']:.2f} | {h['p90_ms']:.2f} "
                     f"| {rate(1000 / h['median_ms'])} |")
        L.append("")
    if doc.get("best"):
        L += ["## Images/s: batch 1 and the best batch", "",
              "Each system's batch-1 rate and its best over the batches measured (trigrasp: `--trigrasp-batches`, the same "
              "input repeated, run as one batch: forward and detector).", "",
              "| system | batch 1 images/s | best batch | images/s there |", "|---|---:|---:|---:|"]
        for b in doc["best"]:
            one = b["batch_1_images_per_s"]
            L.append(f"| {b['system']} | {rate(one) if one else ''} | {b['best_batch']} | {rate(b['best_images_per_s'])} |")
        L.append("")
    for t in doc.get("traffic") or []:
        L += [f"## trigrasp {a.backend} {t['precision']}: one forward's dispatches and bytes", "",
              f"From the prepared plan (`trigrasp bench model --json`, `traffic`): {t['dispatches']} dispatches "
              f"({t['nodes']} plan nodes: one kernel launch each) in one compute pass and one submit.", "",
              "| what | MB |", "|---|---:|",
              f"| uploaded (the input) | {mb(t['upload_bytes'])} |",
              f"| read back by a forward (the three maps) | {mb(t['dense_readback_bytes'])} |",
              f"| read back by the detector (confidence map, heads gathered at 5 peaks) | "
              f"{mb(t['detector_readback_bytes'])} |",
              f"| bound by the kernels (each dispatch's storage buffers once: an estimate of memory traffic) | "
              f"{mb(t['bound_bytes'])} |", "",
              f"Bound bytes over the median forward: {t['bound_gb_per_s']:.3g} GB/s (the forward's time includes "
              "the upload and the read-back, so the kernels' own rate is higher).", ""]
    for p in doc.get("profiles") or []:
        title = f"## trigrasp {a.backend} {p['precision']}: the detector's inference node by node"
        if not p.get("nodes"):
            L += [title, "", f"Not available: {p.get('why_not') or 'the binary gave no node table'}.", ""]
            continue
        nodes = p["nodes"]
        total = sum(n["ms"] for n in nodes)
        L += [title, "", f"Timed by {p['clock']}; mean of the profiled runs, {total:.3f} ms in all "
                         f"({len(nodes)} rows: every node that took any time, then the heads at the peaks, timed on "
                         "the host). By stage:", "", "| stage | ms | share |", "|---|---:|---:|"]
        stages = p.get("stages") or []
        st_total = sum(x["ms"] for x in stages) or 1.0
        L += [f"| {x['stage']} | {x['ms']:.3f} | {100 * x['ms'] / st_total:.1f}% |" for x in stages]
        top = sorted(nodes, key=lambda n: -n["ms"])[:25]
        L += ["", f"The {len(top)} slowest nodes (all of them in `benchmarks-gpu.json`):", "",
              "| node | ms | MB bound | GB/s |", "|---|---:|---:|---:|"]
        for n in top:
            bound = n.get("bound_bytes")
            extra = (f"{mb(bound)} | {bound / (n['ms'] * 1e6):.3g}" if bound and n["ms"] > 0 else " | ")
            L.append(f"| {n['stage']} | {n['ms']:.3f} | {extra} |")
        L.append("")
    L += ["## Notes"]
    L += [f"- {n}" for n in doc["notes"]]
    for r in doc["rows"]:
        if "error" in r:
            L.append(f"- **{r['system']} at batch {r['batch']} failed**: `{one_line(r['error'])[:800]}`")
        if r.get("with_host_io_error"):
            L.append(f"- {r['system']} at batch {r['batch']}: the timing with host copies failed: "
                     f"`{one_line(r['with_host_io_error'])}`")
        if r.get("compile_s"):
            L.append(f"- {r['system']} at batch {r['batch']}: the first call (compile"
                     + (" and CUDA-graph warm-up" if a.torch_device == "cuda" else "") +
                     f") took {r['compile_s']:.1f} s, not timed.")
    if a.torch_device == "cuda":
        L += ["- PyTorch eager fp32 runs with `torch.backends.cudnn.allow_tf32 = False` (and matmul TF32 off): plain "
              "fp32 like trigrasp's f32 kernels (PyTorch's default would use TF32 in convolutions). "
              "`cudnn.benchmark = True` for every row (algorithm search in the warm-ups). fp16 = `.half()` model and "
              "input, channels-last; compiled = `torch.compile(model, mode=MODE, dynamic=False)` on the fp16 model "
              "(MODE: `reduce-overhead`, or `max-autotune` with its kernel search; both capture CUDA graphs), "
              "`torch.compiler.cudagraph_mark_step_begin()` before each call, one compile per batch size."]
    else:
        L += ["- CPU: fp16 not timed; the half-precision rows are bf16 autocast on the fp32 model (channels-last), "
              "compiled with `mode=\"reduce-overhead\"` (or `max-autotune`), which on the CPU is inductor without CUDA "
              "graphs."]
    L += ["- trigrasp measures batch 1 only (`trigrasp bench model` has no batch); its rows' images/s = 1 / median. "
          "Its `detector` rows are the product's inference: the network, the confidence map read back, the angle "
          "and width heads gathered at 5 peaks (`heads_at_peaks`), no decoding.",
          f"- Runs: trigrasp {a.backend} {a.trigrasp_runs} after {a.trigrasp_warmup} warm-up, trigrasp cpu "
          f"{a.cpu_runs} after {a.cpu_warmup}, PyTorch {a.torch_runs} per batch after {a.torch_warmup} "
          f"(batches {', '.join(map(str, a.batches))}; compiled {', '.join(map(str, a.compile_batches))}, as the time "
          f"budget of {'no limit' if not a.budget_s else f'{a.budget_s:.0f} s'} allows).",
          "- `benchmarks-gpu.json`: the same rows (median_ms, min_ms, max_ms, p90_ms, runs, images_per_s, "
          "max_abs_diff; `not_measured` or `error` instead where there is no time), `best` (batch 1 and best batch "
          "per system), trigrasp's `profiles` (per precision: the clock, stages and every node) and `traffic`, the "
          "card, adapter, loader, versions, notes and the steps with their seconds."]
    L += ["", "## Steps", "", "| step | seconds | outcome |", "|---|---:|---|"]
    L += [f"| {s['step']} | {s['seconds']:.1f} | {s['outcome'][:300].replace('|', '/')} |" for s in doc["steps"]]
    return "\n".join(L) + "\n"


def parse_batches(text: str) -> list[int]:
    try:
        b = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"batches: comma-separated integers, not {text!r}") from None
    if not b or min(b) < 1:
        raise argparse.ArgumentTypeError("batches: at least one, each >= 1")
    return b


def drive_args(argv: list[str]):
    ap = argparse.ArgumentParser(
        prog="bench/gpu",
        description="GNAC on one GPU: trigrasp bench model --backend gpu (f32, f16 where available: forward, "
                    "detector, node by node) against PyTorch CUDA (eager fp32, eager fp16, torch.compile fp16) on "
                    "the same weights and input, in one run; writes "
                    "benchmarks-gpu.md and .json. --adapter software: the same script on Mesa's software adapter and "
                    "the CPU (a test run on a machine without a GPU).")
    ap.add_argument("--adapter", choices=("hardware", "software"), default="hardware",
                    help="hardware: trigrasp --backend gpu and PyTorch on CUDA (default); software: trigrasp --backend "
                         "software and PyTorch on the CPU")
    ap.add_argument("--trigrasp", type=Path, default=ROOT / "target" / "release" / "trigrasp",
                    help="the trigrasp binary (default target/release/trigrasp)")
    ap.add_argument("--python", default="python3",
                    help="the interpreter with torch, numpy and safetensors (bench/gpu runs this script with it)")
    ap.add_argument("--runs", type=int, help="timed runs of every system (default: hardware 100 for trigrasp gpu, "
                                             "50 per PyTorch batch; software 2 and 3; --quick fewer)")
    ap.add_argument("--quick", action="store_true", help="few runs (a smoke run)")
    ap.add_argument("--out-dir", type=Path, help="folder for benchmarks-gpu.md/.json (default docs/; with --adapter "
                                                 "software bench/out/gpu-software/)")
    ap.add_argument("--batches", type=parse_batches, help="PyTorch batch sizes (default 1,8,32; software 1,4, quick 1,2)")
    ap.add_argument("--trigrasp-batches", type=parse_batches,
                    help="trigrasp's batch sizes (default 1,8,32 on hardware; software 1: a batch there takes minutes)")
    ap.add_argument("--compile-batches", type=parse_batches,
                    help="batch sizes of the compiled row (default: --batches; software 1: a CPU compile takes minutes)")
    ap.add_argument("--no-compile", action="store_true", help="skip the torch.compile rows")
    ap.add_argument("--compile-mode", choices=tuple(COMPILE_MODES), default="reduce-overhead",
                    help="torch.compile mode of the compiled fp16 row: reduce-overhead (CUDA graphs; default), "
                         "max-autotune (CUDA graphs and a kernel search: a longer compile), or both, one worker "
                         "each, within the time budget")
    ap.add_argument("--budget-s", type=float,
                    help="seconds for the whole run: later compiled batches are skipped, a worker past it killed "
                         "(default 320 on hardware, to finish under 6 minutes; 0: none, the software default)")
    ap.add_argument("--size", type=int, default=320, help="side of the square input (default 320)")
    ap.add_argument("--weights", type=Path, default=WEIGHTS)
    ap.add_argument("--frame", type=Path, help="PNG preprocessed into the input (default: ../shared/data/cornell/"
                                               "unlabelled/pcd0251r.png, else bench/out/pcd0251r.png, else "
                                               "trigrasp's fixed fill)")
    ap.add_argument("--gl-dir", type=Path, default=ROOT / ".gl",
                    help="carried Debian .deb files of the Vulkan loader, unpacked when ldconfig finds none (.gl)")
    ap.add_argument("--worker-timeout", type=float, default=900, help="seconds at most per PyTorch worker")
    a = ap.parse_args(argv)
    hw = a.adapter == "hardware"
    a.backend = "gpu" if hw else "software"
    a.torch_device = "cuda" if hw else "cpu"
    q = a.quick
    if hw:
        a.trigrasp_runs, a.trigrasp_warmup = (20, 3) if q else (100, 10)
        a.cpu_runs, a.cpu_warmup = (3, 1) if q else (10, 2)
        a.torch_runs, a.torch_warmup = (10, 3) if q else (50, 10)
        a.batches = a.batches or [1, 8, 32]
    else:
        a.trigrasp_runs, a.trigrasp_warmup = (1, 1) if q else (2, 1)
        a.cpu_runs, a.cpu_warmup = (2, 1) if q else (5, 1)
        a.torch_runs, a.torch_warmup = (2, 1) if q else (3, 1)
        a.batches = a.batches or ([1, 2] if q else [1, 4])
    a.compile_batches = a.compile_batches or (a.batches if hw else a.batches[:1])
    a.trigrasp_batches = a.trigrasp_batches or ([1, 8, 32] if hw else [1])
    if a.runs is not None:
        if a.runs < 1:
            ap.error("--runs: at least 1")
        a.trigrasp_runs = a.cpu_runs = a.torch_runs = a.runs
    if a.budget_s is None:
        a.budget_s = 320.0 if hw else 0.0
    a.out_dir = (a.out_dir or (ROOT / "docs" if hw else ROOT / "bench" / "out" / "gpu-software")).resolve()
    a.weights = a.weights.resolve()
    a.trigrasp = Path(a.trigrasp).resolve()
    a.gl_dir = a.gl_dir if a.gl_dir.is_absolute() else (Path.cwd() / a.gl_dir)
    if a.size % 16:
        ap.error("--size: a multiple of 16")
    if a.frame is not None:
        a.frame = a.frame.resolve()
        if not a.frame.exists():
            raise Fatal(f"no frame at {a.frame} (--frame)")
    else:
        a.frame = next((f.resolve() for f in FRAMES if f.exists()), None)
    if not (a.trigrasp.is_file() and os.access(a.trigrasp, os.X_OK)):
        raise Fatal(f"no trigrasp binary at {a.trigrasp}: build it (cargo build --release) or pass --trigrasp PATH")
    if not a.weights.exists():
        raise Fatal(f"no weights at {a.weights} (--weights)")
    a.started = datetime.now(timezone.utc)
    a.command = os.environ.get("BENCH_COMMAND") or shlex.join(["bench/gpu", *argv])
    return a


def drive(argv: list[str]) -> int:
    try:
        a = drive_args(argv)
        d = Drive(a)
        if a.frame is None:
            d.notes.append("No Cornell frame found (../shared/data/cornell/unlabelled/pcd0251r.png or "
                           "bench/out/pcd0251r.png): the input is trigrasp's fixed fill, the same for every system.")
        return d.go()
    except Fatal as e:
        print(f"bench/gpu: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("bench/gpu: interrupted; nothing written", file=sys.stderr)
        return 130


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "drive":
        return drive(sys.argv[2:])
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    sub.add_parser("drive", help="bench/gpu's driver (bench/gpu --help)")
    pr = sub.add_parser("probe", help="torch version and CUDA availability, one JSON line")
    pr.add_argument("--device", default="cuda")
    wk = sub.add_parser("worker", help="time PyTorch systems; one JSON line per event")
    wk.add_argument("--device", choices=("cuda", "cpu"), required=True)
    wk.add_argument("--systems", type=lambda s: [x for x in s.split(",") if x], required=True)
    wk.add_argument("--weights", type=Path, required=True)
    wk.add_argument("--input", type=Path, required=True)
    wk.add_argument("--reference", type=Path)
    wk.add_argument("--size", type=int, default=320)
    wk.add_argument("--runs", type=int, default=50)
    wk.add_argument("--warmup", type=int, default=10)
    wk.add_argument("--batches", type=parse_batches, default=[1, 8, 32])
    wk.add_argument("--compile-batches", type=parse_batches, default=[1, 8, 32])
    wk.add_argument("--deadline", type=float, help="epoch seconds: later batches that would end past it are skipped")
    args = ap.parse_args()
    for s in getattr(args, "systems", []):
        if s not in TORCH_SYSTEMS:
            ap.error(f"unknown system {s!r}: one of {', '.join(TORCH_SYSTEMS)}")
    if args.command == "probe":
        return probe(args)
    return worker(args)


if __name__ == "__main__":
    sys.exit(main())
