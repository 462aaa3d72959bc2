"""Typed answers of ``POST /v1/grasps``, parsed tolerantly.

Every object keeps the JSON it was made from in ``raw``: fields a later server adds are never
lost and never break parsing. Fields the service documents as always present are required; a
missing one raises ``ValueError``. With depth, each grasp's ``spatial`` object (metres) is a
:class:`Spatial` (wire names of the server's ``src/api/spatial.rs``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, List, Mapping, Optional, Tuple

Point = Tuple[float, float]
Vector = Tuple[float, float, float]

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


def _vector(value: Any, where: str) -> Vector:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise ValueError(f"{where}: not an [x, y, z] vector: {value!r}")
    if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value):
        raise ValueError(f"{where}: not numbers: {value!r}")
    return (float(value[0]), float(value[1]), float(value[2]))


def _optional_number(obj: Mapping[str, Any], key: str, where: str) -> Optional[float]:
    return None if obj.get(key) is None else _number(obj, key, where)


@dataclass
class Pose:
    """A 6-DoF gripper pose: ``position`` (metres), ``quaternion`` ``(x, y, z, w)`` (w >= 0) and
    the row-major ``rotation`` whose columns are the gripper frame's x (apex towards base), y
    (between the base fingers) and z (approach) axes."""

    position: Vector
    quaternion: Tuple[float, float, float, float]
    rotation: Tuple[Vector, Vector, Vector]

    @classmethod
    def from_json(cls, obj: Any, where: str = "pose") -> "Pose":
        obj = _mapping(obj, where)
        q = obj.get("quaternion")
        if not isinstance(q, (list, tuple)) or len(q) != 4:
            raise ValueError(f"{where}: 'quaternion' is not [x, y, z, w]: {q!r}")
        r = obj.get("rotation")
        if not isinstance(r, (list, tuple)) or len(r) != 3:
            raise ValueError(f"{where}: 'rotation' is not three rows: {r!r}")
        return cls(
            position=_vector(obj.get("position"), where + " position"),
            quaternion=(float(q[0]), float(q[1]), float(q[2]), float(q[3])),
            rotation=tuple(_vector(row, where + " rotation") for row in r),  # type: ignore[arg-type]
        )


@dataclass
class Frame:
    """A grasp's points in one frame, metres: ``center`` (the grasp point), ``apex`` (the single
    finger), the two base ``fingers``, the unit ``approach`` (into the surface) and ``normal``
    (towards the camera), and the gripper ``pose``."""

    center: Vector
    apex: Vector
    fingers: Tuple[Vector, Vector]
    approach: Vector
    normal: Vector
    pose: Pose

    @classmethod
    def from_json(cls, obj: Any, where: str = "frame") -> "Frame":
        obj = _mapping(obj, where)
        fingers = obj.get("fingers")
        if not isinstance(fingers, (list, tuple)) or len(fingers) != 2:
            raise ValueError(f"{where}: 'fingers' is not two [x, y, z] points: {fingers!r}")
        return cls(
            center=_vector(obj.get("center"), where + " center"),
            apex=_vector(obj.get("apex"), where + " apex"),
            fingers=(_vector(fingers[0], where + " finger"), _vector(fingers[1], where + " finger")),
            approach=_vector(obj.get("approach"), where + " approach"),
            normal=_vector(obj.get("normal"), where + " normal"),
            pose=Pose.from_json(obj.get("pose"), where + " pose"),
        )


@dataclass
class Flags:
    """The gripper checks a grasp failed (``True``: failed)."""

    no_valid_depth: bool
    depth_unreliable: bool
    opening_out_of_range: bool
    finger_collision: bool

    @classmethod
    def from_json(cls, obj: Any) -> "Flags":
        obj = _mapping(obj, "flags")
        names = ("no_valid_depth", "depth_unreliable", "opening_out_of_range", "finger_collision")
        values = {}
        for name in names:
            if not isinstance(obj.get(name), bool):
                raise ValueError(f"flags: {name!r} is not true or false: {obj.get(name)!r}")
            values[name] = obj[name]
        return cls(**values)


@dataclass
class Spatial:
    """A grasp in metres (requests with depth): whether every check passed (``feasible``), the
    failed ``flags``, ``depth_m`` and its ``depth_spread_m``, ``holes`` (share without a
    reading), ``opening_m`` and ``base_m``, the points and pose in the camera optical frame
    (``camera``: x right, y down, z forward) and in the robot's base frame (``base_frame``, when
    the camera's pose was given). The numbers are ``None`` when there was no depth reading."""

    feasible: bool
    flags: Flags
    depth_m: Optional[float] = None
    depth_spread_m: Optional[float] = None
    holes: Optional[float] = None
    opening_m: Optional[float] = None
    base_m: Optional[float] = None
    camera: Optional[Frame] = None
    base_frame: Optional[Frame] = None
    raw: Dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def from_json(cls, obj: Any) -> "Spatial":
        where = "spatial"
        obj = _mapping(obj, where)
        if not isinstance(obj.get("feasible"), bool):
            raise ValueError(f"{where}: 'feasible' is not true or false: {obj.get('feasible')!r}")
        camera, base = obj.get("camera"), obj.get("base_frame")
        return cls(
            feasible=obj["feasible"],
            flags=Flags.from_json(obj.get("flags")),
            depth_m=_optional_number(obj, "depth_m", where),
            depth_spread_m=_optional_number(obj, "depth_spread_m", where),
            holes=_optional_number(obj, "holes", where),
            opening_m=_optional_number(obj, "opening_m", where),
            base_m=_optional_number(obj, "base_m", where),
            camera=None if camera is None else Frame.from_json(camera, "spatial camera"),
            base_frame=None if base is None else Frame.from_json(base, "spatial base_frame"),
            raw=dict(obj),
        )

    @property
    def failed(self) -> List[str]:
        """The names of the checks that failed (empty when ``feasible``)."""
        return [name for name, bad in vars(self.flags).items() if bad]


@dataclass
class Grasp:
    """One triangle grasp, in the pixels of the image sent (x right, y down).

    ``theta`` (radians in [0, 2 pi)) is the direction from the apex (the single finger) towards
    the base, counter-clockwise on screen from +x; ``w`` the opening (apex to base line), ``d``
    the base (between the two base fingers; with depth, the gripper's base at the grasp's
    depth). ``spatial`` is the grasp in metres (:class:`Spatial`) when the request had depth,
    else ``None``; ``scale`` the factor of the region it was found at (multi-scale requests
    only, else ``None``).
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
            spatial=None if obj.get("spatial") is None else Spatial.from_json(obj["spatial"]),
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
