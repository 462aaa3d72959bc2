"""Network maps -> the top-1 grasp of each image.

1. confidence = softmax(confidence_logits)[1], smoothed by a Gaussian (sigma `blur_sigma` px,
   replicate padding; 0 disables it); the grasp point is its argmax pixel (x = column, y = row).
2. angle: argmax bin j of the angle scores (sigmoid of the logits) at that pixel, refined by a
   parabola through the scores of bins j-1, j, j+1 (circular), offset clamped to [-0.5, 0.5] bin:
   theta = (j + offset) * 2pi/k. The same rule as the Rust decoder (src/grasp/decode.rs), so the
   two evaluators agree.
3. width: width map at that pixel times `width_scale` (network-input pixels).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from .geometry import TWO_PI

DEFAULT_BLUR_SIGMA = 2.0


@dataclass
class Grasp:
    """A predicted grasp in network-input pixels (theta in [0, 2*pi))."""

    x: float
    y: float
    theta: float
    width: float
    confidence: float


def gaussian_blur(img: torch.Tensor, sigma: float) -> torch.Tensor:
    """Separable Gaussian blur of [N, 1, H, W] (radius ceil(3 sigma), replicate padding)."""
    if sigma <= 0:
        return img
    r = int(math.ceil(3 * sigma))
    t = torch.arange(-r, r + 1, dtype=img.dtype)
    k = torch.exp(-0.5 * (t / sigma) ** 2)
    k = k / k.sum()
    img = F.conv2d(F.pad(img, (r, r, 0, 0), mode="replicate"), k.view(1, 1, 1, -1))
    return F.conv2d(F.pad(img, (0, 0, r, r), mode="replicate"), k.view(1, 1, -1, 1))


def refine_bin(scores: torch.Tensor) -> torch.Tensor:
    """[N, k] angle scores -> [N] continuous bin position (argmax + parabolic offset)."""
    k = scores.shape[1]
    j = scores.argmax(dim=1)
    rows = torch.arange(len(j))
    sm, s0, sp = scores[rows, (j - 1) % k], scores[rows, j], scores[rows, (j + 1) % k]
    denom = sm - 2 * s0 + sp
    offset = torch.where(denom < 0, 0.5 * (sm - sp) / denom.clamp(max=-1e-12), torch.zeros_like(s0))
    return j.to(scores.dtype) + offset.clamp(-0.5, 0.5)


@torch.no_grad()
def decode_top1(conf_logits: torch.Tensor, angle_logits: torch.Tensor, width: torch.Tensor,
                width_scale: float, blur_sigma: float = DEFAULT_BLUR_SIGMA) -> list[Grasp]:
    """Batched maps ([N,2,H,W], [N,k,H,W], [N,1,H,W]) -> one Grasp per image."""
    conf_logits, angle_logits, width = conf_logits.float(), angle_logits.float(), width.float()
    n, k, h, w = angle_logits.shape
    q = gaussian_blur(conf_logits.softmax(dim=1)[:, 1:2], blur_sigma)[:, 0]
    flat = q.reshape(n, -1)
    idx = flat.argmax(dim=1)  # the first maximum in row-major order
    conf = flat.gather(1, idx[:, None])[:, 0]
    ys, xs = idx // w, idx % w
    rows = torch.arange(n)
    pos = refine_bin(angle_logits[rows, :, ys, xs].sigmoid())
    thetas = (pos * (TWO_PI / k)) % TWO_PI
    widths = width[rows, 0, ys, xs] * width_scale
    return [Grasp(float(xs[i]), float(ys[i]), float(thetas[i]), float(widths[i]), float(conf[i]))
            for i in range(n)]
