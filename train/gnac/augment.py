"""Geometric augmentation: one similarity transform per sample, applied to image and labels alike.

A transform maps image pixels to network-input pixels, `x_out = L (x_in - c_in) + c_out + shift`,
with `L = scale * R(alpha) * F`: R rotates counter-clockwise as seen on screen, F is an optional
horizontal mirror. Rectangles follow through their direction vectors, so a rotation by alpha adds
alpha to theta and a mirror maps theta to pi - theta, with no special cases.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from .geometry import angle_of, direction


@dataclass(frozen=True)
class Similarity:
    """`x_out = lin @ (x_in - centre_in) + centre_out`."""

    lin: np.ndarray  # [2, 2]
    centre_in: np.ndarray  # [2]
    centre_out: np.ndarray  # [2]

    @staticmethod
    def make(centre_in, out_size: int, scale: float, alpha: float = 0.0, mirror: bool = False,
             shift=(0.0, 0.0)) -> "Similarity":
        c, s = math.cos(alpha), math.sin(alpha)
        rot = np.array([[c, s], [-s, c]])  # on-screen CCW by alpha in image coordinates (y down)
        flip = np.diag([-1.0, 1.0]) if mirror else np.eye(2)
        centre_out = np.full(2, (out_size - 1) / 2.0) + np.asarray(shift, dtype=np.float64)
        return Similarity(scale * rot @ flip, np.asarray(centre_in, dtype=np.float64), centre_out)

    def points(self, p: np.ndarray) -> np.ndarray:
        return (np.asarray(p) - self.centre_in) @ self.lin.T + self.centre_out

    def rects(self, rects: np.ndarray) -> np.ndarray:
        """Transform [M, 5] rectangles (cx, cy, theta, opening, jaw)."""
        out = np.array(rects, dtype=np.float64).reshape(-1, 5).copy()
        if len(out) == 0:
            return out
        out[:, :2] = self.points(out[:, :2])
        for r in out:
            u = self.lin @ direction(r[2])
            r[2] = angle_of(u)
            r[3:5] *= float(np.hypot(*u))
        return out

    def warp(self, image: np.ndarray, out_size: int) -> torch.Tensor:
        """Resample an H x W x 3 uint8 image -> float tensor [3, S, S] in 0..255 (bilinear,
        edge-replicated borders, as the crops224 preprocessing padded)."""
        h, w = image.shape[:2]
        inv = np.linalg.inv(self.lin)
        ys, xs = np.mgrid[0:out_size, 0:out_size].astype(np.float64)
        pts = np.stack([xs - self.centre_out[0], ys - self.centre_out[1]], axis=-1) @ inv.T + self.centre_in
        grid = np.stack([2 * pts[..., 0] / (w - 1) - 1, 2 * pts[..., 1] / (h - 1) - 1], axis=-1)
        src = torch.from_numpy(image).permute(2, 0, 1)[None].float()
        out = F.grid_sample(src, torch.from_numpy(grid)[None].float(), mode="bilinear",
                            padding_mode="border", align_corners=True)
        return out[0]


@dataclass(frozen=True)
class AugmentParams:
    """Ranges of the random augmentation (network-input pixels for shifts)."""

    scale: tuple[float, float] = (0.85, 1.15)
    log_scale: bool = False  # draw the scale log-uniformly (even odds of zooming in and out)
    crop_shift: float = 20.0  # crops are already shifted by up to 35 px; a little more
    raw_shift: float = 35.0  # 50 raw px, as the crops224 preprocessing did
    mirror: bool = True
    brightness: float = 0.15
    contrast: float = 0.15


def random_similarity(centre_in, base_scale: float, is_raw: bool, out_size: int,
                      p: AugmentParams, rng: np.random.Generator) -> Similarity:
    """Random rotation (any angle), scale, shift and mirror for one sample."""
    shift_max = p.raw_shift if is_raw else p.crop_shift
    return Similarity.make(
        centre_in, out_size,
        scale=base_scale * draw_scale(p, rng),
        alpha=rng.uniform(0.0, 2.0 * math.pi),
        mirror=bool(p.mirror and rng.random() < 0.5),
        shift=rng.uniform(-shift_max, shift_max, size=2),
    )


def draw_scale(p: AugmentParams, rng: np.random.Generator) -> float:
    """One random scale factor from `p.scale`, uniform or log-uniform."""
    lo, hi = p.scale
    if p.log_scale:
        return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
    return float(rng.uniform(lo, hi))


def jitter_colour(img: torch.Tensor, p: AugmentParams, rng: np.random.Generator) -> torch.Tensor:
    """Random brightness and contrast on a [3, S, S] 0..255 image."""
    b = 1.0 + rng.uniform(-p.brightness, p.brightness)
    c = 1.0 + rng.uniform(-p.contrast, p.contrast)
    mean = img.mean()
    return ((img - mean) * c + mean * b).clamp(0.0, 255.0)
