"""Integration tests against a live trigrasp server at $TRIGRASP_URL.

Without TRIGRASP_URL every test here is skipped, with the reason printed, and a line says so at
discovery: these tests never pass silently. The frames are Cornell images from
$TRIGRASP_FRAMES_DIR (default: ../shared/data/cornell/unlabelled beside the repository).
"""

from __future__ import annotations

import json
import os
import sys
import unittest
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path

from trigrasp_client import Client, TrigraspError, encode_png, png_size

URL = os.environ.get("TRIGRASP_URL", "").rstrip("/")
SKIP_REASON = (
    "TRIGRASP_URL is not set: the integration tests against a live trigrasp server did NOT run"
)
if not URL:
    print(f"NOTE: {SKIP_REASON}", file=sys.stderr)

REPO = Path(__file__).resolve().parents[3]
FRAMES_DIR = Path(
    os.environ.get("TRIGRASP_FRAMES_DIR", REPO.parent / "shared/data/cornell/unlabelled")
)
PREFERRED = ("pcd0251r.png", "pcd0460r.png")


def frames():
    """Two Cornell frames (the preferred ones where present)."""
    found = [FRAMES_DIR / name for name in PREFERRED if (FRAMES_DIR / name).is_file()]
    if len(found) < 2:
        found += sorted(p for p in FRAMES_DIR.glob("*.png") if p not in found)
    return found[:2]


def raw_grasps(path: Path, **query) -> dict:
    """``POST /v1/grasps`` of a file with urllib directly, as the README once showed."""
    q = urllib.parse.urlencode(query)
    request = urllib.request.Request(
        f"{URL}/v1/grasps" + (f"?{q}" if q else ""),
        data=path.read_bytes(),
        method="POST",
        headers={"Content-Type": "image/png"},
    )
    with urllib.request.urlopen(request, timeout=60) as answer:
        return json.load(answer)


@unittest.skipUnless(URL, SKIP_REASON)
class LiveServerTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.client = Client(URL, timeout=60)
        cls.frames = frames()
        if not cls.frames:
            raise AssertionError(f"no Cornell frames (*.png) in {FRAMES_DIR}")

    def assertSameGrasps(self, detection, raw):
        self.assertEqual(len(detection.grasps), len(raw["grasps"]))
        for ours, theirs in zip(detection.grasps, raw["grasps"]):
            for key in ("x", "y", "theta", "theta_deg", "w", "d", "confidence"):
                self.assertAlmostEqual(getattr(ours, key), theirs[key], places=4, msg=key)
            self.assertEqual(ours.apex, tuple(theirs["apex"]))
            self.assertEqual(ours.fingers, tuple(tuple(f) for f in theirs["fingers"]))
            self.assertEqual(ours.raw, theirs)
        self.assertEqual(list(detection.roi), raw["roi"])
        self.assertEqual(detection.image.width, raw["image"]["width"])
        self.assertEqual(detection.image.height, raw["image"]["height"])
        self.assertEqual(detection.model, raw["model"])

    def test_health_ready_model_latency(self):
        self.assertTrue(self.client.health())
        self.assertTrue(self.client.ready())
        model = self.client.model()
        self.assertTrue(model["model_id"])
        self.assertIn("backend", model)
        self.assertGreaterEqual(model["workers"], 1)
        latency = self.client.latency()
        self.assertIn("window", latency)
        self.assertIn("stages", latency)

    def test_grasps_equal_a_raw_post(self):
        for frame in self.frames:
            with self.subTest(frame=frame.name):
                raw = raw_grasps(frame)
                detection = self.client.grasps(str(frame))
                self.assertGreater(len(detection.grasps), 0)
                self.assertSameGrasps(detection, raw)
                self.assertTrue(detection.request_id)
                self.assertIsNotNone(detection.timings.total)
        frame = self.frames[0]
        self.assertSameGrasps(self.client.grasps(frame.read_bytes()), raw_grasps(frame))

    def test_query_equals_a_raw_post(self):
        frame = self.frames[0]
        raw = raw_grasps(frame, top_k=3, min_confidence=0.2, roi="145,65,351,351", base=40)
        detection = self.client.grasps(
            frame, top_k=3, min_confidence=0.2, roi=(145, 65, 351, 351), base=40
        )
        self.assertSameGrasps(detection, raw)
        self.assertEqual(detection.roi, (145, 65, 351, 351))
        self.assertLessEqual(len(detection.grasps), 3)
        for g in detection.grasps:
            self.assertGreaterEqual(g.confidence, 0.2)
            self.assertAlmostEqual(g.d, 40.0, places=3)

    def test_overlay_is_a_png(self):
        frame = self.frames[0]
        png = self.client.overlay(frame, top_k=2)
        self.assertEqual(png[:8], b"\x89PNG\r\n\x1a\n")
        detection = self.client.grasps(frame, top_k=2)
        self.assertEqual(png_size(png), (detection.image.width, detection.image.height))

    def test_server_decodes_our_png(self):
        width, height = 96, 64
        rgb = bytes(v for y in range(height) for x in range(width) for v in (x * 2, y * 3, 128))
        detection = self.client.grasps(encode_png(width, height, rgb))
        self.assertEqual((detection.image.width, detection.image.height), (width, height))

    def test_server_errors(self):
        frame = self.frames[0]
        cases = [
            (dict(top_k=0), frame, 400, "invalid_query"),
            (dict(roi=(600, 400, 200, 200)), frame, 422, "invalid_roi"),
            ({}, b"this is not an image", 422, "not_an_image"),
        ]
        for query, image, status, code in cases:
            with self.subTest(code=code):
                with self.assertRaises(TrigraspError) as caught:
                    self.client.grasps(image, **query)
                self.assertEqual((caught.exception.status, caught.exception.code), (status, code))
                self.assertTrue(caught.exception.message)


if __name__ == "__main__":
    unittest.main(verbosity=2)
