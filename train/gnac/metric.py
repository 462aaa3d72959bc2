"""The paper's grasp metric (SPEC section 3) and the rectangle metric, for one top-1 grasp.

- triangle: correct when, against at least one ground-truth rectangle, for one of its two
  orientations phi in {theta, theta + pi}: the angle difference on the circle is < 30 degrees and
  the IoU of the predicted triangle and the ground-truth triangle (x, y = centre, w = opening,
  theta = phi) is > 0.25; both triangles use the same base d (config `base`, base-fixed).
- triangle strict: the same, except that the base d of both triangles compared with a ground-truth
  rectangle is that rectangle's own jaw size (its edge p2->p3, the `jaw` column): the paper does not
  state d, and a wide base makes the triangle IoU forgiving across the jaw (SPEC section 3).
- rectangle: the usual Cornell metric: angle difference mod pi < 30 degrees and IoU > 0.25 of the
  predicted rectangle (opening w, jaw w/2, the GG-CNN convention) and the ground-truth rectangle.
"""

from __future__ import annotations

import math

import numpy as np

from .decode import Grasp
from .geometry import angle_diff, iou, rectangle, triangle

MAX_ANGLE = math.radians(30.0)
MIN_IOU = 0.25


def triangle_correct(g: Grasp, gt_rects: np.ndarray, base: float | None) -> bool:
    """The triangle metric with base d = `base` for every triangle, or, with `base=None`, the
    strict rule: each ground-truth rectangle's own jaw size for both triangles compared with it."""
    for cx, cy, theta, opening, jaw in gt_rects:
        d = jaw if base is None else base
        pred = triangle(g.x, g.y, g.theta, g.width, d)
        for phi in (theta, theta + math.pi):
            if angle_diff(g.theta, phi) < MAX_ANGLE and \
                    iou(pred, triangle(cx, cy, phi, opening, d)) > MIN_IOU:
                return True
    return False


def triangle_strict_correct(g: Grasp, gt_rects: np.ndarray) -> bool:
    """The strict triangle metric: base d = each ground-truth rectangle's jaw size (edge p2->p3)."""
    return triangle_correct(g, gt_rects, None)


def rectangle_correct(g: Grasp, gt_rects: np.ndarray) -> bool:
    pred = rectangle(g.x, g.y, g.theta, g.width, g.width / 2.0)
    for cx, cy, theta, opening, jaw in gt_rects:
        if angle_diff(g.theta, theta, math.pi) < MAX_ANGLE and \
                iou(pred, rectangle(cx, cy, theta, opening, jaw)) > MIN_IOU:
            return True
    return False
