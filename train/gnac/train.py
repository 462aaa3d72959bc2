"""Training GNAC on the Cornell copy.

    cd train && python -m gnac.train --name mbv2-iw --epochs 40 --milestones 20,30,36

Adam (lr 1e-3, halved at fixed epoch milestones); loss = class-weighted softmax cross-entropy
(confidence) + w_angle * sigmoid BCE (angle bins, graspable pixels) + w_width * MSE (width,
graspable pixels). MobileNetV2 starts from the ImageNet weights. After every epoch the model is
validated (top-1 on the split's test crops: the paper's triangle metric with the configured base,
the strict triangle metric with each label's jaw as base, the rectangle metric) as the exported
file will compute it (folded, f16, evaluated in f32); the weights are exported with a model card
on improvement of the mean triangle accuracy (`--select best`) or every validated epoch
(`--select last`: the final epoch of the schedule is the result, no test set picks it).

`--split iw,ow` trains on the ids that both splits train on and validates on both test sets, so
one model has an honest image-wise and an object-wise accuracy (the committed model). Everything under `runs/<name>/`: log, `metrics.csv`,
`metrics.png`, `last.pt` (resume with `--resume auto`), `best.pt`. All files are written
atomically (temp file + rename), so killing the run at any time leaves usable files.
"""

from __future__ import annotations

import time

PROCESS_START = time.time()  # a chunk's minutes count from here, before torch's import

import argparse  # noqa: E402
import csv
import json
import shlex
import sys
from datetime import datetime, timezone
from pathlib import Path

import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader
from tqdm import tqdm

from .augment import AugmentParams
from .config import BackboneConfig, GnacConfig
from .data import REPO_ROOT, all_ids, load_crops, load_raw, resolve_data_root
from .dataset import GraspDataset
from .evaluate import Accuracy, evaluate_model, test_samples
from .export import (DTYPES, atomic_write, calibrate_batch_norm, export, folded_tensors, load_folded_into,
                     read_folded)
from .model import Gnac
from .pretrained import load_imagenet_mobilenet_v2
from .run_state import StateError, StopRequest, cpu_has_bf16, has_state, load_state, machine, same_position, save_state
from .splits import SPLITS_DIR, read_split

RUNS_DIR = REPO_ROOT / "train" / "runs"
SHORT_NAMES = {"mobilenet_v2": "mbv2", "resnet": "resnet", "plain": "plain"}
LOSS_KEYS = ("loss", "loss_confidence", "loss_angle", "loss_width")
# Validation metrics, as `Accuracy` attributes: the triangle metric with the configured base, the
# strict one (base = each ground-truth rectangle's jaw) and the rectangle metric. Rows of runs made
# before `triangle_strict` existed lack it (blank in metrics.csv, absent from the plot).
METRICS = ("triangle", "triangle_strict", "rectangle")


def csv_fields(kinds: list[str]) -> list[str]:
    """metrics.csv columns: losses, then the accuracy of each metric per validated split."""
    accs = [f"{m}_{k}" for k in kinds for m in METRICS]
    return ["epoch", "steps", "lr", *LOSS_KEYS, *accs, "train_s", "val_s", "elapsed_s"]


# --------------------------------------------------------------------------- configuration
def build_config(args) -> GnacConfig:
    """The model config: `--config` JSON file if given, else docs/model.md's default; then the
    command-line overrides."""
    cfg = GnacConfig.from_json(Path(args.config).read_text()) if args.config else GnacConfig()
    changes = {}
    if args.backbone:
        changes["backbone"] = BackboneConfig.from_dict(json.loads(args.backbone))
    if args.aspp_rates is not None:
        changes["aspp_rates"] = [int(r) for r in args.aspp_rates.split(",") if r.strip()]
    if args.output_stride:
        changes["output_stride"] = args.output_stride
    return cfg.replace(**changes) if changes else cfg


# The shipped model trains on every labelled id (`--split all`); its files carry no split suffix
# (nor do those of the earlier model trained on the ids both splits train on, `iw,ow`).
SHIPPED_SPLITS = ("all", "iw+ow")


def split_suffix(split_kind: str) -> str:
    return "" if split_kind in SHIPPED_SPLITS else f"-{split_kind.replace('+', '-')}"


def all_data_split(data_root: Path) -> dict:
    """Every labelled image id of the data (crops and raw frames) for training, no test set:
    the production model. Its accuracy is the per-split models' of the same recipe."""
    return {"kind": "all", "seed": None, "train": all_ids(data_root), "tests": {}}


def default_model_id(cfg: GnacConfig, split_kind: str) -> str:
    rates = "".join(str(r) for r in cfg.aspp_rates) or "none"
    return f"gnac-{SHORT_NAMES[cfg.backbone.kind]}-aspp{rates}{split_suffix(split_kind)}-v2"


