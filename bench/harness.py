"""The driver behind bench/run: every system on the same weights and input, one process each.

Order: trigrasp's native CPU backend (`trigrasp bench model`, which also saves the input tensor
and its outputs; f32, then bf16 on AMX, then both again on rayon's pool with
TRIGRASP_CPU_POOL=rayon against the spinning team), trigrasp on the software adapter and on a hardware GPU where there is one, the
ONNX export of the PyTorch twin, the Python peers (bench/peers.py: PyTorch, then ONNX Runtime
and OpenVINO f32 and bf16 on the exported file), the AVX2-only rows (trigrasp with TRIGRASP_SIMD=narrow,
OpenVINO f32 with ONEDNN_MAX_CPU_ISA=AVX2, PyTorch eager fp32 with ATEN_CPU_CAPABILITY=avx2; each
reporting the kernels it ran), the rows the targets compare again in back-to-back rounds
(--rematch-rounds, default 5: the verdicts take the median round's ratio), then `trigrasp serve`
under wrk at concurrency 1 and 8. Each process's peak RSS comes from wait4; the server's from its /proc status (VmHWM).
Writes OUT/benchmarks.md and OUT/benchmarks.json and prints the table. Run it through bench/run,
which makes the venv, installs wrk and builds the release binary.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path


ROOT = Path(__file__).resolve().parent.parent
WEIGHTS = ROOT / "weights" / "gnac-mbv2.safetensors"
FRAME = ROOT.parent / "shared" / "data" / "cornell" / "unlabelled" / "pcd0251r.png"
TRIGRASP_CPU = "trigrasp cpu"
TRIGRASP_PEAKS = "trigrasp cpu, heads at 5 peaks (the detector's inference)"
TRIGRASP_BF16 = "trigrasp cpu bf16 (AMX)"
TRIGRASP_BF16_PEAKS = "trigrasp cpu bf16 (AMX), heads at 5 peaks"
ONNXRUNTIME = "onnxruntime fp32"
OPENVINO_F32 = "openvino fp32"
OPENVINO_BF16 = "openvino bf16"
TORCH_COMPILED = "pytorch compiled bf16"
# The AVX2-only rows: each system run as it would run on a CPU without AVX-512 or AMX, as far as
# it can be told to (AVX2_LIMITS says how); their own table, never in the main one.
AVX2_SUFFIX = ", AVX2 only"
TRIGRASP_AVX2 = "trigrasp cpu" + AVX2_SUFFIX
TRIGRASP_AVX2_PEAKS = "trigrasp cpu, heads at 5 peaks" + AVX2_SUFFIX
OPENVINO_F32_AVX2 = OPENVINO_F32 + AVX2_SUFFIX
TORCH_EAGER_AVX2 = "pytorch eager fp32" + AVX2_SUFFIX
AVX2_LIMITS = {
    TRIGRASP_AVX2: {"TRIGRASP_SIMD": "narrow"},
    OPENVINO_F32_AVX2: {"ONEDNN_MAX_CPU_ISA": "AVX2"},
    TORCH_EAGER_AVX2: {"ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2"},
}
# Each peer row: the bench/peers.py system that measures it, whether it reads the ONNX export, and its environment.
PEER_ROWS: dict[str, tuple[str, bool, dict | None]] = {
    "pytorch eager fp32": ("torch-eager", False, None),
    "pytorch eager fp32 channels-last": ("torch-eager-cl", False, None),
    TORCH_COMPILED: ("torch-compile-bf16", False, None),
    ONNXRUNTIME: ("onnxruntime", True, None),
    OPENVINO_F32: ("openvino-f32", True, None),
    OPENVINO_BF16: ("openvino-bf16", True, None),
    OPENVINO_F32_AVX2: ("openvino-f32", True, AVX2_LIMITS[OPENVINO_F32_AVX2]),
    TORCH_EAGER_AVX2: ("torch-eager", False, AVX2_LIMITS[TORCH_EAGER_AVX2]),
}
# The native kernels' loops on rayon's pool instead of trigrasp's spinning team: their own table.
POOL_SUFFIX = ", rayon pool"
POOL_ROWS = {  # team row -> the same run on rayon's pool
    TRIGRASP_CPU: TRIGRASP_CPU + POOL_SUFFIX,
    TRIGRASP_PEAKS: "trigrasp cpu, heads at 5 peaks" + POOL_SUFFIX,
    TRIGRASP_BF16: TRIGRASP_BF16 + POOL_SUFFIX,
    TRIGRASP_BF16_PEAKS: TRIGRASP_BF16_PEAKS + POOL_SUFFIX,
}
POOL_ENV = {"TRIGRASP_CPU_POOL": "rayon"}
SPREAD_KEYS = ("median_ms", "min_ms", "max_ms", "p90_ms", "runs")


@dataclass
class Child:
    """A finished child process."""

    cmd: list[str]
    rc: int
    stdout: str
    stderr: str
    peak_rss_mib: float
    wall_s: float

    def json(self) -> dict:
        """The last stdout line that parses as a JSON object (the whole stdout first)."""
        try:
            return json.loads(self.stdout)
        except json.JSONDecodeError:
            pass
        for line in reversed(self.stdout.splitlines()):
            if line.startswith("{"):
                return json.loads(line)
        raise ValueError(f"no JSON from {shlex.join(self.cmd)} (rc {self.rc}): {self.stderr[-800:]}")

    def failure(self) -> str:
        return f"exit {self.rc}: {(self.stderr.strip() or self.stdout.strip())[-600:]}"


def run_child(cmd: list[str], timeout_s: float, env: dict | None = None) -> Child:
    """Runs cmd to the end (killed after timeout_s) and returns its output and peak RSS."""
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        start = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=out, stderr=err, env={**os.environ, **(env or {})}, cwd=ROOT)
        timer = threading.Timer(timeout_s, proc.kill)
        timer.start()
        try:
            _, status, usage = os.wait4(proc.pid, 0)
        finally:
            timer.cancel()
        proc.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - start
        out.seek(0)
        err.seek(0)
        return Child(cmd, proc.returncode, out.read().decode(errors="replace"), err.read().decode(errors="replace"),
                     usage.ru_maxrss / 1024, wall)


def log(message: str) -> None:
    print(f"[bench {datetime.now(timezone.utc):%H:%M:%S}] {message}", file=sys.stderr, flush=True)


# ---------------------------------------------------------------- the machine

def busy_processes(seconds: float = 2.0, threshold: float = 10.0) -> list[str]:
    """Processes other than this one using more than `threshold`% of a core over `seconds`."""
    def ticks() -> dict[int, int]:
        found = {}
        for d in Path("/proc").iterdir():
            if d.name.isdigit():
                try:
                    fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
                    found[int(d.name)] = int(fields[11]) + int(fields[12])
                except (OSError, IndexError, ValueError):
                    pass
        return found

    before = ticks()
    time.sleep(seconds)
    after = ticks()
    hz = os.sysconf("SC_CLK_TCK")
    busy = []
    for pid, t in after.items():
        share = 100.0 * (t - before.get(pid, t)) / hz / seconds
        if pid != os.getpid() and share > threshold:
            try:
                cmdline = (Path("/proc") / str(pid) / "cmdline").read_bytes().replace(b"\0", b" ").decode().strip()
            except OSError:
                cmdline = "?"
            busy.append(f"{share:.0f}% of a core: {cmdline[:120]}")
    return busy


def machine() -> dict:
    """CPU model, cores, memory, instruction-set facts, OS and toolchain versions."""
    cpuinfo = Path("/proc/cpuinfo").read_text()
    model = next((line.split(":", 1)[1].strip() for line in cpuinfo.splitlines() if line.startswith("model name")), "?")
    flags = next((line.split(":", 1)[1].split() for line in cpuinfo.splitlines() if line.startswith("flags")), [])
    mem_kib = int(next(line.split()[1] for line in Path("/proc/meminfo").read_text().splitlines() if line.startswith("MemTotal")))
    rustc = subprocess.run(["rustc", "--version"], capture_output=True, text=True).stdout.strip() or "?"
    return {
        "cpu": model,
        "cores": os.cpu_count(),
        "memory_gib": round(mem_kib / 2**20, 1),
        "isa": [f for f in ("avx2", "fma", "avx512f", "avx512_vnni", "avx512_bf16", "amx_tile", "amx_bf16") if f in flags],
        "os": f"{platform.system()} {platform.release()}",
        "python": platform.python_version(),
        "rustc": rustc,
        "loadavg_start": Path("/proc/loadavg").read_text().split()[:3],
        "busy_start": busy_processes(),
    }


# ---------------------------------------------------------------- the systems

def spread_of(record: dict) -> dict:
    return {k: record[k] for k in SPREAD_KEYS}


def compare(outputs: Path, reference: Path) -> float | None:
    """Largest absolute difference between two raw f32 output dumps."""
    if not (outputs.exists() and reference.exists()):
        return None
    import numpy as np  # the venv's; bench/run --help runs without it

    a, b = np.fromfile(outputs, "<f4"), np.fromfile(reference, "<f4")
    return float(np.max(np.abs(a - b))) if a.shape == b.shape else None


class Bench:
    """One bench run: settings, the results gathered so far, scratch folder."""

    def __init__(self, args) -> None:
        self.args = args
        self.trigrasp = str(args.trigrasp)
        self.scratch = ROOT / "bench" / "out"
        self.scratch.mkdir(parents=True, exist_ok=True)
        self.input = self.scratch / "input.f32"
        self.reference = self.scratch / "trigrasp-cpu.f32"
        self.systems: dict[str, dict] = {}
        self.trigrasp_report: dict | None = None
        self.bf16_report: dict | None = None
        self.avx2_report: dict | None = None
        self.http: dict = {}
        self.scales: list[dict] = []
        # The target rows measured again back to back (run_rematches): per round, row -> median ms.
        self.rematch_rounds: list[dict[str, float]] = []
        self.notes: list[str] = []
        runtime = Path(tempfile.mkdtemp(prefix="bench-xdg-"))
        runtime.chmod(0o700)
        self.env = {"XDG_RUNTIME_DIR": os.environ.get("XDG_RUNTIME_DIR", str(runtime))}
        # The ONNX export the ONNX peers read, once run_peers has made it.
        self.onnx: Path | None = None

    def record(self, name: str, child: Child, fields: dict) -> None:
        self.systems[name] = {**fields, "peak_rss_mib": round(child.peak_rss_mib, 1)}
        if "median_ms" in fields:
            shown = f"{fields['median_ms']:.2f} ms median"
        elif "unsupported" in fields:
            shown = f"not measured: {fields['unsupported'][:200]}"
        else:
            shown = f"FAILED: {fields.get('error', '')[:200]}"
        log(f"{name}: {shown}, peak RSS {child.peak_rss_mib:.0f} MiB, {child.wall_s:.0f} s")

    def adapter_available(self, which: str) -> str | None:
        """The adapter's name when `trigrasp devices --adapter which` finds one."""
        child = run_child([self.trigrasp, "devices", "--adapter", which], 120, self.env)
        if child.rc != 0:
            return None
        return child.stdout.splitlines()[0].removeprefix("adapter: ").strip()

    def trigrasp_child(self, backend: str, runs: int, warmup: int, extra: list[str], env: dict | None = None) -> Child:
        a = self.args
        cmd = [self.trigrasp, "bench", "model", "--backend", backend, "--size", str(a.size), "--runs", str(runs),
               "--warmup", str(warmup), "--image", str(a.frame), "--json", *extra]
        return run_child(cmd, a.timeout, {**self.env, **(env or {})})

    def trigrasp_model(self, name: str, backend: str, runs: int, warmup: int, extra: list[str],
                       env: dict | None = None) -> dict | None:
        child = self.trigrasp_child(backend, runs, warmup, extra, env)
        if child.rc != 0:
            self.record(name, child, {"error": child.failure()})
            return None
        report = child.json()
        backend_report = report["backends"][0]
        self.record(name, child, {**spread_of(backend_report), "description": backend_report["description"],
                                  "gflops": round(backend_report["forward_gflops"], 1)})
        return report

    def run_trigrasp(self) -> None:
        a = self.args
        log("trigrasp bench model --backend cpu")
        self.trigrasp_report = self.trigrasp_model(
            TRIGRASP_CPU, "cpu", a.runs, a.warmup,
            ["--layer-runs", str(a.layer_runs), "--gemm-size", "1024",
             "--save-input", str(self.input), "--save-outputs", str(self.reference)])
        if self.trigrasp_report is None:
            raise SystemExit("trigrasp's CPU backend failed; nothing to compare against")
        self.systems[TRIGRASP_CPU]["max_abs_diff"] = 0.0
        peaks = self.trigrasp_report["backends"][0].get("heads_at_peaks")
        if peaks:
            # The detector's inference: the same network, angle and width heads only at 5 peaks.
            self.systems[TRIGRASP_PEAKS] = {**spread_of(peaks), "peak_rss_mib": self.systems[TRIGRASP_CPU]["peak_rss_mib"]}
            log(f"{TRIGRASP_PEAKS}: {peaks['median_ms']:.2f} ms median")
        self.run_trigrasp_bf16()
        if a.no_pools:
            self.notes.append("The rayon-pool rows were skipped (--no-pools).")
        else:
            self.run_pools()
        for flag, backend, adapter_kind, runs, warmup in (
            ("no_software", "software", "software", a.software_runs, 1),
            ("no_gpu", "gpu", "hardware", a.runs, a.warmup),
        ):
            if getattr(a, flag):
                self.notes.append(f"trigrasp on the {backend} backend was skipped (--{flag.replace('_', '-')}).")
                continue
            adapter = self.adapter_available(adapter_kind)
            if adapter is None:
                self.notes.append(f"trigrasp {backend}: no {adapter_kind} adapter on this machine, not measured.")
                continue
            name = f"trigrasp {backend} ({adapter.split(' (')[0]})"
            log(f"trigrasp bench model --backend {backend} on {adapter}")
            dump = self.scratch / f"trigrasp-{backend}.f32"
            if self.trigrasp_model(name, backend, runs, warmup, ["--layer-runs", "0", "--gemm-size", "0", "--save-outputs", str(dump)]):
                self.systems[name]["max_abs_diff"] = compare(dump, self.reference)
                self.systems[name]["adapter"] = adapter

    def run_pools(self) -> None:
        """The f32 and bf16 rows again with the kernels' loops on rayon's pool (TRIGRASP_CPU_POOL=rayon),
        right after the team's rows: what the spinning team gains."""
        a = self.args
        for precision, dense, peaks_row in (("f32", TRIGRASP_CPU, TRIGRASP_PEAKS),
                                            ("bf16", TRIGRASP_BF16, TRIGRASP_BF16_PEAKS)):
            if "median_ms" not in self.systems.get(dense, {}):
                continue
            log(f"trigrasp bench model --precision {precision} with TRIGRASP_CPU_POOL=rayon")
            report = self.trigrasp_model(POOL_ROWS[dense], "cpu", a.runs, a.warmup,
                                         ["--precision", precision, "--layer-runs", "0", "--gemm-size", "0"], POOL_ENV)
            peaks = report and report["backends"][0].get("heads_at_peaks")
            if peaks:
                self.systems[POOL_ROWS[peaks_row]] = {**spread_of(peaks),
                                                      "peak_rss_mib": self.systems[POOL_ROWS[dense]]["peak_rss_mib"]}

    def run_trigrasp_bf16(self) -> None:
        """The cpu backend with bf16 convolutions, where the CPU has AMX."""
        a = self.args
        probe = run_child([self.trigrasp, "bench", "model", "--precision", "bf16", "--size", "16", "--runs", "1",
                           "--warmup", "1", "--layer-runs", "0", "--gemm-size", "0", "--json"], a.timeout, self.env)
        if probe.rc != 0:
            self.notes.append(f"trigrasp cpu bf16: not measured ({probe.failure()[-200:].strip()}).")
            return
        log("trigrasp bench model --backend cpu --precision bf16")
        dump = self.scratch / "trigrasp-cpu-bf16.f32"
        report = self.trigrasp_model(TRIGRASP_BF16, "cpu", a.runs, a.warmup,
                                     ["--precision", "bf16", "--layer-runs", str(a.layer_runs), "--gemm-size", "0",
                                      "--amx-gemm-size", "1024", "--save-outputs", str(dump)])
        if report is None:
            return
        self.bf16_report = report
        self.systems[TRIGRASP_BF16]["max_abs_diff"] = compare(dump, self.reference)
        peaks = report["backends"][0].get("heads_at_peaks")
        if peaks:
            self.systems[TRIGRASP_BF16_PEAKS] = {**spread_of(peaks), "peak_rss_mib": self.systems[TRIGRASP_BF16]["peak_rss_mib"]}
            log(f"{TRIGRASP_BF16_PEAKS}: {peaks['median_ms']:.2f} ms median")

    def run_scales(self) -> None:
        """The detector's cost per extra scale (`trigrasp bench scales`): f32, and bf16 where it runs."""
        a = self.args
        precisions = ["f32"] + (["bf16"] if self.bf16_report is not None else [])
        for precision in precisions:
            log(f"trigrasp bench scales --precision {precision}")
            cmd = [self.trigrasp, "bench", "scales", "--image", str(a.frame), "--runs", str(a.scales_runs),
                   "--warmup", "3", "--precision", precision, "--json"]
            child = run_child(cmd, a.timeout, self.env)
            if child.rc != 0:
                self.notes.append(f"trigrasp bench scales --precision {precision} failed: {child.failure()[-300:].strip()}")
                continue
            report = child.json()
            self.scales.append(report)
            for r in report["rows"]:
                if r["ms_per_extra_scale"] is not None:
                    log(f"  {report['backend']}, heads {r['heads']}, scales {r['scales']}: {r['median_ms']:.2f} ms, "
                        f"{r['ratio_to_one_scale']:.2f}x, {r['ms_per_extra_scale']:.2f} ms per extra scale")

    def peer_result(self, name: str, label: str | None = None) -> tuple[Child, dict]:
        """Peer row `name` (PEER_ROWS) measured once, logged as `label`."""
        a = self.args
        system, reads_onnx, env = PEER_ROWS[name]
        extra = ["--onnx", str(self.onnx)] if reads_onnx else []
        timeout = a.compile_timeout if name == TORCH_COMPILED else a.timeout
        cmd = [sys.executable, str(ROOT / "bench" / "peers.py"), "run", system, "--weights", str(a.weights),
               "--input", str(self.input), "--size", str(a.size), "--reference", str(self.reference),
               "--threads", str(a.threads), "--warmup", str(a.warmup), "--runs", str(a.runs), *extra]
        log(f"{label or name} ({system})" + (f" with {' '.join(f'{k}={v}' for k, v in env.items())}" if env else ""))
        child = run_child(cmd, timeout, env)
        try:
            result = child.json()
        except ValueError as e:
            result = {"error": f"{child.failure()} ({e})"[:2000]}
        return child, result

    def peer(self, name: str) -> None:
        child, result = self.peer_result(name)
        fields = {k: v for k, v in result.items() if k not in ("system", "traceback")}
        for first in ("unsupported", "error"):
            if first in result:
                fields = {first: result[first], **{k: v for k, v in fields.items() if k != first}}
        self.record(name, child, fields)

    def run_peers(self) -> None:
        a = self.args
        self.peer("pytorch eager fp32")
        self.peer("pytorch eager fp32 channels-last")
        if a.no_compile:
            self.notes.append("PyTorch compiled bf16 was skipped (--no-compile).")
        else:
            self.peer(TORCH_COMPILED)
        onnx = self.scratch / f"gnac-{a.size}.onnx"
        log("exporting the PyTorch twin to ONNX")
        child = run_child([sys.executable, str(ROOT / "bench" / "peers.py"), "export", "--weights", str(a.weights),
                           "--size", str(a.size), "--out", str(onnx)], a.timeout)
        if child.rc != 0:
            for name in (ONNXRUNTIME, OPENVINO_F32, OPENVINO_BF16):
                self.systems[name] = {"error": f"ONNX export failed: {child.failure()}"}
            return
        exporter = child.json()
        self.notes.append(f"ONNX model exported from the PyTorch twin by torch.onnx's {exporter['exporter']} exporter "
                          f"(torch {exporter['torch']}) in {child.wall_s:.0f} s; ONNX Runtime and OpenVINO read this one file.")
        self.onnx = onnx
        self.peer(ONNXRUNTIME)
        self.peer(OPENVINO_F32)
        self.peer(OPENVINO_BF16)
        if a.no_avx2:
            self.notes.append("The AVX2-only rows were skipped (--no-avx2).")
        else:
            self.run_avx2()

    def run_avx2(self) -> None:
        """The issue's AVX2-only target: each system limited to AVX2 as far as it can be (AVX2_LIMITS),
        with what each reports of the kernels it then ran, so the limit is shown and not assumed."""
        a = self.args
        log("trigrasp bench model --backend cpu with TRIGRASP_SIMD=narrow (AVX2 only)")
        dump = self.scratch / "trigrasp-cpu-avx2.f32"
        report = self.trigrasp_model(TRIGRASP_AVX2, "cpu", a.runs, a.warmup,
                                     ["--layer-runs", "0", "--gemm-size", "1024", "--save-outputs", str(dump)],
                                     AVX2_LIMITS[TRIGRASP_AVX2])
        if report is not None:
            self.avx2_report = report
            row = self.systems[TRIGRASP_AVX2]
            row["max_abs_diff"] = compare(dump, self.reference)
            row["gemm_kernels"] = (report.get("gemm") or {}).get("kernels")
            row["gemm_gflops"] = (report.get("gemm") or {}).get("gflops")
            peaks = report["backends"][0].get("heads_at_peaks")
            if peaks:
                self.systems[TRIGRASP_AVX2_PEAKS] = {**spread_of(peaks), "peak_rss_mib": row["peak_rss_mib"]}
        self.peer(OPENVINO_F32_AVX2)
        self.peer(TORCH_EAGER_AVX2)

    def run_rematches(self) -> None:
        """The rows the targets compare, measured again in back-to-back rounds: in each round, each trigrasp
        process next to the peers it is judged against (first in odd rounds, last in even ones). On a shared machine
        whose speed drifts over the minutes between the table's rows, each round's ratio compares runs seconds apart;
        the verdicts take the median round."""
        a = self.args
        # (trigrasp's extra args, env, {report part -> row}), then the peer rows it is judged against.
        groups: list[tuple[tuple[list[str], dict | None, dict[str, str]], list[str]]] = [
            ((["--precision", "bf16"], None, {"dense": TRIGRASP_BF16, "peaks": TRIGRASP_BF16_PEAKS}),
             [OPENVINO_BF16] + ([] if a.no_compile else [TORCH_COMPILED])),
            ((["--precision", "f32"], None, {"dense": TRIGRASP_CPU}), [OPENVINO_F32, ONNXRUNTIME]),
        ]
        if not a.no_avx2:
            groups.append(((["--precision", "f32"], AVX2_LIMITS[TRIGRASP_AVX2], {"dense": TRIGRASP_AVX2}),
                           [OPENVINO_F32_AVX2, TORCH_EAGER_AVX2]))
        # Only rows the table measured (the ONNX peers only where the export ran).
        measured = lambda row: "median_ms" in self.systems.get(row, {})  # noqa: E731
        groups = [(ours, [p for p in peers if measured(p) and (self.onnx or not PEER_ROWS[p][1])])
                  for ours, peers in groups if all(measured(r) for r in ours[2].values())]
        groups = [(ours, peers) for ours, peers in groups if peers]

        def measure_ours(extra: list[str], env: dict | None, rows: dict[str, str], medians: dict[str, float]) -> None:
            log(f"rematch: trigrasp bench model {' '.join(extra)}" + (" (AVX2 only)" if env else ""))
            child = self.trigrasp_child("cpu", a.runs, a.warmup, [*extra, "--layer-runs", "0", "--gemm-size", "0"], env)
            if child.rc != 0:
                return
            backend = child.json()["backends"][0]
            parts = {"dense": backend, "peaks": backend.get("heads_at_peaks") or {}}
            for part, row in rows.items():
                if "median_ms" in parts[part]:
                    medians[row] = parts[part]["median_ms"]

        def measure_peer(name: str, medians: dict[str, float]) -> None:
            _, result = self.peer_result(name, f"rematch: {name}")
            if "median_ms" in result:
                medians[name] = result["median_ms"]

        for r in range(a.rematch_rounds if groups else 0):
            medians: dict[str, float] = {}
            for ours, peers in groups:
                steps = [lambda: measure_ours(*ours, medians)] + \
                        [lambda p=p: measure_peer(p, medians) for p in peers]
                for step in (steps if r % 2 == 0 else steps[::-1]):
                    step()
            log(f"rematch round {r + 1}: " + ", ".join(f"{k} {v:.2f} ms" for k, v in medians.items()))
            self.rematch_rounds.append(medians)

    def paired(self, ours: str, peer: str) -> list[float]:
        """The peer's median over trigrasp's in each rematch round that measured both."""
        return [m[peer] / m[ours] for m in self.rematch_rounds if ours in m and peer in m]

    # ------------------------------------------------------------ HTTP

    def run_http(self) -> None:
        a = self.args
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        base = f"http://127.0.0.1:{port}"
        # As deployed (deploy/: TRIGRASP_PRECISION=auto): bf16 where the CPU has AMX.
        cmd = [self.trigrasp, "serve", "--addr", f"127.0.0.1:{port}", "--backend", "cpu", "--precision", "auto",
               "--weights", str(a.weights)]
        log(f"trigrasp serve on {base}")
        server = subprocess.Popen(cmd, env={**os.environ, **self.env, "TRIGRASP_LOG": "warn"}, cwd=ROOT,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:
            self.wait_ready(base, server)
            with urllib.request.urlopen(f"{base}/v1/model", timeout=30) as r:
                info = json.load(r)
            request = urllib.request.Request(f"{base}/v1/grasps", data=a.frame.read_bytes(), method="POST",
                                             headers={"Content-Type": "image/png"})
            with urllib.request.urlopen(request, timeout=60) as r:
                answer = json.load(r)
            size = info.get("config", {}).get("input_size", "?")
            self.http["server"] = {"backend": answer.get("backend"), "input_size": size,
                                   "workers": info.get("workers"), "one_request_timings_ms": answer.get("timings_ms")}
            self.wrk(base, 1, a.http_warmup, record=False)
            for connections in (1, 8):
                self.http[f"c{connections}"] = self.wrk(base, connections, a.http_seconds)
                if connections == 1:
                    # The server's own stage times over the same requests (its window: the last 1024).
                    with urllib.request.urlopen(f"{base}/v1/latency", timeout=30) as r:
                        stages = json.load(r).get("stages", {})
                    self.http["c1_stages_p50_ms"] = {k: v["p50_ms"] for k, v in stages.items() if "p50_ms" in v}
            status = (Path("/proc") / str(server.pid) / "status").read_text()
            hwm = next(int(line.split()[1]) for line in status.splitlines() if line.startswith("VmHWM"))
            self.http["server"]["peak_rss_mib"] = round(hwm / 1024, 1)
        finally:
            server.send_signal(signal.SIGTERM)
            try:
                server.wait(timeout=60)
            except subprocess.TimeoutExpired:
                server.kill()
                server.wait()
        # The bar of the HTTP target: the detector's inference alone at the service's input size
        # and precision (`bench model --precision auto`, heads at 5 peaks), timed in this run.
        size = self.http["server"].get("input_size")
        if isinstance(size, int) and size % 16 == 0:
            log(f"trigrasp bench model --precision auto --size {size} (the served detector's inference)")
            child = run_child([self.trigrasp, "bench", "model", "--backend", "cpu", "--precision", "auto",
                               "--size", str(size), "--runs", str(a.runs), "--warmup", str(a.warmup),
                               "--layer-runs", "0", "--gemm-size", "0", "--image", str(a.frame), "--json"],
                              a.timeout, self.env)
            try:
                b = child.json()["backends"][0] if child.rc == 0 else None
            except ValueError:
                b = None
            if b and b.get("heads_at_peaks"):
                self.http["detector"] = {"size": size, "description": b["description"],
                                         **spread_of(b["heads_at_peaks"])}
            else:
                self.notes.append(f"The served detector's inference at {size} was not timed: {child.failure()[-300:]}")
        for c in (1, 8):
            r = self.http.get(f"c{c}")
            if r:
                self.systems[f"trigrasp serve http c{c}"] = {
                    "median_ms": r["p50_ms"], "min_ms": r["min_ms"], "max_ms": r["max_ms"], "p90_ms": r["p90_ms"],
                    "runs": r["requests"], "p99_ms": r["p99_ms"], "requests_per_s": r["requests_per_s"],
                    "errors": r["errors"], "peak_rss_mib": self.http["server"].get("peak_rss_mib")}

    @staticmethod
    def wait_ready(base: str, server: subprocess.Popen, timeout_s: float = 300) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if server.poll() is not None:
                raise RuntimeError(f"trigrasp serve exited {server.returncode}: {server.stderr.read().decode()[-800:]}")
            try:
                with urllib.request.urlopen(f"{base}/health/ready", timeout=5) as r:
                    if r.status == 200:
                        return
            except OSError:
                pass
            time.sleep(0.5)
        raise RuntimeError(f"trigrasp serve not ready after {timeout_s} s")

    def wrk(self, base: str, connections: int, seconds: int, record: bool = True) -> dict | None:
        """wrk with one thread and `connections` connections for `seconds`; latencies in ms."""
        cmd = ["wrk", "-t1", f"-c{connections}", f"-d{seconds}s", "--timeout", "30s", "-s",
               str(ROOT / "bench" / "post.lua"), f"{base}/v1/grasps"]
        log(f"wrk -c{connections} -d{seconds}s" + ("" if record else " (warm-up)"))
        child = run_child(cmd, seconds + 60, {"BENCH_FRAME": str(self.args.frame)})
        if child.rc != 0:
            raise RuntimeError(f"wrk failed: {child.failure()}")
        if not record:
            return None
        line = next(line for line in child.stdout.splitlines() if line.startswith("BENCH_JSON "))
        r = json.loads(line.removeprefix("BENCH_JSON "))
        out = {k.removesuffix("_us") + "_ms": r[k] / 1000 for k in ("min_us", "max_us", "mean_us", "p50_us", "p90_us", "p99_us")}
        out.update(requests=r["requests"], duration_s=r["duration_us"] / 1e6, errors=r["errors"],
                   requests_per_s=r["requests"] / (r["duration_us"] / 1e6), wrk_peak_rss_mib=round(child.peak_rss_mib, 1))
        log(f"  c{connections}: {out['requests']} requests, p50 {out['p50_ms']:.1f} ms, p99 {out['p99_ms']:.1f} ms, "
            f"{out['requests_per_s']:.2f} req/s, errors {sum(r['errors'].values())}")
        return out


# ---------------------------------------------------------------- the report

def ratio_text(name: str, peer_ms: float, ours_ms: float) -> str:
    """peer time / trigrasp cpu time, said in words."""
    r = peer_ms / ours_ms
    if name.startswith("trigrasp"):
        return f"{r:.2f}x (trigrasp cpu {r:.2f}x faster)" if r >= 1 else f"{r:.2f}x ({1 / r:.2f}x faster than trigrasp cpu)"
    return f"{r:.2f}x (trigrasp faster)" if r >= 1 else f"{r:.2f}x (trigrasp slower: the peer is {1 / r:.2f}x faster)"


def verdict(systems: dict, ours_name: str = TRIGRASP_CPU) -> list[str]:
    """Issue 6's targets: trigrasp `ours_name` ahead of ONNX Runtime fp32 and of PyTorch's best."""
    ours = systems[ours_name]["median_ms"]
    lines = []
    ort = systems.get("onnxruntime fp32", {})
    if "median_ms" in ort:
        lines.append(f"against ONNX Runtime fp32: {ratio_text('onnxruntime', ort['median_ms'], ours)}")
    torch_rows = {k: v for k, v in systems.items()
                  if k.startswith("pytorch") and not k.endswith(AVX2_SUFFIX) and "median_ms" in v}
    if torch_rows:
        best = min(torch_rows, key=lambda k: torch_rows[k]["median_ms"])
        lines.append(f"against PyTorch's best here ({best}): {ratio_text(best, torch_rows[best]['median_ms'], ours)}")
    return lines


def largest_stage(report: dict | None) -> dict | None:
    """The largest stage of a `trigrasp bench model` report's stage table, with the table's total."""
    stages = (((report or {}).get("backends") or [{}])[0].get("detector_stages")) or []
    if not stages:
        return None
    top = max(stages, key=lambda st: st["ms"])
    return {**top, "total_ms": sum(st["ms"] for st in stages)}


def unmeasured(name: str, s: dict | None) -> str:
    """Why row `name` has no time."""
    if not s:
        return f"`{name}` not measured (see notes)"
    if "unsupported" in s:
        return f"`{name}` not measured: {s['unsupported']}"
    return f"`{name}` failed (see notes)"


def ratio_said(peer_ms: float, ours_ms: float) -> str:
    """`r`x (peer / ours ms: who is faster), r = the peer's median over trigrasp's."""
    r = peer_ms / ours_ms
    return f"{r:.2f}x ({peer_ms:.2f} / {ours_ms:.2f} ms: " + \
        (f"trigrasp {r:.2f}x faster)" if r >= 1 else f"the peer {1 / r:.2f}x faster)")


def judged_ratio(bench: "Bench", ours_name: str, peer_name: str) -> tuple[float, str]:
    """The ratio a target is judged by, and how it was measured: the median round of the back-to-back rematch
    where it ran (the table's one-shot ratio said beside it), else the table's rows."""
    ours, peer = bench.systems[ours_name]["median_ms"], bench.systems[peer_name]["median_ms"]
    rounds = bench.paired(ours_name, peer_name)
    if not rounds:
        return peer / ours, ratio_said(peer, ours)
    judged = statistics.median(rounds)
    who = f"trigrasp {judged:.2f}x faster" if judged >= 1 else f"the peer {1 / judged:.2f}x faster"
    return judged, (f"{judged:.2f}x, the median of {len(rounds)} back-to-back rounds "
                    f"({', '.join(f'{x:.2f}' for x in rounds)}: {who}); the table's rows alone give "
                    + ratio_said(peer, ours))


def held_back(stage: dict | None, table: str, where: str = "") -> str:
    """What a missed target's line adds: the largest stage of `table`, or that there is none."""
    if not stage:
        return "; no stage table in this run to say which stage holds it back"
    return (f"; held back most by `{stage['stage']}`, the largest stage of {table} "
            f"({stage['ms']:.2f} of {stage['total_ms']:.2f} ms, {100 * stage['ms'] / stage['total_ms']:.0f}%{where})")


def runtime_verdicts(bench: Bench, table: str = "the stage table below") -> list[str]:
    """The targets of the issue "CPU speed against the strongest CPU runtime", each from two rows
    of this run: ratio = the peer's median / trigrasp's (above 1: trigrasp faster), met when it
    reaches the target; a missed one names the largest stage of trigrasp's stage table in that
    precision."""
    systems = bench.systems
    bf16_stages, f32_stages = largest_stage(bench.bf16_report), largest_stage(bench.trigrasp_report)
    checks = (
        ("bf16, whole maps", TRIGRASP_BF16, OPENVINO_BF16, 1.0, bf16_stages, TRIGRASP_BF16_PEAKS),
        ("bf16, whole maps", TRIGRASP_BF16, TORCH_COMPILED, 1.0, bf16_stages, TRIGRASP_BF16_PEAKS),
        ("bf16, the detector (heads at 5 peaks) against whole maps", TRIGRASP_BF16_PEAKS, OPENVINO_BF16, 2.0,
         bf16_stages, None),
        ("f32, whole maps", TRIGRASP_CPU, OPENVINO_F32, 1.0, f32_stages, TRIGRASP_PEAKS),
        ("f32, whole maps", TRIGRASP_CPU, ONNXRUNTIME, 1.0, f32_stages, TRIGRASP_PEAKS),
    )
    lines = []
    for what, ours_name, peer_name, target, stage, detector in checks:
        ours, peer = systems.get(ours_name), systems.get(peer_name)
        head = f"{what}: `{ours_name}` against `{peer_name}`, target {target:g}x (trigrasp " + \
               ("at least as fast)" if target == 1 else f"at least {target:g}x faster)")
        if not (ours and "median_ms" in ours):
            lines.append(f"{head}: not judged, {unmeasured(ours_name, ours)}")
            continue
        if not (peer and "median_ms" in peer):
            lines.append(f"{head}: not judged, {unmeasured(peer_name, peer)}")
            continue
        ratio, said = judged_ratio(bench, ours_name, peer_name)
        if ratio >= target:
            lines.append(f"{head}: **met**, {said}")
            continue
        line = f"{head}: **missed**, {said}" + held_back(stage, table)
        if stage:
            dense_heads = ours["median_ms"] - systems.get(detector, {}).get("median_ms", ours["median_ms"]) if detector else 0
            if dense_heads > stage["ms"]:
                line += (f"; the whole maps also run the angle and width heads on every pixel, about {dense_heads:.2f} ms "
                         f"here (`{ours_name}` minus `{detector}`), more than that stage")
        lines.append(line)
    return lines


def isa_evidence(name: str, s: dict) -> str:
    """What an AVX2-only row reports of the kernels it ran: the proof of its limit, or its gaps."""
    if name.startswith("trigrasp"):
        kernels = s.get("gemm_kernels")
        return ("AVX-512 loop copies and AMX off; the gemm crate's f32 products on its "
                f"`{kernels}` kernels") if kernels else "AVX-512 loop copies and AMX off"
    if "primitive_types" in s:
        kinds = s["primitive_types"]
        wide = {k: n for k, n in kinds.items() if "avx512" in k.lower() or "amx" in k.lower()}
        avx2 = sum(n for k, n in kinds.items() if "avx2" in k.lower())
        said = f"{avx2} nodes on `*avx2*` kernels"
        if wide:
            said += ("; still wider: " + ", ".join(f"`{k}` x{n}" for k, n in wide.items()) +
                     " (OpenVINO's own JIT kernels, which ONEDNN_MAX_CPU_ISA does not limit)")
        else:
            said += "; none on AVX-512 or AMX kernels"
        return said
    if "cpu_capability" in s:
        return (f"ATen kernels at capability `{s['cpu_capability']}`; its oneDNN convolutions asked to stay at "
                "AVX2 by ONEDNN_MAX_CPU_ISA (PyTorch names no kernels to check it by)")
    return "-"


def avx2_verdict(bench: "Bench") -> str:
    """The AVX2-only target: trigrasp (whole maps, TRIGRASP_SIMD=narrow) against the best peer run
    under the same limit (the fastest in the table); a miss names the largest stage of that run's stage table."""
    systems, report = bench.systems, bench.avx2_report
    ours = systems.get(TRIGRASP_AVX2)
    peers = {k: v for k, v in systems.items()
             if k.endswith(AVX2_SUFFIX) and not k.startswith("trigrasp") and "median_ms" in v}
    head = f"AVX2 only, whole maps: `{TRIGRASP_AVX2}` against the best peer under the same limit, target 1x"
    if not (ours and "median_ms" in ours):
        return f"{head}: not judged, {unmeasured(TRIGRASP_AVX2, ours)}"
    if not peers:
        return f"{head}: not judged, no limited peer was measured (see notes)"
    best = min(peers, key=lambda k: peers[k]["median_ms"])
    ratio, said = judged_ratio(bench, TRIGRASP_AVX2, best)
    said = f"`{best}`, {said}"
    if ratio >= 1:
        return f"{head}: **met**, {said}"
    return f"{head}: **missed**, {said}" + held_back(largest_stage(report), "the AVX2-only run's stage table",
                                                        ", in the detector's inference")


def pool_section(bench: "Bench") -> list[str]:
    """The team against rayon's pool: each trigrasp cpu row and the same run with TRIGRASP_CPU_POOL=rayon."""
    systems = bench.systems
    pairs = [(team, pool) for team, pool in POOL_ROWS.items()
             if "median_ms" in systems.get(team, {}) and "median_ms" in systems.get(pool, {})]
    if not pairs:
        return []
    L = ["", "## The native kernels' threads: the spinning team against rayon's pool",
         "Within an inference every parallel loop of the native kernels runs on trigrasp's team "
         "(`src/backend/native/team.rs`): helper threads that spin between the plan's some seventy short layers "
         "instead of sleeping and being woken for each, as rayon's workers are. The same runs with "
         "`TRIGRASP_CPU_POOL=rayon` (the loops on rayon's pool, as before the team), measured right after the "
         "team's rows in this run:", "",
         "| system | team median ms | rayon pool median ms | team p90 | rayon pool p90 | rayon pool / team |",
         "|---|---:|---:|---:|---:|---:|"]
    for team, pool in pairs:
        t, r = systems[team], systems[pool]
        L.append(f"| {team} | {t['median_ms']:.2f} | {r['median_ms']:.2f} | {t['p90_ms']:.2f} | {r['p90_ms']:.2f} "
                 f"| {r['median_ms'] / t['median_ms']:.2f}x |")
    return L


def avx2_section(bench: "Bench") -> list[str]:
    """The AVX2-only table: each limited system, its limit, what it reported running, its times."""
    systems = bench.systems
    rows = [k for k in systems if k.endswith(AVX2_SUFFIX)]
    if not rows:
        return []
    L = ["", "## AVX2-only hosts",
         "Most CPUs a robot cell runs on have no AMX, many no AVX-512. Each system below is run as it would run "
         "on an AVX2-only CPU, as far as it can be told to (the environment column), on the same input; the "
         "kernels column is what each reported running, so the limit is shown, not assumed. ONNX Runtime is not "
         "here: its MLAS kernels are chosen by CPUID and it has no switch to limit them, so no AVX2-only figure "
         "of it can be measured on this CPU.", "",
         "| system | environment | kernels it ran | median ms | p90 | runs | max abs diff |",
         "|---|---|---|---:|---:|---:|---:|"]
    for name in rows:
        s = systems[name]
        limits = AVX2_LIMITS[TRIGRASP_AVX2] if name.startswith("trigrasp") else AVX2_LIMITS.get(name, {})
        env = " ".join(f"`{k}={v}`" for k, v in limits.items())
        if "median_ms" not in s:
            L.append(f"| {name} | {env} | - | {'not measured' if 'unsupported' in s else 'failed'} | | | |")
            continue
        L.append(f"| {name} | {env} | {isa_evidence(name, s)} | {s['median_ms']:.2f} | {s['p90_ms']:.2f} "
                 f"| {s['runs']} | {fmt(s.get('max_abs_diff'))} |")
    L += ["", f"- {avx2_verdict(bench)}."]
    return L


def rematch_table(bench: "Bench") -> list[str]:
    """The back-to-back rounds the targets are judged by: each round's median per row."""
    rounds = bench.rematch_rounds
    if not rounds:
        return ["", "No back-to-back rounds ran (`--rematch-rounds 0`, or a row they need was not measured): the "
                "targets are judged by the table's rows."]
    rows = list(dict.fromkeys(k for m in rounds for k in m))
    L = ["", f"The targets' rows in {len(rounds)} back-to-back rounds (median ms of {bench.args.runs} runs after "
         f"{bench.args.warmup} warm-ups each, a process per row as in the table):", "",
         "| row | " + " | ".join(f"round {i + 1}" for i in range(len(rounds))) + " |",
         "|---|" + "---:|" * len(rounds)]
    for row in rows:
        L.append(f"| {row} | " + " | ".join(fmt(m.get(row)) for m in rounds) + " |")
    return L


def http_verdict(http: dict) -> str | None:
    """The HTTP target: `trigrasp serve` as deployed, concurrency 1, p50 within 1.3x of the detector's
    inference at the same input size and precision: the server's own inference p50 over the same requests
    (`/v1/latency`, read right after the run) where it reports one, so that both come from the same seconds,
    else the detector timed alone; a miss names the request's largest stage besides the inference."""
    c1, det = http.get("c1"), http.get("detector")
    if not c1:
        return None
    head = "HTTP as deployed, concurrency 1: p50 of `trigrasp serve` against the detector's inference, target 1.3x or less"
    served = http.get("c1_stages_p50_ms") or {}
    alone = (f"{det['median_ms']:.2f} ms, {det['description']} at {det['size']}x{det['size']}, timed alone"
             if det else None)
    if "inference" in served:
        r = c1["p50_ms"] / served["inference"]
        said = (f"{r:.2f}x ({c1['p50_ms']:.2f} ms p50 over the server's inference p50 of {served['inference']:.2f} ms "
                "in the same requests" + (f"; the detector's inference {alone}" if alone else "") + ")")
    elif det:
        r = c1["p50_ms"] / det["median_ms"]
        said = f"{r:.2f}x ({c1['p50_ms']:.2f} ms p50 over {alone})"
    else:
        return f"{head}: not judged, the detector's inference at the served size was not timed (see notes)"
    if r <= 1.3:
        return f"{head}: **met**, {said}"
    others = {k: v for k, v in served.items() if k not in ("inference", "request")}
    if others:
        top = max(others, key=others.get)
        said += (f"; the largest stage of a request besides the inference is `{top}` ({others[top]:.2f} ms p50 of a "
                 f"request's {served.get('request', 0):.2f} ms p50, `/v1/latency`), the rest is upload, HTTP and JSON")
        return f"{head}: **missed**, {said}"
    stages = {k: v for k, v in ((http.get("server") or {}).get("one_request_timings_ms") or {}).items()
              if k not in ("inference", "total")}
    if stages:
        top = max(stages, key=stages.get)
        said += (f"; the largest stage of a request besides the inference is `{top}` ({stages[top]:.2f} ms of one "
                 f"request's {((http['server'] or {}).get('one_request_timings_ms') or {}).get('total', 0):.2f} ms), "
                 "the rest is upload, HTTP and JSON")
    return f"{head}: **missed**, {said}"


def shown_path(p: Path) -> str:
    """`p` relative to the repository root where it lies inside it (a relative path as given:
    resolving it would follow a symlinked `target/` out of the tree)."""
    p = Path(p)
    if not p.is_absolute():
        return str(p)
    p = p.resolve()
    return str(p.relative_to(ROOT)) if p.is_relative_to(ROOT) else str(p)


def fmt(v, digits: int = 2) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}f}" if abs(v) >= 1e-3 or v == 0 else f"{v:.1e}"
    return str(v)


