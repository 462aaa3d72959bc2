"""Grasp geometry: Cornell rectangles, three-finger triangles (SPEC section 1), polygon IoU.

Image coordinates: x right, y down, pixel centres at integer coordinates. Angles are
counter-clockwise as seen on screen: a direction theta is the image vector (cos theta, -sin theta).

A rectangle is `(cx, cy, theta, opening, jaw)`: centre, direction of the jaw travel (edge
p1->p2 of a Cornell label, defined mod pi), length of that edge (the opening) and of the jaw
plate (edge p2->p3). A triangle grasp is `(x, y, theta, w, d)` with theta in [0, 2*pi).
"""

from __future__ import annotations

import math

import numpy as np

TWO_PI = 2.0 * math.pi


def direction(theta: float) -> np.ndarray:
    """u = (cos theta, -sin theta): the on-screen direction theta in image coordinates."""
    return np.array([math.cos(theta), -math.sin(theta)])


def normal(theta: float) -> np.ndarray:
    """n = (sin theta, cos theta), perpendicular to `direction(theta)`."""
    return np.array([math.sin(theta), math.cos(theta)])


def angle_of(vec) -> float:
    """On-screen angle (in [-pi, pi]) of an image-coordinate vector (dx, dy)."""
    return math.atan2(-vec[1], vec[0])


def triangle(x: float, y: float, theta: float, w: float, d: float) -> np.ndarray:
    """[apex, finger+, finger-] of the base-fixed triangle of SPEC section 1, shape [3, 2]."""
    c, u, n = np.array([x, y]), direction(theta), normal(theta)
    m = c + 0.5 * w * u
    return np.stack([c - 0.5 * w * u, m + 0.5 * d * n, m - 0.5 * d * n])


def rectangle(cx: float, cy: float, theta: float, opening: float, jaw: float) -> np.ndarray:
    """The four corners of a grasp rectangle, shape [4, 2] (in order around the rectangle)."""
    c, u, n = np.array([cx, cy]), 0.5 * opening * direction(theta), 0.5 * jaw * normal(theta)
    return np.stack([c - u - n, c + u - n, c + u + n, c - u + n])


def rect_from_corners(p: np.ndarray) -> tuple[float, float, float, float, float]:
    """A Cornell 4-corner rectangle (p1..p4, [4, 2]) -> (cx, cy, theta, opening, jaw)."""
    p = np.asarray(p, dtype=np.float64)
    edge = p[1] - p[0]
    c = p.mean(axis=0)
    return (float(c[0]), float(c[1]), angle_of(edge), float(np.hypot(*edge)),
            float(np.hypot(*(p[2] - p[1]))))


def polygon_area(poly: np.ndarray) -> float:
    """Signed shoelace area (positive for counter-clockwise in a y-up frame)."""
    if len(poly) < 3:
        return 0.0
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _ccw(poly: np.ndarray) -> np.ndarray:
    return poly if polygon_area(poly) >= 0 else poly[::-1]


def clip_convex(subject: np.ndarray, clip: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman: the part of convex polygon `subject` inside convex polygon `clip`."""
    subject, clip = _ccw(np.asarray(subject, float)), _ccw(np.asarray(clip, float))
    out = list(subject)
    for i in range(len(clip)):
        a, b = clip[i], clip[(i + 1) % len(clip)]
        edge = b - a
        inside = lambda p: edge[0] * (p[1] - a[1]) - edge[1] * (p[0] - a[0]) >= 0  # noqa: E731
        pts, out = out, []
        for j in range(len(pts)):
            p, q = pts[j], pts[(j + 1) % len(pts)]
            pin, qin = inside(p), inside(q)
            if pin:
                out.append(p)
            if pin != qin:
                r = q - p
                denom = edge[0] * r[1] - edge[1] * r[0]
                t = (edge[1] * (p[0] - a[0]) - edge[0] * (p[1] - a[1])) / denom
                out.append(p + t * r)
        if not out:
            return np.zeros((0, 2))
    return np.array(out)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two convex polygons (areas)."""
    inter = abs(polygon_area(clip_convex(a, b)))
    union = abs(polygon_area(a)) + abs(polygon_area(b)) - inter
    return inter / union if union > 0 else 0.0


def angle_diff(a: float, b: float, period: float = TWO_PI) -> float:
    """Smallest absolute difference of two angles modulo `period`, in [0, period/2]."""
    d = (a - b) % period
    return min(d, period - d)