def default_export_path(cfg: GnacConfig, split_kind: str) -> Path:
    return REPO_ROOT / "weights" / f"gnac-{SHORT_NAMES[cfg.backbone.kind]}{split_suffix(split_kind)}.safetensors"


def combined_split(splits: list[dict]) -> dict:
    """Several splits as one: train on the ids every one of them trains on (so no id of any test
    set is trained on), test sets kept apart by kind."""
    train = set.intersection(*(set(sp["train"]) for sp in splits))
    assert not any(train & set(sp["test"]) for sp in splits)
    return {"kind": "+".join(sp["kind"] for sp in splits), "seed": splits[0]["seed"],
            "train": sorted(train), "tests": {sp["kind"]: set(sp["test"]) for sp in splits}}


class Schedule:
    """Step learning-rate schedule: `lr` halved at each fixed milestone reached.

    Milestones are epochs (counted from 0), or, with a time budget (`budget_s`), fractions of that
    budget of training time: on a shared 2-core machine where other builds take priority, the
    time an epoch takes varies tenfold, so a fixed epoch count cannot be sized in advance. With a
    budget, training stops (mid-epoch if need be) once the budget is spent, `epochs` capping it."""

    def __init__(self, lr: float, epochs: int, milestones: list[int],
                 budget_s: float | None = None, fractions: list[float] | None = None,
                 stop_s: float | None = None) -> None:
        self.base, self.epochs, self.milestones = lr, epochs, milestones
        self.budget_s, self.fractions = budget_s, fractions or []
        self.stop_s = stop_s  # a hard stop that leaves the lr schedule as it is (`--stop-after-min`)

    def lr(self, epoch: int, elapsed_s: float) -> float:
        if self.budget_s:
            return self.base * 0.5 ** sum(elapsed_s >= f * self.budget_s for f in self.fractions)
        return self.base * 0.5 ** sum(epoch >= m for m in self.milestones)

    def out_of_time(self, elapsed_s: float) -> bool:
        return (bool(self.budget_s) and elapsed_s >= self.budget_s) or (
            bool(self.stop_s) and elapsed_s >= self.stop_s)

    def describe(self) -> str:
        if self.budget_s:
            return (f"time budget {self.budget_s / 60:g} min (at most {self.epochs} epochs), "
                    f"lr {self.base:g} halved at {self.fractions} of the budget")
        return f"{self.epochs} epochs, lr {self.base:g} halved at epochs {self.milestones}"


# --------------------------------------------------------------------------- loss
class GraspLoss:
    """Softmax CE on confidence (class weights [1, pos_weight]) + w_angle * BCE on the angle bins
    + w_width * MSE on width; the last two only over graspable pixels (target confidence 1)."""

    def __init__(self, pos_weight: float, w_angle: float, w_width: float) -> None:
        self.class_weight = torch.tensor([1.0, pos_weight])
        self.w_angle, self.w_width = w_angle, w_width

    def __call__(self, outputs, conf_t, angle_t, width_t) -> dict[str, torch.Tensor]:
        conf, angle, width = (o.float() for o in outputs)
        l_conf = F.cross_entropy(conf, conf_t, weight=self.class_weight.to(conf.device))
        mask = conf_t == 1
        if mask.any():
            a = angle.permute(0, 2, 3, 1)[mask]
            l_angle = F.binary_cross_entropy_with_logits(a, angle_t.permute(0, 2, 3, 1)[mask])
            l_width = F.mse_loss(width[:, 0][mask], width_t[:, 0][mask])
        else:
            l_angle = l_width = conf.sum() * 0.0
        total = l_conf + self.w_angle * l_angle + self.w_width * l_width
        return {"loss": total, "loss_confidence": l_conf, "loss_angle": l_angle, "loss_width": l_width}


# --------------------------------------------------------------------------- run artefacts
def save_checkpoint(path: Path, state: dict) -> None:
    atomic_write(path, lambda tmp: torch.save(state, tmp))


def write_csv(path: Path, rows: list[dict], kinds: list[str]) -> None:
    def write(tmp):
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=csv_fields(kinds), restval="")
            w.writeheader()
            w.writerows(rows)
    atomic_write(path, write)