def versions(systems: dict) -> list[str]:
    """The peers' library versions, as they reported them."""
    found = {}
    for s in systems.values():
        for lib in ("torch", "onnxruntime", "openvino"):
            if lib in s:
                found[lib] = f"{lib} {s[lib]}"
    return list(found.values())


def render(bench: Bench, m: dict, command: str, started: datetime, wall_s: float) -> str:
    a, systems, rep = bench.args, bench.systems, bench.trigrasp_report or {}
    ours = systems[TRIGRASP_CPU]["median_ms"]
    forward = {k: v for k, v in systems.items()
               if not k.startswith("trigrasp serve") and not k.endswith(AVX2_SUFFIX) and not k.endswith(POOL_SUFFIX)}
    L = [
        "# Benchmarks",
        "",
        f"Written by `bench/run` on {started:%Y-%m-%d %H:%M} UTC ({wall_s / 60:.1f} min). Command, from the repository root:",
        "",
        f"```sh\n{command}\n```",
        "",
        "## Machine",
        f"- CPU: {m['cpu']}, {m['cores']} cores; memory {m['memory_gib']} GiB; "
        f"ISA: {', '.join(m['isa']) or '-'}; no hardware GPU unless a `trigrasp gpu` row is below.",
        f"- {m['os']}, {m['rustc']}, Python {m['python']}, " + ", ".join(versions(systems)) +
        " (`bench/requirements.txt`).",
        f"- Load average at the start: {' '.join(m['loadavg_start'])}; at the end: {' '.join(m['loadavg_end'])}.",
    ]
    if m["busy_start"]:
        L.append("- **Contention**: other processes were busy when the run started, so every figure below is "
                 "slower and noisier than on an idle machine (all systems were measured under the same load, "
                 "one after the other): " + "; ".join(f"`{b}`" for b in m["busy_start"]) + ".")
    else:
        L.append("- No other process used more than 10% of a core when the run started.")
    L += [
        "",
        f"## Model forward: the shipped model `{rep.get('model_id', '?')}`, {a.size}x{a.size}, batch 1",
        f"Weights `{shown_path(a.weights)}` (model "
        f"`{rep.get('model_id', '?')}`, {rep.get('macs', 0) / 1e9:.2f} GMAC per pass). Every system gets the same "
        f"input tensor: `{a.frame.name}` (Cornell, unlabelled) preprocessed by trigrasp (centred square, bilinear "
        f"resize, ImageNet normalisation) and saved by `trigrasp bench model --save-input`. Times of the forward pass "
        f"alone, {a.warmup} untimed warm-up passes first; {a.threads} threads for every CPU system. "
        "`max |diff|` is the largest absolute difference of all three output maps from trigrasp cpu's.",
        "",
        "| system | median ms | min | max | p90 | runs | peak RSS MiB | max abs diff | system / trigrasp cpu |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for name, s in forward.items():
        if "unsupported" in s:
            L.append(f"| {name} | not measured | | | | | {fmt(s.get('peak_rss_mib'), 0)} | | {s['unsupported']} |")
            continue
        if "median_ms" not in s:
            L.append(f"| {name} | failed | | | | | {fmt(s.get('peak_rss_mib'), 0)} | | see notes |")
            continue
        ratio = "1 (reference)" if name == TRIGRASP_CPU else ratio_text(name, s["median_ms"], ours)
        L.append(f"| {name} | {s['median_ms']:.2f} | {s['min_ms']:.2f} | {s['max_ms']:.2f} | {s['p90_ms']:.2f} | {s['runs']} "
                 f"| {fmt(s.get('peak_rss_mib'), 0)} | {fmt(s.get('max_abs_diff'))} | {ratio} |")
    L += ["", "Issue 6's targets, trigrasp cpu " + "; ".join(verdict(systems)) + "."]
    for name in (TRIGRASP_BF16, TRIGRASP_BF16_PEAKS, TRIGRASP_PEAKS):
        if "median_ms" in systems.get(name, {}):
            L += ["", f"The same targets for `{name}`: " + "; ".join(verdict(systems, name)) + "."]
    L += [
          "", f"`{TRIGRASP_PEAKS}` is what `trigrasp predict`, `eval` and `serve` run on the cpu backend (in bf16 with "
          "`--precision bf16|auto`, as the deployed service does on AMX CPUs: the bf16 row with heads at 5 peaks): the network "
          "up to the confidence map, then the angle and width heads evaluated only at the decoded peaks "
          "(`src/backend/native/peak_heads.rs`; `trigrasp eval` gives identical per-image results with `--heads dense`). "
          "The peers compute the whole maps; the rows above them compare like with like."]
    L += ["", "## Against the strongest CPU runtime: OpenVINO",
          "The targets of the issue \"CPU speed against the strongest CPU runtime\", each a ratio of two of this run's "
          "medians: the peer's / trigrasp's, above 1 when trigrasp is faster. Each target is judged by the median of the "
          "back-to-back rounds below (both systems measured again seconds apart, trigrasp first in odd rounds and last in "
          "even ones, so that the machine's drift over the minutes between the table's rows does not decide it); the "
          "ratio of the table's own rows is given beside it. OpenVINO "
          "reads the same ONNX file as ONNX Runtime and gets the same input tensor, compiled for the CPU with "
          f"`PERFORMANCE_HINT=LATENCY`, `INFERENCE_NUM_THREADS={a.threads}` and `INFERENCE_PRECISION_HINT` f32 or bf16. "
          "A missed target names the stage that holds trigrasp back: the largest stage of the stage table below "
          "(the detector's inference in that precision).", ""]
    L += [f"- {v}." for v in runtime_verdicts(bench)]
    L += rematch_table(bench)
    if (hv := http_verdict(bench.http)) is not None:
        L += ["", f"- {hv}."]
    L += avx2_section(bench)
    L += pool_section(bench)
    cpu = next((b for b in rep.get("backends", []) if b["backend"] == "cpu"), None)
    g = rep.get("gemm")
    if cpu and g:
        L += ["", "## trigrasp's convolutions against the machine's GEMM peak",
              f"- GEMM peak: one {g['size']}x{g['size']}x{g['size']} sgemm through the `gemm` crate on {g['threads']} "
              f"threads, {g['median_ms']:.2f} ms median of {g['runs']}: **{g['gflops']:.1f} GFLOP/s**.",
              f"- Whole forward pass: {cpu['forward_gflops']:.1f} GFLOP/s of convolution work "
              f"({100 * cpu['forward_share_of_gemm_peak']:.0f}% of the peak; resizes, pooling and copies counted as conv time)."]
        layers = cpu.get("conv_layers")
        bf16 = ((bench.bf16_report or {}).get("backends") or [{}])[0].get("conv_layers")
        if layers:
            L += [f"- Convolutions alone (each layer timed by itself, median of {a.layer_runs}): {layers['total_ms']:.2f} ms, "
                  f"**{layers['gflops']:.1f} GFLOP/s, {100 * layers['share_of_gemm_peak']:.0f}% of the peak**."]
            amx = (bench.bf16_report or {}).get("amx_gemm")
            if bf16:
                if amx:
                    L.append(f"- AMX peak: one {amx['size']}x{amx['size']}x{amx['size']} bf16 product on AMX tiles "
                             f"(`{amx['kernels']}`, the kernel of the channels-last layers) on {amx['threads']} threads, "
                             f"{amx['median_ms']:.2f} ms median of {amx['runs']}: **{amx['gflops']:.1f} GFLOP/s** "
                             f"({amx['gflops'] / g['gflops']:.1f}x the f32 peak).")
                share = (f"{100 * bf16['gflops'] / amx['gflops']:.0f}% of the AMX peak" if amx
                         else "the AMX peak not measured")
                L.append(f"- The same in bf16 on AMX: {bf16['total_ms']:.2f} ms, **{bf16['gflops']:.1f} GFLOP/s, "
                         f"{share}** ({100 * bf16['gflops'] / g['gflops']:.0f}% of the f32 peak). "
                         "Each layer is timed alone on the planar kernels (`conv2d_native_into`, planar f32 in and out); "
                         "the bf16 plan runs them channels-last instead, which the stage table below times.")
            head = "| part | layers | GMAC | ms | GFLOP/s | share of peak |" + \
                (" bf16 ms | bf16 GFLOP/s | share of AMX peak |" if bf16 else "")
            L += ["", head, "|---|---:|---:|---:|---:|---:|" + ("---:|---:|---:|" if bf16 else "")]
            for grp in layers["groups"]:
                extra = ""
                if bf16:
                    other = next((o for o in bf16["groups"] if o["name"] == grp["name"]), None)
                    of_amx = f"{100 * other['gflops'] / amx['gflops']:.0f}%" if (other and amx) else "-"
                    extra = f" {other['ms']:.2f} | {other['gflops']:.1f} | {of_amx} |" if other else " - | - | - |"
                L.append(f"| {grp['name']} | {grp['layers']} | {grp['macs'] / 1e9:.2f} | {grp['ms']:.2f} | {grp['gflops']:.1f} "
                         f"| {100 * grp['gflops'] / g['gflops']:.0f}% |" + extra)
    staged = [(r["backends"][0]["description"] + suffix, r["backends"][0].get("detector_stages"))
              for r, suffix in ((rep, ""), (bench.bf16_report or {}, ""), (bench.avx2_report or {}, AVX2_SUFFIX))
              if r.get("backends")]
    staged = [(d, s) for d, s in staged if s]
    if staged:
        L += ["", "## Where the detector's inference spends its time",
              "Mean milliseconds per inference by stage (`trigrasp bench model`, a profiling native plan run "
              f"`--runs` times: the network up to the confidence map, then the angle and width heads at 5 pixels).", "",
              "| stage | " + " | ".join(f"{d} ms" for d, _ in staged) + " |", "|---|" + "---:|" * len(staged)]
        names = list(dict.fromkeys(s["stage"] for _, stages in staged for s in stages))
        for n in names:
            cells = [next((f"{s['ms']:.2f}" for s in stages if s["stage"] == n), "-") for _, stages in staged]
            L.append(f"| {n} | " + " | ".join(cells) + " |")
        L.append("| all | " + " | ".join(f"{sum(s['ms'] for s in stages):.2f}" for _, stages in staged) + " |")
    server = bench.http.get("server")
    if server and "c1" in bench.http:
        L += ["", "## HTTP end to end: `trigrasp serve`",
              f"Binary `{shown_path(a.trigrasp)}`, backend cpu with `--precision auto` as deployed ({server['backend']}), "
              f"{server['workers']} worker(s), the weights at their "
              f"configured input size {server['input_size']}x{server['input_size']} (the service's network input; the "
              f"table above is at {a.size}). wrk (one thread, loopback) POSTs `{a.frame.name}` (640x480 PNG) to "
              f"`/v1/grasps` for {a.http_seconds} s per row after a {a.http_warmup} s warm-up; latency is the whole "
              "request: upload, PNG decode, preprocess, inference, decode, JSON. wrk shares the cores with the server. "
              "With one worker, concurrency 8 queues requests behind it: throughput stays the worker's, latency grows.",
              "", "| concurrency | requests | p50 ms | p90 ms | p99 ms | max ms | requests/s | errors |",
              "|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for c in (1, 8):
            r = bench.http.get(f"c{c}")
            if r:
                L.append(f"| {c} | {r['requests']} | {r['p50_ms']:.1f} | {r['p90_ms']:.1f} | {r['p99_ms']:.1f} | {r['max_ms']:.1f} "
                         f"| {r['requests_per_s']:.2f} | {sum(r['errors'].values())} |")
        t = server.get("one_request_timings_ms") or {}
        L += ["", f"Server peak RSS (VmHWM) after both rows: **{fmt(server.get('peak_rss_mib'), 0)} MiB**. One request's "
              "own stage timings (ms): " + ", ".join(f"{k} {v:.1f}" for k, v in t.items() if isinstance(v, (int, float))) + "."]
    if bench.scales:
        first = bench.scales[0]
        L += ["", "## Multi-scale detection: the cost per extra scale",
              f"`trigrasp bench scales` (run by bench/run): the whole detector (preprocess, network, decoding, the merge; "
              f"no image decoding) on `{a.frame.name}` ({first['image_size'][0]}x{first['image_size'][1]}, the default "
              f"centred square) at the model's input {first['input_size']}, at each set of scales "
              "(`scales=1`, `scales=auto` = 1,0.67, `scales=1,0.75,0.5`), heads at the peaks and dense, the "
              f"{bench.scales[0]['rows'][0]['runs']} timed runs of every configuration interleaved in one process. "
              "Cost per extra scale = (median - the one-scale median of the same heads) / extra scales.", "",
              "| backend | heads | scales | median ms | p90 ms | network ms | x one scale | ms per extra scale |",
              "|---|---|---|---:|---:|---:|---:|---:|"]
        for rep in bench.scales:
            for r in rep["rows"]:
                extra = "-" if r["ms_per_extra_scale"] is None else f"{r['ms_per_extra_scale']:.2f}"
                L.append(f"| {rep['backend']} | {r['heads']} | {','.join(f'{x:g}' for x in r['scales'])} "
                         f"| {r['median_ms']:.2f} | {r['p90_ms']:.2f} | {r['inference_median_ms']:.2f} "
                         f"| {r['ratio_to_one_scale']:.2f}x | {extra} |")
    L += ["", "## Notes"]
    L += [f"- {n}" for n in bench.notes]
    for name, s in systems.items():
        if "error" in s:
            L.append(f"- **{name} failed** (recorded, not measured): `{s['error'][:600]}`")
        elif "unsupported" in s:
            L.append(f"- {name}: not measured, {s['unsupported']}.")
        elif "compile_s" in s:
            L.append(f"- {name}: torch.compile took {s['compile_s']:.0f} s (first call, not timed).")
        elif "openvino" in s:
            L.append(f"- {name}: OpenVINO {s.get('openvino_build', s['openvino'])}, compiled with PERFORMANCE_HINT "
                     f"{s.get('performance_hint')}, {s.get('num_streams')} stream(s), INFERENCE_NUM_THREADS "
                     f"{s.get('inference_num_threads')}, INFERENCE_PRECISION_HINT {s.get('inference_precision_hint')} "
                     f"(as the compiled model reports them), in {s.get('setup_s', 0):.1f} s (not timed).")
    L += ["- Systems: trigrasp cpu = the native backend in f32, the default (GEMM convolutions on the `gemm` crate, "
          "direct depthwise, the wide 3x3 layers by Winograd F(4x4,3x3), MobileNetV2 blocks fused in row bands, preallocated plan, "
          "its loops on a spinning thread team); trigrasp cpu bf16 = the same with "
          "`--precision bf16`: activations stored in bf16, channels last, from the stem to the heads, every "
          "convolution multiplying bf16 values on AMX tiles and summing in f32 (what PyTorch's compiled bf16 does "
          "through oneDNN); trigrasp software = our WGSL kernels on Mesa's software Vulkan adapter; PyTorch, ONNX "
          "Runtime and OpenVINO run the PyTorch twin (`train/gnac/model.py`) with the same folded weights "
          "(`gnac.export.load_folded`), the last two from its one ONNX export. "
          "Each system runs in its own process; peak RSS is that process's (wait4), trigrasp's including its per-layer "
          "and GEMM-peak measurements.",
          "- `docs/benchmarks.json`: system name -> median_ms, min_ms, max_ms, p90_ms, runs (plus peak_rss_mib, "
          "max_abs_diff and versions); the HTTP rows map p50 to median_ms and add p99_ms and requests_per_s; a system "
          "that failed has `error` instead of times, one this CPU cannot run (OpenVINO bf16 without BF16) `unsupported`; "
          "`multi_scale` holds the `trigrasp bench scales --json` reports."]
    return "\n".join(L) + "\n"


def summary(bench: Bench) -> str:
    """The lines printed at the end: each system's median and its ratio to trigrasp cpu."""
    ours = bench.systems[TRIGRASP_CPU]["median_ms"]
    lines = []
    for name, s in bench.systems.items():
        if "unsupported" in s:
            lines.append(f"{name:<40} not measured: {s['unsupported'][:120]}")
        elif "median_ms" not in s:
            lines.append(f"{name:<40} failed: {s['error'][:120]}")
        elif name.startswith("trigrasp serve"):
            lines.append(f"{name:<40} p50 {s['median_ms']:.1f} ms, p99 {s['p99_ms']:.1f} ms, {s['requests_per_s']:.2f} req/s")
        else:
            ratio = "" if name == TRIGRASP_CPU else "  " + ratio_text(name, s["median_ms"], ours)
            lines.append(f"{name:<40} {s['median_ms']:9.2f} ms (p90 {s['p90_ms']:.2f}, {s['runs']} runs){ratio}")
    lines += [f"trigrasp cpu {v}" for v in verdict(bench.systems)]
    return "\n".join(lines + [f"strongest runtime, {v.replace('**', '')}" for v in runtime_verdicts(bench, "benchmarks.md's stage table")])


def main() -> int:
    ap = argparse.ArgumentParser(description="bench/run's driver (see bench/run --help)")
    ap.add_argument("--quick", action="store_true", help="smoke run: few repeats, short HTTP, writes to bench/out/quick")
    ap.add_argument("--no-software", action="store_true", help="skip trigrasp on the software adapter")
    ap.add_argument("--no-gpu", action="store_true", help="skip trigrasp on a hardware GPU")
    ap.add_argument("--no-compile", action="store_true", help="skip PyTorch compiled bf16")
    ap.add_argument("--no-http", action="store_true", help="skip the HTTP benchmark")
    ap.add_argument("--no-scales", action="store_true", help="skip the multi-scale detector timing")
    ap.add_argument("--no-avx2", action="store_true", help="skip the AVX2-only rows (trigrasp, OpenVINO, PyTorch limited)")
    ap.add_argument("--no-pools", action="store_true", help="skip the trigrasp rows rerun on rayon's pool (TRIGRASP_CPU_POOL=rayon)")
    ap.add_argument("--scales-runs", type=int, help="timed detections per scale set (default 20; quick 3)")
    ap.add_argument("--rematch-rounds", type=int,
                    help="back-to-back rounds of the targets' rows the verdicts are judged by (default 5; quick 1; 0: none)")
    ap.add_argument("--runs", type=int, help="timed forward passes per system (default 100; quick 5)")
    ap.add_argument("--warmup", type=int, help="untimed passes first (default 10; quick 2)")
    ap.add_argument("--software-runs", type=int, help="timed passes on the software adapter (default 3; quick 1)")
    ap.add_argument("--layer-runs", type=int, help="runs of each conv layer alone (default 10; quick 2)")
    ap.add_argument("--http-seconds", type=int, help="wrk duration per concurrency (default 20; quick 3)")
    ap.add_argument("--size", type=int, default=320)
    ap.add_argument("--threads", type=int, default=2, help="threads for PyTorch and ONNX Runtime")
    ap.add_argument("--weights", type=Path, default=WEIGHTS)
    ap.add_argument("--frame", type=Path, default=FRAME)
    ap.add_argument("--trigrasp", type=Path, default=ROOT / "target" / "release" / "trigrasp")
    ap.add_argument("--out", type=Path, help="folder for benchmarks.md/.json (default docs/; quick bench/out/quick)")
    ap.add_argument("--timeout", type=float, default=900, help="seconds per measured process")
    ap.add_argument("--compile-timeout", type=float, default=1200, help="seconds for PyTorch compiled bf16")
    args = ap.parse_args()
    q = args.quick
    for name, full, quick in (("runs", 100, 5), ("warmup", 10, 2), ("software_runs", 3, 1), ("layer_runs", 10, 2),
                              ("http_seconds", 20, 3), ("scales_runs", 20, 3), ("rematch_rounds", 5, 1)):
        if getattr(args, name) is None:
            setattr(args, name, quick if q else full)
    args.http_warmup = 1 if q else 3
    args.out = args.out or (ROOT / "bench" / "out" / "quick" if q else ROOT / "docs")
    args.weights, args.frame = args.weights.resolve(), args.frame.resolve()
    if not args.frame.exists():
        raise SystemExit(f"no frame at {args.frame}: pass --frame PNG")
    command = os.environ.get("BENCH_COMMAND") or shlex.join(["bench/run", *sys.argv[1:]])
    started = datetime.now(timezone.utc)
    t0 = time.perf_counter()
    log("machine facts (2 s sample of busy processes)")
    m = machine()
    bench = Bench(args)
    bench.run_trigrasp()
    if args.no_scales:
        bench.notes.append("The multi-scale detector timing was skipped (--no-scales).")
    else:
        bench.run_scales()
    bench.run_peers()
    bench.run_rematches()
    if args.no_http:
        bench.notes.append("The HTTP benchmark was skipped (--no-http).")
    else:
        try:
            bench.run_http()
        except (RuntimeError, OSError, StopIteration) as e:
            bench.notes.append(f"The HTTP benchmark failed: {e}")
            log(f"HTTP benchmark failed: {e}")
    m["loadavg_end"] = Path("/proc/loadavg").read_text().split()[:3]
    wall = time.perf_counter() - t0
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "benchmarks.md").write_text(render(bench, m, command, started, wall))
    results = {**bench.systems, **({"multi_scale": bench.scales} if bench.scales else {}),
               **({"rematch_rounds": bench.rematch_rounds} if bench.rematch_rounds else {}),
               **({"http_c1_stages_p50_ms": bench.http["c1_stages_p50_ms"]} if "c1_stages_p50_ms" in bench.http else {})}
    (args.out / "benchmarks.json").write_text(json.dumps(results, indent=2) + "\n")
    print(summary(bench))
    log(f"wrote {args.out / 'benchmarks.md'} and {args.out / 'benchmarks.json'} in {wall / 60:.1f} min")
    return 0


if __name__ == "__main__":
    sys.exit(main())
