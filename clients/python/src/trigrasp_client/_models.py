"""Typed answers of ``POST /v1/grasps``, parsed tolerantly.

Every object keeps the JSON it was made from in ``raw``: fields a later server adds (a ``spatial``
object per grasp with 3D information, say) are never lost and never break parsing. Fields the
service documents as always present are required; a missing one raises ``ValueError``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, List, Mapping, Optional, Tuple

Point = Tuple[float, float]

_TIMING_KEYS = ("decode", "preprocess", "inference", "postprocess", "total")


def _number(obj: Mapping[str, Any], key: str, where: str) -> float:
    if key not in obj:
        raise ValueError(f"{where}: missing field {key!r}")
    value = obj[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{where}: field {key!r} is not a number: {value!r}")
    return float(value)


def _point(value: Any, where: str) -> Point:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise ValueError(f"{where}: not an [x, y] point: {value!r}")
    return (float(value[0]), float(value[1]))


def _mapping(value: Any, where: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ValueError(f"{where}: not a JSON object: {value!r}")
    return value


@dataclass
class Grasp:
    """One triangle grasp, in the pixels of the image sent (x right, y down).

    ``theta`` (radians in [0, 2 pi)) is the direction from the apex (the single finger) towards
    the base, counter-clockwise on screen from +x; ``w`` the opening (apex to base line), ``d``
    the base (between the two base fingers). ``spatial`` is whatever the server returns under
    that key (3D information, where the server computes it), else ``None``.
    """

    x: float
    y: float
    theta: float
    theta_deg: float
    w: float
    d: float
    confidence: float
    apex: Point
    fingers: Tuple[Point, Point]
    spatial: Optional[Dict[str, Any]] = None
    raw: Dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def from_json(cls, obj: Mapping[str, Any]) -> "Grasp":
        where = "grasp"
        obj = _mapping(obj, where)
        fingers = obj.get("fingers")
        if not isinstance(fingers, (list, tuple)) or len(fingers) != 2:
            raise ValueError(f"{where}: 'fingers' is not two [x, y] points: {fingers!r}")
        if "apex" not in obj:
            raise ValueError(f"{where}: missing field 'apex'")
        return cls(
            x=_number(obj, "x", where),
            y=_number(obj, "y", where),
            theta=_number(obj, "theta", where),
            theta_deg=_number(obj, "theta_deg", where),
            w=_number(obj, "w", where),
            d=_number(obj, "d", where),
            confidence=_number(obj, "confidence", where),
            apex=_point(obj["apex"], where + " apex"),
            fingers=(_point(fingers[0], where + " finger"), _point(fingers[1], where + " finger")),
            spatial=obj.get("spatial"),
            raw=dict(obj),
        )


@dataclass
class ImageSize:
    """The size of the image the server decoded."""

    width: int
    height: int
    raw: Dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def from_json(cls, obj: Mapping[str, Any]) -> "ImageSize":
        obj = _mapping(obj, "image")
        return cls(
            width=int(_number(obj, "width", "image")),
            height=int(_number(obj, "height", "image")),
            raw=dict(obj),
        )


@dataclass
class Timings:
    """Server-side milliseconds per stage; stages this client does not know are in ``extra``."""

    decode: Optional[float] = None
    preprocess: Optional[float] = None
    inference: Optional[float] = None
    postprocess: Optional[float] = None
    total: Optional[float] = None
    extra: Dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_json(cls, obj: Optional[Mapping[str, Any]]) -> "Timings":
        if obj is None:
            return cls()
        obj = _mapping(obj, "timings_ms")
        known = {}
        for key in _TIMING_KEYS:
            value = obj.get(key)
            known[key] = (
                float(value)
                if isinstance(value, (int, float)) and not isinstance(value, bool)
                else None
            )
        extra = {k: v for k, v in obj.items() if k not in _TIMING_KEYS}
        return cls(extra=extra, **known)


@dataclass
class Detection:
    """The answer of ``POST /v1/grasps``: grasps best first, and how they were made.

    ``roi`` is the ``(x, y, w, h)`` used; ``raw`` the whole JSON answer (with any field this
    client does not know); ``request_id`` the answer's ``x-request-id``.
    """

    grasps: List[Grasp]
    image: ImageSize
    roi: Tuple[int, int, int, int]
    model: str
    backend: str
    timings: Timings
    raw: Dict[str, Any] = field(default_factory=dict, repr=False, compare=False)
    request_id: Optional[str] = field(default=None, compare=False)

    @classmethod
    def from_json(cls, obj: Mapping[str, Any], request_id: Optional[str] = None) -> "Detection":
        obj = _mapping(obj, "answer")
        grasps = obj.get("grasps")
        if not isinstance(grasps, list):
            raise ValueError(f"answer: 'grasps' is not a list: {grasps!r}")
        roi = obj.get("roi")
        if not isinstance(roi, (list, tuple)) or len(roi) != 4:
            raise ValueError(f"answer: 'roi' is not [x, y, w, h]: {roi!r}")
        if "image" not in obj:
            raise ValueError("answer: missing field 'image'")
        return cls(
            grasps=[Grasp.from_json(g) for g in grasps],
            image=ImageSize.from_json(obj["image"]),
            roi=(int(roi[0]), int(roi[1]), int(roi[2]), int(roi[3])),
            model=str(obj.get("model", "")),
            backend=str(obj.get("backend", "")),
            timings=Timings.from_json(obj.get("timings_ms")),
            raw=dict(obj),
            request_id=request_id,
        )

    @property
    def best(self) -> Optional[Grasp]:
        """The most confident grasp, or ``None`` when there is none."""
        return self.grasps[0] if self.grasps else None
