"""Reading the Cornell copy (`../shared/data/cornell`, see its README.md) into `Sample`s.

- `crops224/`: 224x224 crops `pcdXXXX_K.png` with labels `cls x_min y_min x_max y_max`
  (the un-rotated rectangle; theta_deg = (cls - 1) * 10 - 90 is the direction of edge p1->p2).
- `raw/`: 640x480 frames `pcdXXXXr.png` with 4-line rectangles `pcdXXXXcpos.txt`
  (rectangles with NaN are skipped; CRLF is fine).

Every rectangle becomes `(cx, cy, theta, opening, jaw)` (see `gnac.geometry`).
"""

from __future__ import annotations

import io
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from .geometry import rect_from_corners

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_DATA = Path("../shared/data/cornell")  # relative to the repository root

# The crop geometry of crops224/ (README): 351x351 box at (145, 65), 321 -> 224 after rotation.
RAW_CROP_CENTRE = (145.0 + 175.0, 65.0 + 175.0)
RAW_CROP_SCALE = 224.0 / 321.0

_CROP_RE = re.compile(r"^pcd(\d{4})_(\d)\.png$")
_RAW_RE = re.compile(r"^pcd(\d{4})r\.png$")


class PackedRoot:
    """The Cornell copy packed by `gnac.pack` into one `.npz` (index JSON + image bytes), read in
    place of the folder by every function below that takes a `root`."""

    def __init__(self, path: Path) -> None:
        self.path = path
        with np.load(path, allow_pickle=False) as z:
            self.index = json.loads(z["index"].tobytes().decode())
            self.blob = z["blob"]
        if self.index.get("version") != 1:
            raise ValueError(f"{path}: unknown pack version {self.index.get('version')}")

    def image(self, entry: dict) -> np.ndarray:
        data = self.blob[entry["off"]:entry["off"] + entry["len"]].tobytes()
        with Image.open(io.BytesIO(data)) as im:
            return np.asarray(im.convert("RGB"), dtype=np.uint8).copy()

    def __str__(self) -> str:
        return str(self.path)


def resolve_data_root(path: str | Path | None = None) -> Path | PackedRoot:
    """The data folder: `path` as given (absolute, or relative to the current directory when it
    exists there), else relative to the repository root (the default `../shared/data/cornell`).
    A `.npz` file written by `gnac.pack` (same lookup) is read as a `PackedRoot` instead."""
    p = Path(path) if path is not None else DEFAULT_DATA
    if p.is_absolute() or (path is not None and p.exists()):
        root = p
    else:
        root = REPO_ROOT / p
    if root.suffix == ".npz":
        if not root.is_file():
            raise FileNotFoundError(f"no packed Cornell file {root} (python -m gnac.pack)")
        return PackedRoot(root.resolve())
    if not (root / "crops224").is_dir():
        raise FileNotFoundError(f"no Cornell data (crops224/) under {root}")
    return root.resolve()


@dataclass
class Sample:
    """One labelled image: `rects` is [M, 5] float64 of (cx, cy, theta, opening, jaw)."""

    image_id: str  # the 4-digit Cornell id
    name: str  # file stem, e.g. pcd0100_1 or pcd0100r
    kind: str  # "crop" or "raw"
    image: np.ndarray  # H x W x 3 uint8
    rects: np.ndarray

    @property
    def crop_centre(self) -> tuple[float, float]:
        """Centre of the region the network should see (raw frames: the crops224 box)."""
        if self.kind == "raw":
            return RAW_CROP_CENTRE
        h, w = self.image.shape[:2]
        return ((w - 1) / 2.0, (h - 1) / 2.0)

    def base_scale(self, out_size: int) -> float:
        """Image pixels -> network-input pixels (side `out_size`) before augmentation: raw frames
        as the crops224 preprocessing scaled them, crops filling the input."""
        if self.kind == "raw":
            return RAW_CROP_SCALE * out_size / 224.0
        return out_size / float(self.image.shape[1])


def parse_crop_labels(text: str) -> np.ndarray:
    """`cls x_min y_min x_max y_max` lines -> [M, 5] rectangles (empty text: [0, 5])."""
    rects = []
    for line in text.splitlines():
        parts = line.split()
        if not parts:
            continue
        if len(parts) != 5:
            raise ValueError(f"bad crop label line {line!r}")
        cls = int(float(parts[0]))
        x0, y0, x1, y1 = (float(v) for v in parts[1:])
        if not 1 <= cls <= 19:
            raise ValueError(f"crop label class {cls} outside 1..19")
        theta = math.radians((cls - 1) * 10 - 90)
        rects.append(((x0 + x1) / 2, (y0 + y1) / 2, theta, x1 - x0, y1 - y0))
    return np.array(rects, dtype=np.float64).reshape(-1, 5)


