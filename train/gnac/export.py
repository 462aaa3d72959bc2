"""Folded safetensors export of a GNAC model, and loading it back into PyTorch.

The file holds, for every unit of docs/model.md, exactly `{path}.weight` [out, in/groups, kh, kw]
and `{path}.bias` [out] (batch norm folded in; heads' `out` convs as they are), f16 or f32, and
the metadata `trigrasp.config` (GnacConfig JSON), `trigrasp.model_id`, `trigrasp.card` (JSON).

Loading puts the folded weights into the convs and makes every batch norm an exact identity plus
bias in eval mode (`weight = 1`, `bias = b`, `running_mean = 0`, `running_var = v` with
`float32(v + eps) == 1`), so the PyTorch model computes what the file says. For training from
such a file, `calibrate_batch_norm` then gives each batch norm the statistics of its conv output
so that train-mode batch norm starts out close to the folded function too.

CLI: `python -m gnac.export --checkpoint runs/<name>/best.pt --out ../weights/x.safetensors`.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

import numpy as np
import torch
from safetensors import safe_open
from safetensors.torch import save_file
from torch import nn

from .config import GnacConfig
from .model import ConvUnit, Gnac

DTYPES = {"f16": torch.float16, "f32": torch.float32}


def fold_unit(unit: ConvUnit) -> tuple[torch.Tensor, torch.Tensor]:
    """(weight, bias) of conv + eval-mode batch norm as one conv with bias (computed in f64)."""
    bn = unit.bn
    scale = bn.weight.double() / torch.sqrt(bn.running_var.double() + bn.eps)
    weight = unit.conv.weight.double() * scale.view(-1, 1, 1, 1)
    bias = bn.bias.double() - bn.running_mean.double() * scale
    return weight.float(), bias.float()


@torch.no_grad()
def folded_tensors(model: Gnac, dtype: torch.dtype = torch.float32) -> dict[str, torch.Tensor]:
    """Every `{path}.weight` / `{path}.bias` of the model, folded, in `dtype`."""
    tensors = {}
    for path, mod in model.units().items():
        if isinstance(mod, ConvUnit):
            w, b = fold_unit(mod)
        else:
            w, b = mod.weight.float(), mod.bias.float()
        tensors[f"{path}.weight"] = w.to("cpu", dtype).contiguous()
        tensors[f"{path}.bias"] = b.to("cpu", dtype).contiguous()
    return tensors


def metadata(cfg: GnacConfig, model_id: str, card: dict | None = None) -> dict[str, str]:
    return {"trigrasp.config": cfg.to_json(), "trigrasp.model_id": model_id,
            "trigrasp.card": json.dumps(card or {}, sort_keys=True)}


def atomic_write(path: Path, write) -> None:
    """Call `write(tmp_path)` for a temp file beside `path`, then rename it over `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; these files are shared artefacts
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save_tensors(tensors: dict[str, torch.Tensor], cfg: GnacConfig, path: Path, model_id: str,
                 card: dict | None = None) -> None:
    """Write already folded tensors (atomically)."""
    meta = metadata(cfg, model_id, card)
    atomic_write(path, lambda tmp: save_file(tensors, tmp, metadata=meta))


def export(model: Gnac, path: Path, model_id: str, dtype: str = "f16", card: dict | None = None) -> None:
    """Fold `model` and write it to `path` (atomically: temp file + rename)."""
    save_tensors(folded_tensors(model, DTYPES[dtype]), model.cfg, path, model_id, card)


def read_folded(path: Path) -> tuple[GnacConfig, dict[str, torch.Tensor], dict[str, str]]:
    """(config, tensors as stored, metadata) of an exported file."""
    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata() or {}
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    if "trigrasp.config" not in meta:
        raise KeyError(f"{path}: no trigrasp.config metadata")
    return GnacConfig.from_json(meta["trigrasp.config"]), tensors, meta


def identity_running_var(eps: float) -> float:
    """A float32 v with float32(v + eps) == 1 exactly, so eval batch norm divides by exactly 1."""
    v = np.float32(1.0 - eps)
    for _ in range(64):
        s = np.float32(v + np.float32(eps))
        if s == np.float32(1.0):
            return float(v)
        v = np.nextafter(v, np.float32(2.0) if s < 1 else np.float32(0.0))
    raise AssertionError(f"no exact identity variance for eps={eps}")


@torch.no_grad()
def load_folded_into(model: Gnac, tensors: dict[str, torch.Tensor]) -> None:
    """Put folded tensors into `model` (identity batch norms); exact name and shape checks."""
    units = model.units()
    expected = {f"{p}.{k}" for p in units for k in ("weight", "bias")}
    if set(tensors) != expected:
        raise KeyError(f"tensor names differ: missing {sorted(expected - set(tensors))[:8]}, "
                       f"unexpected {sorted(set(tensors) - expected)[:8]}")
    for path, mod in units.items():
        w, b = tensors[f"{path}.weight"].float(), tensors[f"{path}.bias"].float()
        conv = mod.conv if isinstance(mod, ConvUnit) else mod
        if conv.weight.shape != w.shape or b.shape != (conv.out_channels,):
            raise ValueError(f"{path}: file {tuple(w.shape)}/{tuple(b.shape)} vs model "
                             f"{tuple(conv.weight.shape)}")
        conv.weight.copy_(w)
        if isinstance(mod, ConvUnit):
            bn = mod.bn
            bn.weight.fill_(1.0)
            bn.bias.copy_(b)
            bn.running_mean.zero_()
            bn.running_var.fill_(identity_running_var(bn.eps))
        else:
            conv.bias.copy_(b)


def load_folded(path: Path) -> tuple[Gnac, dict[str, str]]:
    """An exported file -> (eval-mode Gnac computing exactly the file's network, metadata)."""
    cfg, tensors, meta = read_folded(path)
    model = Gnac(cfg)
    load_folded_into(model, tensors)
    return model.eval(), meta


@torch.no_grad()
def calibrate_batch_norm(model: Gnac, batches) -> None:
    """For training from folded weights: measure each unit's conv output mean and std over
    `batches` (inputs [N,3,H,W]) with the folded function, then set `bn.weight = sqrt(var + eps)`,
    `bn.bias = b + mean`, running stats = (mean, var), so that batch norm in train mode (which
    normalises by batch statistics) and in eval mode both start out reproducing the folded network."""
    units = {p: m for p, m in model.units().items() if isinstance(m, ConvUnit)}
    sums: dict[str, list] = {p: [0.0, 0.0, 0] for p in units}

    def hook(path):
        def fn(_mod, _inp, out):
            o = out.double().transpose(0, 1).reshape(out.shape[1], -1)
            s = sums[path]
            s[0] += o.sum(1)
            s[1] += (o * o).sum(1)
            s[2] += o.shape[1]
        return fn

    handles = [m.conv.register_forward_hook(hook(p)) for p, m in units.items()]
    was_training = model.training
    model.eval()
    try:
        for x in batches:
            model(x)
    finally:
        for h in handles:
            h.remove()
    for path, unit in units.items():
        s1, s2, n = sums[path]
        if n == 0:
            raise RuntimeError(f"calibration never reached {path}")
        mean = s1 / n
        var = (s2 / n - mean * mean).clamp_min(0.0)
        bn = unit.bn
        bn.bias.add_(mean.float())  # bias held b (folded); now b + mean
        bn.weight.copy_((var + bn.eps).sqrt().float())
        bn.running_mean.copy_(mean.float())
        bn.running_var.copy_(var.float())
    model.train(was_training)


def main() -> None:
    ap = argparse.ArgumentParser(description="Export a training checkpoint as folded safetensors.")
    ap.add_argument("--checkpoint", type=Path, required=True, help="runs/<name>/best.pt or last.pt")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--dtype", choices=sorted(DTYPES), default="f16")
    ap.add_argument("--model-id", default=None, help="default: the checkpoint's model id")
    args = ap.parse_args()
    ckpt = torch.load(args.checkpoint, map_location="cpu", weights_only=False)
    model = Gnac(GnacConfig.from_json(ckpt["config"]))
    model.load_state_dict(ckpt["model"])
    export(model.eval(), args.out, args.model_id or ckpt["model_id"], args.dtype, ckpt.get("card"))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
