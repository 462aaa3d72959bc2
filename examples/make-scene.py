#!/usr/bin/env python3
"""Renders examples/scene.png: a synthetic 640x480 overhead view of three objects on a table.

The image the README's first command runs on. It is made here, from nothing but this script
(standard library only: the PNG written with zlib), so the repository may ship it; it is not a
Cornell frame. The objects sit in the centred 480x480 square, the region `trigrasp predict`
uses by default: a blue box, a red bar and a green disc, each with a soft shadow, on a light
table with a gentle gradient.

    python3 examples/make-scene.py            # rewrites examples/scene.png, byte for byte the same
"""

import math
import os
import struct
import zlib

W, H = 640, 480

# (centre x, centre y, half length, half width, angle in degrees, colour): rotated rectangles
# with rounded corners (the corner radius is the last field).
BOXES = [
    (262.0, 205.0, 62.0, 34.0, 28.0, (52, 92, 168), 8.0),   # a box
    (392.0, 300.0, 88.0, 11.0, -52.0, (186, 48, 40), 10.0),  # a bar, like a marker
]
# (centre x, centre y, radius, colour)
DISCS = [(300.0, 340.0, 38.0, (60, 140, 70))]
SHADOW = (7.0, 9.0)  # offset of each object's shadow, pixels (light from the upper left)


def box_distance(x, y, cx, cy, hl, hw, angle, radius):
    """Signed distance (pixels, negative inside) to a rounded rotated rectangle."""
    a = math.radians(angle)
    dx, dy = x - cx, y - cy
    u = abs(dx * math.cos(a) + dy * math.sin(a)) - (hl - radius)
    v = abs(-dx * math.sin(a) + dy * math.cos(a)) - (hw - radius)
    outside = math.hypot(max(u, 0.0), max(v, 0.0))
    return outside + min(max(u, v), 0.0) - radius


def disc_distance(x, y, cx, cy, r):
    return math.hypot(x - cx, y - cy) - r


def coverage(d, soft):
    """Share of a pixel inside a shape at signed distance d, over a soft edge of `soft` px."""
    return min(max(0.5 - d / soft, 0.0), 1.0)


def shapes():
    for cx, cy, hl, hw, angle, colour, radius in BOXES:
        yield (lambda x, y, p=(cx, cy, hl, hw, angle, radius): box_distance(x, y, *p)), colour
    for cx, cy, r, colour in DISCS:
        yield (lambda x, y, p=(cx, cy, r): disc_distance(x, y, *p)), colour


def pixel(x, y, objects):
    # The table: warm light grey, a little darker towards the bottom right.
    shade = 1.0 - 0.10 * (x / W) - 0.08 * (y / H)
    rgb = [205.0 * shade, 198.0 * shade, 186.0 * shade]
    for dist, _ in objects:  # shadows first, under every object
        s = coverage(dist(x - SHADOW[0], y - SHADOW[1]), 10.0) * 0.35
        rgb = [c * (1.0 - s) for c in rgb]
    for dist, colour in objects:
        d = dist(x, y)
        k = coverage(d, 1.5)
        if k > 0.0:
            # A lit top face: brighter near the edge facing the light.
            lit = 1.0 + 0.12 * coverage(d + 6.0, 6.0) * (1.0 - k * 0.5)
            rgb = [c * (1.0 - k) + min(255.0, o * lit) * k for c, o in zip(rgb, colour)]
    return bytes(max(0, min(255, int(round(c)))) for c in rgb)


def png(width, height, rows):
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    raw = b"".join(b"\x00" + row for row in rows)
    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)  # 8-bit RGB
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(raw, 9))
            + chunk(b"IEND", b""))


def main():
    objects = list(shapes())
    rows = [b"".join(pixel(x + 0.5, y + 0.5, objects) for x in range(W)) for y in range(H)]
    out = os.path.join(os.path.dirname(os.path.abspath(__file__)), "scene.png")
    with open(out, "wb") as f:
        f.write(png(W, H, rows))
    print(f"{out}: {os.path.getsize(out)} bytes")


if __name__ == "__main__":
    main()
