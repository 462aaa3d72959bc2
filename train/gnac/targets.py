"""Training maps from grasp rectangles, at the network input size.

- confidence: 1 inside the graspable region of any positive rectangle, else 0. The region is the
  rectangle's centre part (GG-CNN style): `shrink` (1/3) of the opening along the jaw-travel
  direction and the full jaw-plate length across it (at least 1 px half-extent each way).
- angle: multi-label over k bins (bin j centred on j * 2*pi / k): theta and theta + pi each give
  weight to their two nearest bins by linear interpolation (weights 1 - f and f); overlapping
  rectangles combine by maximum.
- width: opening / width_scale, averaged over the rectangles covering the pixel (0 elsewhere).
"""

from __future__ import annotations

import math

import numpy as np

from .geometry import TWO_PI

SHRINK = 1.0 / 3.0


def angle_bin_weights(theta: float, bins: int) -> list[tuple[int, float]]:
    """The two bins nearest to theta (mod 2*pi) with linear-interpolation weights."""
    pos = (theta % TWO_PI) / (TWO_PI / bins)
    j0 = int(math.floor(pos))
    f = pos - j0
    return [(j0 % bins, 1.0 - f), ((j0 + 1) % bins, f)]


def grasp_maps(rects: np.ndarray, size: int, bins: int, width_scale: float,
               shrink: float = SHRINK) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(confidence [S,S] int64, angle [k,S,S] float32, width [S,S] float32) for [M,5] rects."""
    conf = np.zeros((size, size), dtype=bool)
    angle = np.zeros((bins, size, size), dtype=np.float32)
    width_sum = np.zeros((size, size), dtype=np.float32)
    count = np.zeros((size, size), dtype=np.float32)
    for cx, cy, theta, opening, jaw in np.asarray(rects, dtype=np.float64).reshape(-1, 5):
        ha = max(0.5 * shrink * opening, 1.0)  # half extent along the jaw travel
        hb = max(0.5 * jaw, 1.0)  # half extent along the jaw plate
        ux, uy = math.cos(theta), -math.sin(theta)
        r = math.hypot(ha, hb)
        x0, x1 = max(int(math.floor(cx - r)), 0), min(int(math.ceil(cx + r)), size - 1)
        y0, y1 = max(int(math.floor(cy - r)), 0), min(int(math.ceil(cy + r)), size - 1)
        if x0 > x1 or y0 > y1:
            continue
        ys, xs = np.mgrid[y0:y1 + 1, x0:x1 + 1]
        dx, dy = xs - cx, ys - cy
        inside = (np.abs(dx * ux + dy * uy) <= ha) & (np.abs(-dx * uy + dy * ux) <= hb)
        if not inside.any():
            continue
        win = (slice(y0, y1 + 1), slice(x0, x1 + 1))
        conf[win] |= inside
        width_sum[win] += inside * np.float32(opening / width_scale)
        count[win] += inside
        for t in (theta, theta + math.pi):
            for j, wgt in angle_bin_weights(t, bins):
                if wgt > 0:
                    a = angle[j][win]
                    np.maximum(a, inside * np.float32(wgt), out=a)
    width = np.divide(width_sum, count, out=np.zeros_like(width_sum), where=count > 0)
    return conf.astype(np.int64), angle, width