def parse_raw_labels(text: str) -> np.ndarray:
    """Cornell 4-line rectangles (`x y` per corner) -> [M, 5]; rectangles with NaN are skipped."""
    points = [tuple(float(v) for v in line.split()) for line in text.splitlines() if line.strip()]
    if len(points) % 4:
        raise ValueError(f"{len(points)} corner lines is not a multiple of 4")
    rects = []
    for i in range(0, len(points), 4):
        corners = np.array(points[i:i + 4], dtype=np.float64)
        if corners.shape != (4, 2):
            raise ValueError(f"bad corner lines {points[i:i + 4]}")
        if np.isnan(corners).any():
            continue
        rects.append(rect_from_corners(corners))
    return np.array(rects, dtype=np.float64).reshape(-1, 5)


def _read_image(path: Path) -> np.ndarray:
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"), dtype=np.uint8).copy()


def crop_ids(root: Path) -> list[str]:
    """Image ids that have crops in crops224/images."""
    if isinstance(root, PackedRoot):
        return sorted({c["id"] for c in root.index["crops"]})
    return sorted({m.group(1) for f in (root / "crops224" / "images").iterdir()
                   if (m := _CROP_RE.match(f.name))})


def raw_ids(root: Path) -> list[str]:
    """Image ids that have a labelled raw frame in raw/."""
    if isinstance(root, PackedRoot):
        return sorted({r["id"] for r in root.index["raw"]})
    return sorted({m.group(1) for f in (root / "raw").iterdir()
                   if (m := _RAW_RE.match(f.name)) and (root / "raw" / f"pcd{m.group(1)}cpos.txt").exists()})


def all_ids(root: Path) -> list[str]:
    """Every image id that appears in crops224 or raw."""
    return sorted(set(crop_ids(root)) | set(raw_ids(root)))


def load_crops(root: Path, ids: set[str] | list[str] | None = None) -> list[Sample]:
    """All crops (both `_1` and `_2`) of `ids` (all ids when None), sorted by name."""
    wanted = None if ids is None else set(ids)
    samples = []
    if isinstance(root, PackedRoot):
        for c in root.index["crops"]:  # packed in the folder's sorted order
            if wanted is None or c["id"] in wanted:
                rects = parse_crop_labels(c["label"]) if c["label"] is not None else np.zeros((0, 5))
                samples.append(Sample(c["id"], c["name"], "crop", root.image(c), rects))
        return samples
    for f in sorted((root / "crops224" / "images").iterdir()):
        m = _CROP_RE.match(f.name)
        if not m or (wanted is not None and m.group(1) not in wanted):
            continue
        label = root / "crops224" / "labels" / f"{f.stem}.txt"
        rects = parse_crop_labels(label.read_text()) if label.exists() else np.zeros((0, 5))
        samples.append(Sample(m.group(1), f.stem, "crop", _read_image(f), rects))
    return samples


def load_raw(root: Path, ids: set[str] | list[str] | None = None) -> list[Sample]:
    """All labelled raw frames of `ids` (all when None), with their positive rectangles."""
    wanted = None if ids is None else set(ids)
    samples = []
    if isinstance(root, PackedRoot):
        for r in root.index["raw"]:
            if wanted is None or r["id"] in wanted:
                samples.append(Sample(r["id"], r["name"], "raw", root.image(r), parse_raw_labels(r["label"])))
        return samples
    for image_id in raw_ids(root):
        if wanted is not None and image_id not in wanted:
            continue
        rects = parse_raw_labels((root / "raw" / f"pcd{image_id}cpos.txt").read_text())
        image = _read_image(root / "raw" / f"pcd{image_id}r.png")
        samples.append(Sample(image_id, f"pcd{image_id}r", "raw", image, rects))
    return samples


def read_objects(root: Path) -> dict[str, str]:
    """objects.txt -> {image id: object id}; raises if an image id maps to two objects."""
    objects: dict[str, str] = {}
    text = root.index["objects"] if isinstance(root, PackedRoot) else (root / "objects.txt").read_text()
    if text is None:
        raise FileNotFoundError(f"{root}: packed without objects.txt")
    for line in text.splitlines():
        parts = line.split()
        if len(parts) < 2:
            continue
        image_id, obj = parts[0], parts[1]
        if objects.setdefault(image_id, obj) != obj:
            raise ValueError(f"image {image_id} maps to objects {objects[image_id]} and {obj}")
    return objects