def plot_history(path: Path, rows: list[dict], kinds: list[str], validations: list[dict] | None = None) -> None:
    """Losses per epoch and the validation accuracy: every validation of `validations` (epoch
    ends and chunk ends, at fractional epochs) when given, else the rows' own columns."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [r["epoch"] for r in rows]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    for k in ("loss", "loss_confidence", "loss_angle", "loss_width"):
        a1.plot(ep, [r[k] for r in rows], label=k)
    a1.set_yscale("log")
    a1.set_xlabel("epoch")
    a1.legend()
    a1.set_title("training loss")
    points = rows if validations is None else validations
    for kind in kinds:
        for m in METRICS:
            pts = [(r["epoch"], r[f"{m}_{kind}"]) for r in points if r.get(f"{m}_{kind}") not in (None, "")]
            if pts:
                a2.plot([e for e, _ in pts], [v for _, v in pts], marker=".", label=f"{m.replace('_', ' ')} {kind}")
    a2.set_xlabel("epoch")
    a2.set_ylabel("top-1 accuracy (%)")
    if a2.lines:
        a2.legend()
    a2.grid(alpha=0.3)
    a2.set_title("validation accuracy")
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=90))
    plt.close(fig)


def model_card(path: Path, info: dict, cfg: GnacConfig) -> None:
    """The markdown model card beside the exported weights."""
    rows = "\n".join(
        f"| {kind} | triangle (paper metric: angle < 30 deg, triangle IoU > 0.25, base d = {cfg.base:g}) "
        f"| {a['triangle']:.2f}% ({a['triangle_k']}/{a['n']}) |\n"
        f"| {kind} | triangle strict (angle < 30 deg, triangle IoU > 0.25, base d = each ground-truth "
        f"rectangle's jaw size) | {a['triangle_strict']:.2f}% ({a['triangle_strict_k']}/{a['n']}) |\n"
        f"| {kind} | rectangle (angle < 30 deg mod pi, IoU > 0.25) | {a['rectangle']:.2f}% ({a['rectangle_k']}/{a['n']}) |"
        for kind, a in info["accuracy"].items())
    splits = ", ".join(f"`train/splits/{k}.json`" for k in info["accuracy"]) or "none (every labelled id)"
    if info["select"] == "last":
        chosen = ("This is the last epoch validated under a fixed schedule: the test sets measured it but "
                  "chose nothing.")
    else:
        chosen = ("Validation ran on the test split itself and picked this epoch, so the figures are "
                  "slightly optimistic (no separate validation set: the data copy is small).")
    if info["accuracy"]:
        accuracy = f"""## Accuracy (top-1 on the crops224 crops of each split's test ids; `trigrasp eval --split <split>`)
| split | metric | accuracy |
|---|---|---|
{rows}

{chosen} Figures are those of the exported file (folded, {info['dtype']}, evaluated in f32). See
docs/accuracy.md."""
    else:
        accuracy = """## Accuracy
Trained on every labelled image id of the data (crops and raw frames): no test set is left, so
these weights have no accuracy of their own, and `trigrasp eval` refuses to score them on a
split's test ids (they were trained on them). The recipe's accuracy is that of the per-split
models trained by the same command on each split's training ids, measured on its test ids:
`weights/gnac-mbv2-iw.md` and `weights/gnac-mbv2-ow.md`, and docs/accuracy.md."""
    text = f"""# {info['model_id']}

GNAC (DeepLab V3+ with ASPP) for the three-finger gripper, trained by `train/gnac/train.py`.
Exported (batch norm folded, {info['dtype']}) to `{info['weights']}`; the same facts are in its
`trigrasp.card` metadata. Written automatically by the training run.

{accuracy}

## Training
- data: `{info['data']}` (crops224 crops and raw frames of the train ids: {info['train_samples']} samples per epoch)
- split: {splits}, seed {info['split_seed']}: trained on the {info['train_ids']} image ids that {"every listed split trains on" if len(info["accuracy"]) > 1 else "the split trains on" if info["accuracy"] else "the data labels"} (test ids: {info['test_ids']})
- seed: {info['seed']}
- epoch: {info['epoch']}{' (best so far)' if info['select'] == 'best' else ''}; schedule: {info['schedule']}
- training time so far: {info['train_time_min']:.1f} min on {info['device']}
- augmentation: {info.get('augment', 'default')}
- loss: CE(confidence, class weights [1, {info['pos_weight']}]) + {info['w_angle']} * BCE(angle) + {info['w_width']} * MSE(width)
- init: {info['init']}
- command (from the repository root): `{info['command']}`
- finished: {info['time']}

