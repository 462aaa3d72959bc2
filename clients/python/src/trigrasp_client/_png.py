"""A minimal PNG encoder (8-bit RGB, 16-bit grey for depth; standard library only) and image
sniffing."""

from __future__ import annotations

import struct
import zlib
from typing import Any, Tuple

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _chunk(kind: bytes, data: bytes) -> bytes:
    crc = zlib.crc32(kind + data) & 0xFFFFFFFF
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc)


def encode_png(width: int, height: int, rgb: bytes, *, level: int = 6) -> bytes:
    """A PNG of ``height`` rows of ``width`` 8-bit RGB pixels given row by row in ``rgb``.

    Each row is stored with filter type 0 (none) and the whole image deflated with ``zlib``.
    """
    width, height = int(width), int(height)
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, not {width}x{height}")
    if width > 0x7FFFFFFF or height > 0x7FFFFFFF:
        raise ValueError(f"image size {width}x{height} is beyond what PNG allows")
    rgb = bytes(rgb)
    stride = width * 3
    if len(rgb) != stride * height:
        raise ValueError(f"{width}x{height} RGB needs {stride * height} bytes, not {len(rgb)}")
    raw = b"".join(b"\x00" + rgb[row * stride : (row + 1) * stride] for row in range(height))
    # IHDR: width, height, bit depth 8, colour type 2 (RGB), deflate, filter 0, no interlace.
    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (
        PNG_SIGNATURE
        + _chunk(b"IHDR", header)
        + _chunk(b"IDAT", zlib.compress(raw, level))
        + _chunk(b"IEND", b"")
    )


def encode_png16(width: int, height: int, values: Any, *, level: int = 6) -> bytes:
    """A 16-bit greyscale PNG (a depth image: millimetres, ROS ``16UC1``) of ``height`` rows of
    ``width`` values in 0..65535 given row by row (any sequence of integers)."""
    width, height = int(width), int(height)
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, not {width}x{height}")
    values = list(values)
    if len(values) != width * height:
        raise ValueError(f"{width}x{height} needs {width * height} values, not {len(values)}")
    try:
        data = struct.pack(f">{len(values)}H", *values)
    except struct.error as e:
        raise ValueError(f"16-bit depth values must be integers in 0..65535: {e}") from None
    stride = 2 * width
    raw = b"".join(b"\x00" + data[row * stride : (row + 1) * stride] for row in range(height))
    # IHDR: bit depth 16, colour type 0 (greyscale).
    header = struct.pack(">IIBBBBB", width, height, 16, 0, 0, 0, 0)
    return (
        PNG_SIGNATURE
        + _chunk(b"IHDR", header)
        + _chunk(b"IDAT", zlib.compress(raw, level))
        + _chunk(b"IEND", b"")
    )


def depth_content_type(data: bytes) -> str:
    """The Content-Type of a depth file: PNG, TIFF, or octet-stream (the server decides)."""
    if data[:8] == PNG_SIGNATURE:
        return "image/png"
    if data[:4] in (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+"):
        return "image/tiff"
    return "application/octet-stream"


def array_to_depth_png(depth: Any) -> bytes:
    """16-bit PNG of an HxW ``uint16`` array (units of the camera's ``depth_scale``)."""
    import numpy as np

    a = np.asarray(depth)
    if a.dtype != np.uint16 or a.ndim != 2:
        raise TypeError(
            "a depth array must be HxW uint16 (millimetres); send float metres as a float "
            f"TIFF file, not a {a.dtype} array of shape {tuple(a.shape)}"
        )
    return encode_png16(a.shape[1], a.shape[0], a.ravel().tolist())


def png_size(data: bytes) -> Tuple[int, int]:
    """(width, height) from a PNG's IHDR chunk; ValueError when ``data`` is not a PNG."""
    if len(data) < 24 or data[:8] != PNG_SIGNATURE or data[12:16] != b"IHDR":
        raise ValueError("not a PNG (no signature and IHDR chunk)")
    width, height = struct.unpack(">II", data[16:24])
    return width, height


def content_type(data: bytes) -> str:
    """The Content-Type the bytes call for: PNG, JPEG, or octet-stream (the server decides)."""
    if data[:8] == PNG_SIGNATURE:
        return "image/png"
    if data[:3] == b"\xff\xd8\xff":
        return "image/jpeg"
    return "application/octet-stream"


def is_array(image: Any) -> bool:
    """Whether ``image`` looks like a numpy array (checked without importing numpy)."""
    return hasattr(image, "__array_interface__") or (
        type(image).__module__.split(".")[0] == "numpy"
    )


def array_to_png(image: Any) -> bytes:
    """PNG of an HxWx3 ``uint8`` array (RGB order). Imports numpy, so only call it for arrays."""
    try:
        import numpy as np
    except ImportError as e:  # pragma: no cover - an array without numpy is unlikely
        raise ImportError(
            "passing an array needs numpy: pip install 'trigrasp-client[numpy]'"
        ) from e
    a = np.asarray(image)
    if a.dtype != np.uint8:
        raise TypeError(f"an image array must be uint8, not {a.dtype}")
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"an image array must be HxWx3 (RGB), not shape {tuple(a.shape)}")
    height, width = int(a.shape[0]), int(a.shape[1])
    return encode_png(width, height, np.ascontiguousarray(a).tobytes())
