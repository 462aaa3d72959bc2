"""A training run's state that survives a lost machine: what a chunk commits to the repository.

A run trained in chunks (`gnac.train --state-dir DIR --chunk-min N`, `train/recipe.sh SPLIT
--chunk-min N`) writes two kinds of state after every chunk:

- the **committed state**, `DIR/weights.safetensors` (about 10 MB): the model's own parameters and
  batch-norm statistics (not folded, so training carries on from them unchanged), floats in f16,
  with the whole progress record (`progress`, below) in its metadata under `trigrasp.run_progress`.
  One atomic rename writes both, so the weights and the position they belong to cannot disagree.
  `DIR/progress.json` is the same record for people and diffs, and `DIR/metrics.csv` the per-epoch
  table. These files are meant to be committed (one weights file per run, overwritten).
- the **full checkpoint**, `last.pt` in the checkpoint folder (62 MB with the optimizer's moments,
  never committed): when it belongs to the same position as the committed state, the next chunk
  resumes exactly from it; when it is missing or older, the next chunk starts warm from the
  committed weights with a fresh optimizer and a short lr warm-up, the schedule where it was.

The progress record (a plain dict, JSON):
`position` {epoch: epochs completed, step: steps done in the epoch in progress}, `samples_seen`,
`elapsed_s` (training + validation time, what a time-budget schedule counts), `epoch_partial`
(the loss sums of the epoch in progress), `history` (one row per completed epoch), `validations`
(every validation with its fractional epoch), `chunks` (one record per chunk: machine, wall time,
samples/s, how it resumed and why it stopped), `best`, `config`, `model_id`, `commands`, `seed`.
"""

from __future__ import annotations

import json
import os
import platform
import signal
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import save_file

from .export import atomic_write

PROGRESS_KEY = "trigrasp.run_progress"
WEIGHTS_FILE = "weights.safetensors"
PROGRESS_FILE = "progress.json"
VERSION = 1


class StateError(RuntimeError):
    """A committed state that cannot be used (wrong version, unreadable, another run's)."""


def committed_weights(state_dict: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The model's state dict as committed: floating tensors in f16, integer buffers as they are."""
    return {k: (v.detach().to("cpu", torch.float16) if v.is_floating_point() else v.detach().cpu()).contiguous()
            for k, v in state_dict.items()}


def save_state(state_dir: Path, state_dict: dict[str, torch.Tensor], progress: dict) -> None:
    """Write the committed state of a run: weights + progress in one file (atomic), then the
    readable copies."""
    state_dir = Path(state_dir)
    progress = dict(progress, version=VERSION)
    text = json.dumps(progress, indent=1, sort_keys=True)
    tensors = committed_weights(state_dict)
    atomic_write(state_dir / WEIGHTS_FILE, lambda tmp: save_file(tensors, tmp, metadata={PROGRESS_KEY: text}))
    atomic_write(state_dir / PROGRESS_FILE, lambda tmp: Path(tmp).write_text(text + "\n"))


def has_state(state_dir: Path) -> bool:
    return (Path(state_dir) / WEIGHTS_FILE).is_file()


def load_state(state_dir: Path) -> tuple[dict[str, torch.Tensor], dict]:
    """(state dict in f32, progress) of a committed state; the progress is the one stored with the
    weights (progress.json is only a copy)."""
    path = Path(state_dir) / WEIGHTS_FILE
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as e:  # a truncated or foreign file: say which and why
        raise StateError(f"{path}: not a readable run state ({e})") from e
    if PROGRESS_KEY not in meta:
        raise StateError(f"{path}: no {PROGRESS_KEY} metadata (not a run state written by gnac.train)")
    progress = json.loads(meta[PROGRESS_KEY])
    if progress.get("version") != VERSION:
        raise StateError(f"{path}: run state version {progress.get('version')}, this code reads {VERSION}")
    return {k: v.float() if v.is_floating_point() else v for k, v in tensors.items()}, progress


def same_position(a: dict, b: dict) -> bool:
    """Whether two progress records stand at the same point of the same run."""
    keys = ("run", "position", "samples_seen")
    return all(a.get(k) == b.get(k) for k in keys)


def cpu_info() -> tuple[str, set[str]]:
    """The first CPU's model name and flags from /proc/cpuinfo (the platform's machine name and
    no flags where it cannot be read)."""
    model, flags = platform.machine(), set()
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return model, flags
    for line in lines:
        if line.startswith("model name"):
            model = line.split(":", 1)[1].strip()
        elif line.startswith("flags"):
            flags = set(line.split(":", 1)[1].split())
            break
    return model, flags


def machine() -> str:
    """The CPU this chunk ran on, in the terms the project's figures use."""
    model, flags = cpu_info()
    isa = ("AMX" if "amx_bf16" in flags else "AVX512-BF16" if "avx512_bf16" in flags
           else "AVX-512" if "avx512f" in flags else "AVX2" if "avx2" in flags else "baseline")
    return f"{model} ({isa}, {os.cpu_count()} cores)"


def cpu_has_bf16() -> bool:
    """Whether this CPU has bf16 arithmetic in hardware (AMX or AVX512-BF16); without it bf16
    autocast is emulated and slower than f32."""
    flags = cpu_info()[1]
    return "amx_bf16" in flags or "avx512_bf16" in flags


class StopRequest:
    """Set by SIGTERM (and SIGINT): the training loop finishes the step it is in, writes the state
    and exits 0."""

    def __init__(self) -> None:
        self.signal: str | None = None

    def install(self) -> "StopRequest":
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, _frame) -> None:
        self.signal = signal.Signals(signum).name

    @property
    def requested(self) -> bool:
        return self.signal is not None
