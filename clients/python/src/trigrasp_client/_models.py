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


Vec3 = Tuple[float, float, float]


def _vec(value: Any, n: int, where: str) -> Tuple[float, ...]:
    if (
        not isinstance(value, (list, tuple))
        or len(value) != n
        or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
    ):
        raise ValueError(f"{where}: not {n} numbers: {value!r}")
    return tuple(float(v) for v in value)


def _optional_number(obj: Mapping[str, Any], key: str, where: str) -> Optional[float]:
    if obj.get(key) is None:
        return None
    return _number(obj, key, where)


@dataclass
class Pose:
    """A 6-DoF pose: ``position`` (metres), unit ``quaternion`` ``(x, y, z, w)``, and the
    row-major ``rotation`` whose columns are the gripper's x (apex towards base), y (between the
    base fingers) and z (approach) axes."""

    position: Vec3
    quaternion: Tuple[float, float, float, float]
    rotation: Tuple[Vec3, Vec3, Vec3]

    @classmethod
    def from_json(cls, obj: Mapping[str, Any], where: str = "pose") -> "Pose":
        obj = _mapping(obj, where)
        rotation = obj.get("rotation")
        if not isinstance(rotation, (list, tuple)) or len(rotation) != 3:
            raise ValueError(f"{where}: 'rotation' is not three rows: {rotation!r}")
        return cls(
            position=_vec(obj.get("position"), 3, where + " position"),  # type: ignore[arg-type]
            quaternion=_vec(obj.get("quaternion"), 4, where + " quaternion"),  # type: ignore[arg-type]
            rotation=tuple(_vec(r, 3, where + " rotation") for r in rotation),  # type: ignore[arg-type]
        )


@dataclass
class Frame:
    """A grasp's points and pose in one frame, metres: the grasp point ``center``, the single
    finger ``apex``, the two base ``fingers``, the unit ``approach`` (into the surface) and
    ``normal`` (towards the camera), and the gripper's ``pose``."""

    center: Vec3
    apex: Vec3
    fingers: Tuple[Vec3, Vec3]
    approach: Vec3
    normal: Vec3
    pose: Pose

    @classmethod
    def from_json(cls, obj: Mapping[str, Any], where: str) -> "Frame":
        obj = _mapping(obj, where)
        fingers = obj.get("fingers")
        if not isinstance(fingers, (list, tuple)) or len(fingers) != 2:
            raise ValueError(f"{where}: 'fingers' is not two points: {fingers!r}")
        v3 = lambda key: _vec(obj.get(key), 3, f"{where} {key}")  # noqa: E731
        return cls(
            center=v3("center"),  # type: ignore[arg-type]
            apex=v3("apex"),  # type: ignore[arg-type]
            fingers=(_vec(fingers[0], 3, where), _vec(fingers[1], 3, where)),  # type: ignore[arg-type]
            approach=v3("approach"),  # type: ignore[arg-type]
            normal=v3("normal"),  # type: ignore[arg-type]
            pose=Pose.from_json(obj.get("pose"), where + " pose"),  # type: ignore[arg-type]
        )


@dataclass
class SpatialFlags:
    """The checks a controller needs before executing a grasp (each true when it failed)."""

    no_valid_depth: bool
    depth_unreliable: bool
    opening_out_of_range: bool
    finger_collision: bool

    @classmethod
    def from_json(cls, obj: Mapping[str, Any]) -> "SpatialFlags":
        obj = _mapping(obj, "spatial flags")
        return cls(**{k: bool(obj.get(k, False)) for k in cls.__dataclass_fields__})


@dataclass
class Spatial:
    """A grasp in metres (requests that sent depth): whether every check passed, the flags,
    depth of the grasp point and the surface's spread about its plane, the share of pixels
    without a reading, opening and base in metres, and the points and pose in the camera
    optical frame (x right, y down, z forward) and, when the camera's pose was given, in the
    robot's base frame. Values the server could not compute are ``None``."""

    feasible: bool
    flags: SpatialFlags
    depth_m: Optional[float] = None
    depth_spread_m: Optional[float] = None
    holes: Optional[float] = None
    opening_m: Optional[float] = None
    base_m: Optional[float] = None
    camera: Optional[Frame] = None
    base_frame: Optional[Frame] = None
    raw: Dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def from_json(cls, obj: Mapping[str, Any]) -> "Spatial":
        where = "spatial"
        obj = _mapping(obj, where)
        if "feasible" not in obj or "flags" not in obj:
            raise ValueError(f"{where}: missing field 'feasible' or 'flags'")
        frame = lambda key: (  # noqa: E731
            Frame.from_json(obj[key], f"{where} {key}") if obj.get(key) is not None else None
        )
        return cls(
            feasible=bool(obj["feasible"]),
            flags=SpatialFlags.from_json(obj["flags"]),
            depth_m=_optional_number(obj, "depth_m", where),
            depth_spread_m=_optional_number(obj, "depth_spread_m", where),
            holes=_optional_number(obj, "holes", where),
            opening_m=_optional_number(obj, "opening_m", where),
            base_m=_optional_number(obj, "base_m", where),
            camera=frame("camera"),
            base_frame=frame("base_frame"),
            raw=dict(obj),
        )


@dataclass
class Grasp:
    """One triangle grasp, in the pixels of the image sent (x right, y down).

    ``theta`` (radians in [0, 2 pi)) is the direction from the apex (the single finger) towards
    the base, counter-clockwise on screen from +x; ``w`` the opening (apex to base line), ``d``
    the base (between the two base fingers). ``spatial`` is the grasp in metres (a
    :class:`Spatial`, when the request sent depth), else ``None``; ``scale`` the factor of the
    region it was found at (multi-scale requests only).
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
    spatial: Optional[Spatial] = None
    scale: Optional[float] = None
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
            spatial=Spatial.from_json(obj["spatial"]) if obj.get("spatial") is not None else None,
            scale=_optional_number(obj, "scale", where),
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
