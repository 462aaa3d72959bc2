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

from trigrasp_client import Client, Spatial, TrigraspError, encode_png, encode_png16, png_size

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
# Raw frames with their aligned depth (pcdXXXXd.png, 16-bit millimetres).
RAW_DIR = Path(os.environ.get("TRIGRASP_RAW_DIR", REPO.parent / "shared/data/cornell/raw"))
# The Cornell Kinect's nominal intrinsics (the data set's README).
KINECT = {"intrinsics": {"fx": 525, "fy": 525, "cx": 319.5, "cy": 239.5}, "depth_scale": 0.001}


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


    def test_depth_gives_grasps_in_metres(self):
        image, depth = RAW_DIR / "pcd0100r.png", RAW_DIR / "pcd0100d.png"
        if not (image.is_file() and depth.is_file()):
            raise AssertionError(f"no Cornell raw frame with depth in {RAW_DIR}")
        detection = self.client.grasps(image, depth=depth, camera=KINECT, top_k=3, min_confidence=0)
        self.assertGreater(len(detection.grasps), 0)
        for g in detection.grasps:
            s = g.spatial
            self.assertIsInstance(s, Spatial)
            # The Cornell table is 0.7-2 m from the Kinect; the base is the gripper's 4 cm.
            self.assertTrue(0.5 < s.depth_m < 2.1, s)
            self.assertEqual(s.base_m, 0.04)
            self.assertGreaterEqual(s.opening_m, 0)
            self.assertEqual(s.feasible, not s.failed)
            self.assertAlmostEqual(s.camera.center[2], s.depth_m, places=4)
            self.assertAlmostEqual(sum(v * v for v in s.camera.pose.quaternion), 1.0, places=4)
            # The pixel base d is the gripper's base at that depth (f = 525).
            self.assertAlmostEqual(g.d, 0.04 * 525 / s.depth_m, places=2)
        # The same request by hand (multipart with urllib) gives the same JSON.
        boundary = "integration-test-boundary"
        body = b""
        parts = [
            ("image", "image/png", image.read_bytes()),
            ("depth", "image/png", depth.read_bytes()),
            ("camera", "application/json", json.dumps(KINECT).encode()),
        ]
        for name, kind, data in parts:
            body += (
                f'--{boundary}\r\nContent-Disposition: form-data; name="{name}"; filename="{name}"'
                f"\r\nContent-Type: {kind}\r\n\r\n"
            ).encode() + data + b"\r\n"
        body += f"--{boundary}--\r\n".encode()
        request = urllib.request.Request(
            f"{URL}/v1/grasps?top_k=3&min_confidence=0",
            data=body,
            method="POST",
            headers={"Content-Type": f"multipart/form-data; boundary={boundary}"},
        )
        with urllib.request.urlopen(request, timeout=60) as answer:
            raw = json.load(answer)
        self.assertEqual([g.raw for g in detection.grasps], raw["grasps"])
        # reject_infeasible keeps only the feasible ones; the overlay with depth is a PNG.
        kept = self.client.grasps(image, depth=depth, camera=KINECT, reject_infeasible=True)
        self.assertTrue(all(g.spatial.feasible for g in kept.grasps))
        png = self.client.overlay(image, depth=depth, camera=json.dumps(KINECT), top_k=2)
        self.assertEqual(png_size(png), (640, 480))
        # A flat 16-bit depth of 1 m made by the client: every grasp at 1 m.
        flat = encode_png16(640, 480, [1000] * (640 * 480))
        for g in self.client.grasps(image, depth=flat, camera=KINECT, min_confidence=0).grasps:
            self.assertAlmostEqual(g.spatial.depth_m, 1.0, places=5)

    def test_depth_errors(self):
        image = RAW_DIR / "pcd0100r.png"
        small = encode_png16(4, 4, [1000] * 16)
        zero = encode_png16(640, 480, [0] * (640 * 480))
        bad_camera = {"intrinsics": {"fx": 0, "fy": 525, "cx": 319.5, "cy": 239.5}}
        cases = [
            (dict(depth=small, camera=KINECT), 422, "invalid_depth"),
            (dict(depth=zero, camera=KINECT), 422, "invalid_depth"),
            (dict(depth=image, camera=KINECT), 422, "invalid_depth"),  # 8-bit colour
            (dict(depth=small, camera=bad_camera), 422, "invalid_camera"),
            (dict(depth=small), 400, "missing_camera"),  # the test server has no --camera-config
        ]
        for args, status, code in cases:
            with self.subTest(code=code, args=sorted(args)):
                with self.assertRaises(TrigraspError) as caught:
                    self.client.grasps(image, **args)
                self.assertEqual((caught.exception.status, caught.exception.code), (status, code))


if __name__ == "__main__":
    unittest.main(verbosity=2)