## Config (`trigrasp.config`)
```json
{cfg.to_json(indent=2)}
```
"""
    atomic_write(path, lambda tmp: Path(tmp).write_text(text))


# --------------------------------------------------------------------------- main loop
def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--name", required=True, help="run name: artefacts go to train/runs/<name>/")
    ap.add_argument("--data", default=None, help="Cornell folder (default ../shared/data/cornell from the repo root)")
    ap.add_argument("--split", default="iw", help="iw, ow, a split .json, a comma list (iw,ow: train on the "
                    "ids all of them train on, validate on each test set), or all (every labelled id, no "
                    "test set: the production model)")
    ap.add_argument("--select", choices=("best", "last"), default="best",
                    help="export on a better validation score (mean triangle over the splits) or every "
                         "validated epoch (the schedule's last epoch is the result)")
    ap.add_argument("--val-every", type=int, default=1, help="validate every N epochs (and after the last)")
    ap.add_argument("--splits-dir", type=Path, default=SPLITS_DIR)
    ap.add_argument("--config", default=None, help="model config JSON file (default: docs/model.md's)")
    ap.add_argument("--backbone", default=None, help='JSON, e.g. \'{"kind":"resnet","layers":[3,4,23,3]}\'')
    ap.add_argument("--aspp-rates", default=None, help="comma list, e.g. 1,2,4,6 (empty string: no ASPP)")
    ap.add_argument("--output-stride", type=int, default=None)
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--milestones", default="20,30,36", help="epochs at which the lr halves")
    ap.add_argument("--budget-min", type=float, default=None,
                    help="training-time budget (min, train + validation, resumed runs included): "
                         "lr halves at --budget-milestones fractions of it, training stops when spent")
    ap.add_argument("--budget-milestones", default="0.5,0.75,0.9")
    ap.add_argument("--stop-after-min", type=float, default=None,
                    help="hard stop after this much training time (min, train + validation, resumed runs "
                         "included), validating and exporting the epoch it stops in; unlike --budget-min "
                         "the epoch milestones stay (the run stops short of the recipe, resumable)")
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--batch-size", type=int, default=8)
    ap.add_argument("--pos-weight", type=float, default=4.0, help="CE weight of the graspable class")
    ap.add_argument("--w-angle", type=float, default=5.0)
    ap.add_argument("--w-width", type=float, default=10.0)
    ap.add_argument("--scale-range", default="0.85,1.15",
                    help="random scale of each sample, lo,hi (1: the crops' own object scale)")
    ap.add_argument("--log-scale", action="store_true", help="draw the scale log-uniformly in --scale-range")
    ap.add_argument("--repeat-raw", type=int, default=2, help="visits of each raw frame per epoch")
    ap.add_argument("--seed", type=int, default=42)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--workers", type=int, default=0,
                    help="data loader processes (0: measured fastest on 2 cores, 0.62 vs 1.3 s/step)")
    ap.add_argument("--bf16", action=argparse.BooleanOptionalAction, default=None,
                    help="bf16 autocast (default: on CUDA and on CPUs with bf16 hardware, AMX or AVX512-BF16; "
                         "measured 0.71 s vs 1.0 s per step on AMX)")
    ap.add_argument("--device", choices=("cpu", "cuda"), default="cpu",
                    help="cuda: model and validation on the GPU, --bf16 autocast on cuda, pinned loaders")
    ap.add_argument("--packed", type=Path, default=None,
                    help="read the data from a file of `python -m gnac.pack` instead of --data")
    ap.add_argument("--runs-dir", type=Path, default=RUNS_DIR, help="parent of the run folder <name>/")
    ap.add_argument("--no-pretrained", action="store_true", help="no ImageNet weights for MobileNetV2")
    ap.add_argument("--init", type=Path, default=None, help="start from exported .safetensors weights")
    ap.add_argument("--resume", default=None, help="a last.pt, or 'auto' for runs/<name>/last.pt")
    ap.add_argument("--export", type=Path, default=None,
                    help="exported weights path (default weights/gnac-<backbone>[-<split>].safetensors)")
    ap.add_argument("--export-dtype", choices=("f16", "f32"), default="f16")
    ap.add_argument("--model-id", default=None)
    ap.add_argument("--replace-better", action="store_true",
                    help="export even if the existing file's card reports a better accuracy on this split")
    ap.add_argument("--state-dir", type=Path, default=None,
                    help="the run's committed state (gnac.run_state): resumed from when present, written after "
                         "every epoch and at the end of the chunk")
    ap.add_argument("--checkpoint-dir", type=Path, default=None,
                    help="where the full checkpoint last.pt (with the optimizer) lives (default runs/<name>/)")
    ap.add_argument("--chunk-min", type=float, default=None,
                    help="train for this many minutes of wall time from the run's state, validate, write the "
                         "state and exit 0 within them (SIGTERM: write the state at once and exit 0)")
    ap.add_argument("--warmup-steps", type=int, default=100,
                    help="lr warm-up after a warm restart from committed weights (fresh optimizer)")
    ap.add_argument("--max-steps", type=int, default=None, help="steps per epoch (smoke tests)")
    ap.add_argument("--val-limit", type=int, default=None, help="validate on the first N test crops only")
    return ap.parse_args(argv)


def repo_relative(command: str) -> str:
    """`command` (run from train/) with this checkout's absolute paths made relative to train/."""
    return command.replace(str(REPO_ROOT / "train") + "/", "").replace(str(REPO_ROOT) + "/", "../")


def existing_bar(path: Path, kinds: list[str]) -> float:
    """Mean triangle accuracy recorded in an existing export over the same splits (-1 if none)."""
    if not path.exists():
        return -1.0
    try:
        _, _, meta = read_folded(path)
        acc = json.loads(meta.get("trigrasp.card", "{}")).get("accuracy", {})
        if set(acc) != set(kinds):
            return -1.0
        return sum(float(acc[k]["triangle"]) for k in kinds) / len(kinds)
    except Exception as e:  # a broken file is no bar
        print(f"warning: cannot read {path}: {e}")
        return -1.0


