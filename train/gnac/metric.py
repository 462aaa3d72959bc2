"""The paper's grasp metric (SPEC section 3) and the rectangle metric, for one top-1 grasp.

- triangle: correct when, against at least one ground-truth rectangle, for one of its two
  orientations phi in {theta, theta + pi}: the angle difference on the circle is < 30 degrees and
  the IoU of the predicted triangle and the ground-truth triangle (x, y = centre, w = opening,
  theta = phi) is > 0.25; both triangles use the same base d (config `base`, base-fixed).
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


def triangle_correct(g: Grasp, gt_rects: np.ndarray, base: float) -> bool:
    pred = triangle(g.x, g.y, g.theta, g.width, base)
    for cx, cy, theta, opening, _jaw in gt_rects:
        for phi in (theta, theta + math.pi):
            if angle_diff(g.theta, phi) < MAX_ANGLE and \
                    iou(pred, triangle(cx, cy, phi, opening, base)) > MIN_IOU:
                return True
    return False


def rectangle_correct(g: Grasp, gt_rects: np.ndarray) -> bool:
    pred = rectangle(g.x, g.y, g.theta, g.width, g.width / 2.0)
    for cx, cy, theta, opening, jaw in gt_rects:
        if angle_diff(g.theta, theta, math.pi) < MAX_ANGLE and \
                iou(pred, rectangle(cx, cy, theta, opening, jaw)) > MIN_IOU:
            return True
    return False
