"""Rust parity goldens: `tests/golden/<case>/{weights,input,outputs}.safetensors`.

    cd train && python -m gnac.golden            # all cases, seed 1234

For each case: a randomly initialised GNAC whose batch norms get non-trivial statistics (running
mean / variance measured on random inputs, then perturbed, and random affine parameters) is
folded and stored in f16 (`weights.safetensors`, with the usual `trigrasp.*` metadata); the
golden outputs are computed in f32, eval mode, from exactly those f16 weights upcast to f32, so
a correct Rust graph matches up to f32 summation order. `input.safetensors` holds `input`
[1, 3, S, S] (already normalised); `outputs.safetensors` holds `confidence`, `angle`, `width` (f32).
Widths are reduced (they are configuration) to keep every file small.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from safetensors.torch import save_file

from .config import BackboneConfig, GnacConfig
from .data import REPO_ROOT
from .export import atomic_write, folded_tensors, load_folded, load_folded_into, save_tensors
from .model import ConvUnit, Gnac

GOLDEN_DIR = REPO_ROOT / "tests" / "golden"
DEFAULT_SEED = 1234

_SMALL = dict(aspp_channels=32, low_level_channels=16, head_channels=(16, 8))
CASES: dict[str, GnacConfig] = {
    # the default architecture (mobilenet_v2, output stride 16, rates [1,2,4,6]), narrow ASPP/heads
    "mbv2_aspp1246": GnacConfig(input_size=96, **_SMALL),
    # no ASPP: aspp.project only
    "mbv2_noaspp": GnacConfig(input_size=64, aspp_rates=(), **_SMALL),
    # plain backbone, output stride 8 (dilated group4.1), wide rates, align_corners = true
    "plain_aspp161218": GnacConfig(backbone=BackboneConfig("plain", channels=(16, 24, 32, 48)),
                                   output_stride=8, aspp_rates=(1, 6, 12, 18), input_size=128,
                                   align_corners=True, **_SMALL),
}
# Not written by default: ResNet widths are fixed by docs/model.md (64 * 2^(L-1), expansion 4),
# so even layers [1,1,1,1] hold 9.9 M weights (about 20 MB in f16), too big to commit. Write it
# on demand (`--case resnet_tiny_aspp1369 --out /tmp/golden`) for a local parity check.
OPTIONAL_CASES: dict[str, GnacConfig] = {
    "resnet_tiny_aspp1369": GnacConfig(backbone=BackboneConfig("resnet", layers=(1, 1, 1, 1)),
                                       aspp_rates=(1, 3, 6, 9), input_size=64, **_SMALL),
}


@torch.no_grad()
def randomise_batch_norm(model: Gnac, size: int, gen: torch.Generator) -> None:
    """Give every batch norm plausible but non-trivial parameters: affine weight in [0.5, 1.5],
    bias ~ N(0, 0.2); running stats measured on random inputs (so activations stay O(1)), then
    the variance scaled by [0.5, 2] and the mean shifted by N(0, 0.2) standard deviations."""
    bns = [m.bn for m in model.modules() if isinstance(m, ConvUnit)]
    for bn in bns:
        bn.weight.copy_(torch.rand(bn.num_features, generator=gen) + 0.5)
        bn.bias.copy_(torch.randn(bn.num_features, generator=gen) * 0.2)
        bn.reset_running_stats()
        bn.momentum = None  # cumulative average over the calibration batches
    model.train()
    for _ in range(4):
        model(torch.randn(4, 3, size, size, generator=gen))
    for bn in bns:
        std = bn.running_var.sqrt()
        bn.running_mean.add_(torch.randn(bn.num_features, generator=gen) * 0.2 * std)
        bn.running_var.mul_(torch.rand(bn.num_features, generator=gen) * 1.5 + 0.5)
        bn.momentum = 0.1
    model.eval()


def make_case(name: str, cfg: GnacConfig, seed: int, out_dir: Path) -> dict[str, float]:
    """Write one golden case; returns a few facts for the README / log."""
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    model = Gnac(cfg)
    for mod in model.units().values():  # head outputs get a random bias too
        if not isinstance(mod, ConvUnit):
            mod.bias.data.normal_(0.0, 0.1, generator=gen)
    randomise_batch_norm(model, cfg.input_size, gen)

    tensors = folded_tensors(model, torch.float16)
    reference = Gnac(cfg)
    load_folded_into(reference, tensors)  # the f16 weights, upcast to f32
    reference.eval()
    x = torch.randn(1, 3, cfg.input_size, cfg.input_size, generator=gen)
    with torch.no_grad():
        conf, angle, width = reference(x)

    case_dir = out_dir / name
    card = {"golden": True, "seed": seed, "case": name, "made_by": "train/gnac/golden.py"}
    save_tensors(tensors, cfg, case_dir / "weights.safetensors", f"golden-{name}", card)
    atomic_write(case_dir / "input.safetensors",
                 lambda tmp: save_file({"input": x.contiguous()}, tmp))
    outputs = {"confidence": conf.contiguous(), "angle": angle.contiguous(), "width": width.contiguous()}
    atomic_write(case_dir / "outputs.safetensors", lambda tmp: save_file(outputs, tmp))

    # Self-check: the written file, loaded back, reproduces the outputs exactly.
    again, _ = load_folded(case_dir / "weights.safetensors")
    with torch.no_grad():
        for a, b in zip(again(x), (conf, angle, width)):
            assert torch.equal(a, b), f"{name}: reload mismatch"
    sizes = {f.name: f.stat().st_size for f in sorted(case_dir.glob("*.safetensors"))}
    return {"tensors": len(tensors), "params": sum(t.numel() for t in tensors.values()),
            "conf_std": float(conf.std()), "angle_std": float(angle.std()),
            "width_std": float(width.std()), **sizes}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=GOLDEN_DIR)
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED)
    ap.add_argument("--case", action="append", choices=sorted(CASES | OPTIONAL_CASES),
                    help="only these cases (default: every committed case)")
    args = ap.parse_args()
    torch.set_num_threads(2)
    for name in args.case or CASES:
        facts = make_case(name, (CASES | OPTIONAL_CASES)[name], args.seed, args.out)
        print(f"{name}: {json.dumps(facts)}")


if __name__ == "__main__":
    main()