def new_progress(args, cfg: GnacConfig, model_id: str, steps_per_epoch: int, init_desc: str) -> dict:
    """The progress record of a run that has not trained yet (gnac.run_state describes it)."""
    return {"run": args.name, "position": {"epoch": 0, "step": 0}, "samples_seen": 0, "elapsed_s": 0.0,
            "epoch_partial": None, "best": -1.0, "history": [], "validations": [], "chunks": [],
            "config": cfg.to_json(), "model_id": model_id, "commands": [], "seed": args.seed,
            "steps_per_epoch": steps_per_epoch, "batch_size": args.batch_size, "init": init_desc,
            "val_s_last": None, "save_s_last": None}


def where_to_resume(args, run_dir: Path) -> tuple[dict | None, tuple[dict, dict] | None, str]:
    """(full checkpoint, committed (state dict, progress), how the run resumes: exact | warm | new).

    An explicit `--resume` is taken as it is. Otherwise, with a committed state, the full
    checkpoint is used only when it stands at the committed position (else it is older or another
    run's, and the committed weights start the chunk warm)."""
    committed = load_state(args.state_dir) if args.state_dir and has_state(args.state_dir) else None
    if committed is not None and committed[1].get("run") != args.name:
        raise StateError(f"{args.state_dir}: the state of run {committed[1].get('run')!r}, not {args.name!r}")
    if args.resume:
        path = run_dir / "last.pt" if args.resume == "auto" else Path(args.resume)
        full = torch.load(path, map_location="cpu", weights_only=False)
        if "progress" not in full:
            raise StateError(f"{path}: a checkpoint without a progress record (made before run states)")
        print(f"resuming exactly from {path}", flush=True)
        return full, committed, "exact"
    path = args.checkpoint_dir / "last.pt"
    if committed is not None and path.is_file():
        full = torch.load(path, map_location="cpu", weights_only=False)
        if same_position(full.get("progress", {}), committed[1]):
            print(f"resuming exactly from {path} (at the committed position)", flush=True)
            return full, committed, "exact"
        print(f"{path} is not at the committed position: starting warm from the committed weights", flush=True)
    if committed is not None:
        p = committed[1]["position"]
        print(f"resuming warm from {args.state_dir}: epoch {p['epoch']} step {p['step']}, fresh optimizer "
              f"with a {args.warmup_steps}-step lr warm-up", flush=True)
        return None, committed, "warm"
    return None, None, "new"


