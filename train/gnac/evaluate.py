"""Accuracy of a model on the crops224 images of a split's test ids (both `_1` and `_2` crops).

    python -m gnac.evaluate --weights ../weights/gnac-mbv2.safetensors --split iw

prints a line naming the rule of each metric, the totals, and ends with the three lines
`triangle: P% (k/n)` (base d = the model's configured base, or `--base D`), `triangle strict: P% (k/n)`
(base d = each ground-truth rectangle's jaw size) and `rectangle: P% (k/n)`.
Crops without any labelled rectangle (a few label files are empty) have no ground truth to be
right against and are left out of n (their count is printed).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch

from .config import GnacConfig
from .data import Sample, load_crops, resolve_data_root
from .dataset import network_view, normalize
from .decode import DEFAULT_BLUR_SIGMA, decode_top1
from .export import load_folded
from .metric import rectangle_correct, triangle_correct, triangle_strict_correct
from .splits import SPLITS_DIR, read_split


@dataclass
class Accuracy:
    triangle: int = 0  # base d = the configured base (or the evaluation's override)
    triangle_strict: int = 0  # base d = each ground-truth rectangle's jaw size
    rectangle: int = 0
    n: int = 0
    skipped: int = 0  # images without ground truth
    # (image id, name, triangle ok, triangle strict ok, rectangle ok, grasp)
    per_image: list = field(default_factory=list)

    @staticmethod
    def pct(k: int, n: int) -> float:
        return 100.0 * k / n if n else 0.0

    def restricted(self, image_ids: set[str]) -> "Accuracy":
        """The same results counted over the images of `image_ids` only (one evaluation of the
        union of several test sets gives each set's accuracy)."""
        out = Accuracy()
        for entry in self.per_image:
            if entry[0] in image_ids:
                out.triangle += entry[2]
                out.triangle_strict += entry[3]
                out.rectangle += entry[4]
                out.n += 1
                out.per_image.append(entry)
        return out

    def lines(self) -> list[str]:
        """`triangle: P% (k/n)`, `triangle strict: ...`, `rectangle: ...` (the format the Rust
        evaluator is to print too)."""
        return [f"{name}: {self.pct(k, self.n):.2f}% ({k}/{self.n})"
                for name, k in (("triangle", self.triangle), ("triangle strict", self.triangle_strict),
                                ("rectangle", self.rectangle))]


@torch.no_grad()
def evaluate_model(model: torch.nn.Module, samples: list[Sample], cfg: GnacConfig, batch_size: int = 16,
                   blur_sigma: float = DEFAULT_BLUR_SIGMA, autocast_bf16: bool = False,
                   channels_last: bool = False, base: float | None = None,
                   device: str | torch.device = "cpu") -> Accuracy:
    """Top-1 accuracy of `model` (eval mode) on `samples`, in network-input pixels. `base`: the
    base d of the (non-strict) triangle metric, default the model's configured `cfg.base`."""
    base = cfg.base if base is None else base
    was_training = model.training
    model.eval()
    acc = Accuracy()
    views = [(s, *network_view(s, cfg)) for s in samples]
    acc.skipped = sum(len(r) == 0 for _, _, r in views)
    views = [v for v in views if len(v[2])]
    try:
        for i in range(0, len(views), batch_size):
            chunk = views[i:i + batch_size]
            x = torch.stack([normalize(img, cfg) for _, img, _ in chunk])
            x = x.to(device)
            if channels_last:
                x = x.contiguous(memory_format=torch.channels_last)
            with torch.autocast(torch.device(device).type, dtype=torch.bfloat16, enabled=autocast_bf16):
                conf, angle, width = (o.cpu() for o in model(x))
            for (s, _, rects), g in zip(chunk, decode_top1(conf, angle, width, cfg.width_scale, blur_sigma)):
                tri, strict = triangle_correct(g, rects, base), triangle_strict_correct(g, rects)
                rect = rectangle_correct(g, rects)
                acc.triangle += tri
                acc.triangle_strict += strict
                acc.rectangle += rect
                acc.n += 1
                acc.per_image.append((s.image_id, s.name, tri, strict, rect, g))
    finally:
        model.train(was_training)
    return acc


def test_samples(data_root: Path, split: dict) -> list[Sample]:
    """The crops224 crops of the split's test ids."""
    return load_crops(data_root, set(split["test"]))


def metrics_line(base: float, configured: float) -> str:
    """The line naming the rule of each of the three metrics (printed before them): `base` is the
    triangle metric's base d, `configured` the model's."""
    origin = ("the model's configured base" if base == configured
              else f"--base, overriding the model's configured base {configured:g}")
    return (f"metrics: triangle = base d {base:g} px at the network input ({origin}); "
            "triangle strict = base d = each ground-truth rectangle's jaw size; "
            "rectangle = parallel-jaw IoU > 0.25 and axis within 30 deg mod pi")


def main() -> None:
    ap = argparse.ArgumentParser(description="Evaluate exported GNAC weights (paper metric).")
    ap.add_argument("--weights", type=Path, required=True, help="exported .safetensors")
    ap.add_argument("--split", default="iw", help="iw, ow, or a split .json file")
    ap.add_argument("--splits-dir", type=Path, default=SPLITS_DIR)
    ap.add_argument("--data", default=None, help="Cornell folder (default ../shared/data/cornell from the repo root)")
    ap.add_argument("--blur", type=float, default=DEFAULT_BLUR_SIGMA, help="Gaussian sigma on confidence (px)")
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--base", type=float, default=None,
                    help="base d (network-input px) of the triangle metric (default: the model's configured base); "
                         "the strict triangle metric always takes each ground-truth rectangle's jaw size")
    ap.add_argument("--verbose", action="store_true", help="print every image's grasp")
    ap.add_argument("--limit", type=int, default=None,
                    help="only the first N test crops (file-name order, as `trigrasp eval --limit`)")
    args = ap.parse_args()
    if args.base is not None and not args.base > 0:
        ap.error("--base must be positive")
    torch.set_num_threads(args.threads)
    model, meta = load_folded(args.weights)
    cfg = model.cfg
    base = cfg.base if args.base is None else args.base
    split = read_split(args.split, args.splits_dir)
    samples = test_samples(resolve_data_root(args.data), split)[: args.limit]
    t0 = time.time()
    acc = evaluate_model(model, samples, cfg, args.batch_size, args.blur, base=base)
    if args.verbose:
        ok = lambda b: "ok" if b else "miss"  # noqa: E731
        for _, name, tri, strict, rect, g in acc.per_image:
            print(f"{name}: x={g.x:.0f} y={g.y:.0f} theta={g.theta * 57.29578:.1f}deg w={g.width:.1f} "
                  f"conf={g.confidence:.3f} triangle={ok(tri)} triangle_strict={ok(strict)} rectangle={ok(rect)}")
    print(f"model {meta.get('trigrasp.model_id', '?')}, split {split['kind']} (seed {split['seed']}): "
          f"{acc.n} crops of {len(split['test'])} test ids, {acc.skipped} without labels skipped, "
          f"{time.time() - t0:.1f} s")
    print(metrics_line(base, cfg.base))
    for line in acc.lines():
        print(line)


if __name__ == "__main__":
    main()