def main(argv=None) -> None:
    t_start = PROCESS_START if argv is None else time.time()
    stop = StopRequest().install()
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.packed is not None:
        args.data = str(args.packed)
    device = torch.device(args.device)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            sys.exit("--device cuda: CUDA is not available on this machine")
        torch.backends.cudnn.benchmark = True
        print(f"device: {torch.cuda.get_device_name(0)}", flush=True)
    if args.bf16 is None:  # autocast only where bf16 is hardware: emulated bf16 is slower than f32
        args.bf16 = device.type == "cuda" or cpu_has_bf16()
    run_dir = args.runs_dir / args.name
    run_dir.mkdir(parents=True, exist_ok=True)
    args.checkpoint_dir = Path(args.checkpoint_dir) if args.checkpoint_dir else run_dir
    args.checkpoint_dir.mkdir(parents=True, exist_ok=True)
    command = "cd train && python -m gnac.train " + shlex.join(sys.argv[1:] if argv is None else argv)
    milestones = [int(m) for m in args.milestones.split(",") if m.strip()]
    schedule = Schedule(args.lr, args.epochs, milestones,
                        args.budget_min * 60 if args.budget_min else None,
                        [float(f) for f in args.budget_milestones.split(",") if f.strip()],
                        args.stop_after_min * 60 if args.stop_after_min else None)
    print(f"schedule: {schedule.describe()}")

    full, committed, resumed = where_to_resume(args, run_dir)
    stored = full["progress"] if full is not None else committed[1] if committed is not None else None
    if stored is not None:
        cfg = GnacConfig.from_json(stored["config"])
    elif args.init:
        cfg = read_folded(args.init)[0]
    else:
        cfg = build_config(args)

    data_root = resolve_data_root(args.data)
    if args.split == "all":
        split = all_data_split(data_root)
        if args.select != "last":
            print("--split all has no test set: every validated epoch is exported (--select last)")
            args.select = "last"
    else:
        split = combined_split([read_split(s, args.splits_dir) for s in args.split.split(",")])
    kinds = list(split["tests"])
    train_ids = set(split["train"])
    train_samples = load_crops(data_root, train_ids) + load_raw(data_root, train_ids)
    test_ids = set().union(*split["tests"].values())
    val_samples = test_samples(data_root, {"test": sorted(test_ids)})[: args.val_limit]
    lo, hi = (float(v) for v in args.scale_range.split(","))
    augment = AugmentParams(scale=(lo, hi), log_scale=args.log_scale)
    dataset = GraspDataset(train_samples, cfg, augment, repeat_raw=args.repeat_raw, seed=args.seed)
    steps_per_epoch = len(dataset) // args.batch_size
    if args.max_steps is not None:
        steps_per_epoch = min(args.max_steps, steps_per_epoch)
    print(f"data {data_root}: {len(dataset)} training samples/epoch ({len(train_ids)} ids, {steps_per_epoch} "
          f"steps of {args.batch_size}), {len(val_samples)} validation crops ({split['kind']} test ids)")

    model = Gnac(cfg)
    init_desc = "random"
    if full is not None:
        model.load_state_dict(full["model"])
    elif committed is not None:
        model.load_state_dict(committed[0])
    elif args.init:
        _, tensors, _ = read_folded(args.init)
        load_folded_into(model, tensors)
        calib = DataLoader(dataset, batch_size=args.batch_size, shuffle=True,
                           generator=torch.Generator().manual_seed(args.seed))
        calibrate_batch_norm(model, (b[0] for _, b in zip(range(8), calib)))
        init_desc = f"folded weights {args.init} (batch norm recalibrated)"
    elif cfg.backbone.kind == "mobilenet_v2" and not args.no_pretrained:
        n = load_imagenet_mobilenet_v2(model)
        init_desc = f"ImageNet MobileNetV2 (torchvision mobilenet_v2-b0353104.pth, {n} tensors)"
    model = model.to(device, memory_format=torch.channels_last)
    opt = torch.optim.Adam(model.parameters(), lr=args.lr)
    if full is not None:
        opt.load_state_dict(full["optimizer"])
    loss_fn = GraspLoss(args.pos_weight, args.w_angle, args.w_width)

    model_id = stored["model_id"] if stored else args.model_id or default_model_id(cfg, split["kind"])
    progress = stored if stored is not None else new_progress(args, cfg, model_id, steps_per_epoch, init_desc)
    if progress["steps_per_epoch"] != steps_per_epoch or progress["batch_size"] != args.batch_size:
        raise StateError(f"the run's epochs were {progress['steps_per_epoch']} steps of {progress['batch_size']}, "
                         f"these arguments make {steps_per_epoch} of {args.batch_size}: not the same run")
    progress["commands"].append(command)
    torch.manual_seed(args.seed + progress["samples_seen"])  # dropout: a fresh stream per chunk
    export_path = args.export or default_export_path(cfg, split["kind"])
    if not args.replace_better and args.select == "best":
        floor = existing_bar(export_path, kinds)
        if floor > progress["best"]:
            print(f"{export_path} already reports {floor:.2f}% on {split['kind']}: exporting only above it")
            progress["best"] = floor

    def validate() -> tuple[dict[str, Accuracy], float]:
        """Accuracy per split of the weights as exported: folded, rounded to the export dtype,
        run in f32 (what `trigrasp eval` runs)."""
        if not split["tests"]:
            return {}, 0.0
        t = time.time()
        exported = Gnac(cfg)
        load_folded_into(exported, folded_tensors(model.eval(), DTYPES[args.export_dtype]))
        acc = evaluate_model(exported.to(device), val_samples, cfg, batch_size=16, device=device)
        model.train()
        return {k: acc.restricted(ids) for k, ids in split["tests"].items()}, time.time() - t

    def score(accs: dict[str, Accuracy]) -> float:
        if not accs:
            return 0.0
        return sum(Accuracy.pct(a.triangle, a.n) for a in accs.values()) / len(accs)

    def describe(accs: dict[str, Accuracy]) -> str:
        return " | ".join(f"{k} {' '.join(a.lines())}" for k, a in accs.items())

    if args.init and stored is None:
        accs, _ = validate()
        progress["best"] = max(progress["best"], score(accs))  # export only what beats the start
        print(f"initial weights: {describe(accs)}")

    def card_of(accs: dict[str, Accuracy], epoch_done: float) -> dict:
        return {
            "model_id": model_id, "weights": str(export_path.resolve().relative_to(REPO_ROOT))
            if export_path.resolve().is_relative_to(REPO_ROOT) else str(export_path),
            "dtype": args.export_dtype, "epoch": round(epoch_done, 3), "schedule": schedule.describe(),
            "seed": args.seed, "split_seed": split["seed"], "train_ids": len(split["train"]),
            "test_ids": ", ".join(f"{len(ids)} {k}" for k, ids in split["tests"].items()) or "none",
            "held_out": list(split["tests"]),
            "train_samples": len(dataset), "select": args.select,
            "data": str(args.data or "../shared/data/cornell"), "init": progress["init"],
            "augment": f"rotation 0-360 deg, mirror, scale {lo:g}-{hi:g}"
            + (" log-uniform" if args.log_scale else "") + f", shift, colour; raw frames x{args.repeat_raw}",
            "pos_weight": args.pos_weight, "w_angle": args.w_angle, "w_width": args.w_width,
            "train_time_min": progress["elapsed_s"] / 60.0,
            "device": (f"CUDA {torch.cuda.get_device_name(0)}" if device.type == "cuda" else f"CPU, {args.threads} threads")
            + (", bf16 autocast" if args.bf16 else ""),
            "chunks": len(progress["chunks"]) + 1,
            "command": repo_relative(" ; resumed: ".join(progress["commands"])),
            "time": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "accuracy": {k: {"n": a.n, **{m: Accuracy.pct(getattr(a, m), a.n) for m in METRICS},
                             **{f"{m}_k": getattr(a, m) for m in METRICS}} for k, a in accs.items()},
        }

    def record_validation(accs: dict[str, Accuracy], val_s: float, epoch_done: float, at: str) -> None:
        """Log a validation, keep it in the progress, export the weights when the selection says so."""
        progress["val_s_last"] = val_s
        entry = {"epoch": round(epoch_done, 4), "samples_seen": progress["samples_seen"], "at": at,
                 "val_s": round(val_s, 1)}
        for k, a in accs.items():
            for m in METRICS:
                entry[f"{m}_{k}"] = Accuracy.pct(getattr(a, m), a.n)
        progress["validations"].append(entry)
        print(f"  val at epoch {epoch_done:.3f} ({at}): {describe(accs)} ({val_s:.0f} s)", flush=True)
        if args.select == "last" or score(accs) > progress["best"]:
            progress["best"] = score(accs) if args.select == "best" else max(progress["best"], score(accs))
            card = card_of(accs, epoch_done)
            export(model.eval(), export_path, model_id, args.export_dtype, card)
            model_card(export_path.with_suffix(".md"), card, cfg)
            model.train()
            print(f"  exported {export_path}", flush=True)

    def save_all(with_optimizer: bool = True) -> None:
        t = time.time()
        if with_optimizer:
            save_checkpoint(args.checkpoint_dir / "last.pt", {
                "model": model.state_dict(), "optimizer": opt.state_dict(), "progress": progress,
                "args": vars(args) | {"export": str(export_path)}})
        if args.state_dir:
            save_state(args.state_dir, model.state_dict(), progress)
            write_csv(Path(args.state_dir) / "metrics.csv", progress["history"], kinds)
        write_csv(run_dir / "metrics.csv", progress["history"], kinds)
        plot_history(run_dir / "metrics.png", progress["history"], kinds, progress["validations"])
        progress["save_s_last"] = time.time() - t

    def reserve_s() -> float:
        """Time kept back at the end of a chunk for its validation and the writes."""
        chunk_s = args.chunk_min * 60
        val = (1.3 * progress["val_s_last"] if progress["val_s_last"] is not None
               else min(0.25 * chunk_s, 300.0)) if split["tests"] else 0.0
        return val + 1.5 * (progress["save_s_last"] if progress["save_s_last"] is not None else 10.0)

    deadline = t_start + args.chunk_min * 60 if args.chunk_min else None
    chunk = {"started_utc": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"), "machine": machine(),
             "threads": args.threads, "bf16": bool(args.bf16), "device": device.type, "resumed": resumed,
             "from": dict(progress["position"]), "steps": 0, "train_s": 0.0}
    if deadline:
        print(f"chunk: {args.chunk_min:g} min, resumed {resumed} at epoch {progress['position']['epoch']} step "
              f"{progress['position']['step']}, keeping {reserve_s():.0f} s for validation and writes", flush=True)
    step_losses: list[float] = []
    warmup_left = args.warmup_steps if resumed == "warm" else 0
    stop_reason = "schedule end"
    validated_here = False
    while progress["position"]["epoch"] < args.epochs:
        epoch, step = progress["position"]["epoch"], progress["position"]["step"]
        if schedule.out_of_time(progress["elapsed_s"]):
            stop_reason = "time budget"
            break
        dataset.set_epoch(epoch)
        order = torch.randperm(len(dataset), generator=torch.Generator().manual_seed(args.seed + epoch))
        order = order[step * args.batch_size: steps_per_epoch * args.batch_size].tolist()
        loader = DataLoader(dataset, batch_size=args.batch_size, sampler=order, drop_last=True,
                            num_workers=args.workers, pin_memory=device.type == "cuda")
        partial = progress["epoch_partial"] or {"sums": {k: 0.0 for k in LOSS_KEYS}, "steps": 0, "train_s": 0.0}
        model.train()
        t0 = time.time()
        bar = tqdm(loader, total=steps_per_epoch - step, desc=f"epoch {epoch + 1}/{args.epochs}",
                   mininterval=1.0 if sys.stderr.isatty() else 60.0, ascii=True, file=sys.stderr)
        stopped = None
        for x, conf_t, angle_t, width_t in bar:
            if stop.requested:
                stopped = f"signal {stop.signal}"
            elif deadline and time.time() + reserve_s() >= deadline:
                stopped = "chunk time"
            elif schedule.out_of_time(progress["elapsed_s"] + time.time() - t0):
                stopped = "time budget"
            if stopped:
                break
            lr = schedule.lr(epoch, progress["elapsed_s"] + time.time() - t0)
            if warmup_left:  # a warm restart: Adam's moments start from nothing
                lr *= 1.0 - warmup_left / (args.warmup_steps + 1)
                warmup_left -= 1
            for g in opt.param_groups:
                g["lr"] = lr
            if device.type == "cuda":
                x, conf_t, angle_t, width_t = (t.to(device, non_blocking=True) for t in (x, conf_t, angle_t, width_t))
            x = x.contiguous(memory_format=torch.channels_last)
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=args.bf16):
                outputs = model(x)
            losses = loss_fn(outputs, conf_t, angle_t, width_t)
            opt.zero_grad(set_to_none=True)
            losses["loss"].backward()
            opt.step()
            for k in LOSS_KEYS:
                partial["sums"][k] += losses[k].item()
            step_losses.append(losses["loss"].item())
            bar.set_postfix(loss=f"{step_losses[-1]:.3f}", refresh=False)
            step += 1
            validated_here = False
            partial["steps"] = step
            progress["samples_seen"] += args.batch_size
            chunk["steps"] += 1
        bar.close()
        train_s = time.time() - t0
        partial["train_s"] += train_s
        chunk["train_s"] += train_s
        progress["elapsed_s"] += train_s
        progress["position"] = {"epoch": epoch, "step": step}
        progress["epoch_partial"] = partial
        if stopped:
            stop_reason = stopped
            break
        # the epoch is complete
        n = max(partial["steps"], 1)
        row = {"epoch": epoch + 1, "steps": partial["steps"], "lr": schedule.lr(epoch, progress["elapsed_s"]),
               **{k: v / n for k, v in partial["sums"].items()}, "train_s": round(partial["train_s"], 1)}
        final = epoch + 1 == args.epochs
        accs, val_s = validate() if final or (epoch + 1) % args.val_every == 0 else (None, 0.0)
        progress["elapsed_s"] += val_s
        row.update({"val_s": round(val_s, 1), "elapsed_s": round(progress["elapsed_s"], 1)})
        for k, a in (accs or {}).items():
            for m in METRICS:
                row[f"{m}_{k}"] = Accuracy.pct(getattr(a, m), a.n)
        progress["history"].append(row)
        progress["position"], progress["epoch_partial"] = {"epoch": epoch + 1, "step": 0}, None
        print(f"epoch {epoch + 1}: lr {row['lr']:g} loss {row['loss']:.4f} (conf {row['loss_confidence']:.4f} "
              f"angle {row['loss_angle']:.4f} width {row['loss_width']:.5f}) | "
              f"{partial['train_s'] / n:.3f} s/step, train {partial['train_s']:.0f} s", flush=True)
        validated_here = accs is not None and bool(accs)
        if validated_here:
            record_validation(accs, val_s, epoch + 1.0, "epoch end")
        save_all()

    # the chunk ends: validate where the run stands (not after a signal: that stop is at once)
    pos = progress["position"]
    epoch_done = pos["epoch"] + pos["step"] / steps_per_epoch
    if split["tests"] and not validated_here and not stop.requested and chunk["steps"] > 0:
        accs, val_s = validate()
        progress["elapsed_s"] += val_s
        record_validation(accs, val_s, epoch_done, "chunk end")
    k = min(10, len(step_losses))
    chunk.update({"to": dict(pos), "stop": stop_reason, "wall_s": round(time.time() - t_start, 1),
                  "train_s": round(chunk["train_s"], 1),
                  "samples_per_s": round(chunk["steps"] * args.batch_size / chunk["train_s"], 3) if chunk["train_s"] else None,
                  "loss_first": sum(step_losses[:k]) / k if k else None,
                  "loss_last": sum(step_losses[-k:]) / k if k else None})
    progress["chunks"].append(chunk)
    save_all()
    print(f"chunk done ({stop_reason}): epoch {pos['epoch']} step {pos['step']} of {args.epochs} epochs, "
          f"{chunk['steps']} steps in {chunk['train_s']:.0f} s ({chunk['samples_per_s'] or 0:.2f} samples/s), "
          f"wall {chunk['wall_s']:.0f} s", flush=True)
    if pos["epoch"] >= args.epochs:
        if split["tests"]:
            print(f"done: {'last' if args.select == 'last' else 'best'} mean triangle accuracy "
                  f"{progress['best']:.2f}% ({split['kind']})")
        else:
            print(f"done: {split['kind']} (no test set; the per-split runs of the same recipe measure it)")


if __name__ == "__main__":
    main()
