"""Unit tests against an in-process fake server (standard library only; numpy for one test)."""

from __future__ import annotations

import copy
import io
import os
import socket
import struct
import subprocess
import sys
import tempfile
import time
import unittest
import zlib
from pathlib import Path

from fakeserver import FakeServer, Reply, error_reply, json_reply

from trigrasp_client import (
    Client,
    Detection,
    Grasp,
    Spatial,
    TrigraspError,
    TrigraspUnavailable,
    encode_png,
    png_size,
)

try:
    import numpy
except ImportError:  # the client never needs it; one test does
    numpy = None

# A real answer of the stable server (pcd0251r.png, top_k=2).
DETECTION = {
    "grasps": [
        {
            "x": 275.5714,
            "y": 281.2857,
            "theta": 6.005315,
            "theta_deg": 344.0792,
            "w": 41.52714,
            "d": 85.71428,
            "confidence": 0.75273526,
            "apex": [255.6043, 275.5901],
            "fingers": [[283.78244, 328.19455], [307.2946, 245.76811]],
        },
        {
            "x": 271.2857,
            "y": 337.0,
            "theta": 6.2343388,
            "theta_deg": 357.2013,
            "w": 26.853374,
            "d": 85.71428,
            "confidence": 0.45883235,
            "apex": [257.87503, 336.34442],
            "fingers": [[282.6038, 380.4616], [286.78897, 294.84955]],
        },
    ],
    "image": {"width": 640, "height": 480},
    "roi": [80, 0, 480, 480],
    "model": "gnac-mbv2-aspp1369-v3",
    "backend": "cpu (2 threads, f32)",
    "timings_ms": {
        "decode": 3.8,
        "preprocess": 0.58,
        "inference": 60.9,
        "postprocess": 1.39,
        "total": 66.7,
    },
}

TINY_PNG = encode_png(2, 1, bytes([255, 0, 0, 0, 0, 255]))
TINY_JPEG = b"\xff\xd8\xff\xe0\x00\x10JFIF\x00" + b"\x00" * 16  # the sniffed prefix is enough


def closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def png_chunks(data: bytes):
    """[(kind, payload)] of a PNG, checking every CRC."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    chunks, at = [], 8
    while at < len(data):
        (length,) = struct.unpack(">I", data[at : at + 4])
        kind = data[at + 4 : at + 8]
        payload = data[at + 8 : at + 8 + length]
        (crc,) = struct.unpack(">I", data[at + 8 + length : at + 12 + length])
        assert crc == zlib.crc32(kind + payload) & 0xFFFFFFFF, kind
        chunks.append((kind, payload))
        at += 12 + length
    return chunks


class RetryTest(unittest.TestCase):
    def test_503_is_retried_after_retry_after(self):
        script = [
            error_reply(503, "queue_full", "the queue is full", ("Retry-After", "1")),
            json_reply(200, DETECTION),
        ]
        with FakeServer(script) as server:
            start = time.monotonic()
            detection = Client(server.url, max_retry_wait=10).grasps(TINY_PNG)
            elapsed = time.monotonic() - start
        self.assertEqual(len(server.requests), 2)
        self.assertGreaterEqual(elapsed, 0.95, "waited the Retry-After second")
        self.assertLess(elapsed, 5)
        self.assertEqual(len(detection.grasps), 2)
        self.assertEqual(server.requests[0].body, server.requests[1].body)

    def test_gives_up_after_retries_with_wait_capped(self):
        script = [error_reply(503, "overloaded", "busy", ("Retry-After", "30"))]
        with FakeServer(script) as server:
            start = time.monotonic()
            with self.assertRaises(TrigraspError) as caught:
                Client(server.url, retries=2, max_retry_wait=0.05).grasps(TINY_PNG)
            elapsed = time.monotonic() - start
        self.assertEqual(len(server.requests), 3, "one try and two retries")
        self.assertLess(elapsed, 5, "max_retry_wait caps Retry-After: 30")
        e = caught.exception
        self.assertEqual((e.status, e.code, e.message), (503, "overloaded", "busy"))
        self.assertEqual(e.retry_after, 30.0)

    def test_retries_zero_and_other_errors_are_not_retried(self):
        with FakeServer([error_reply(503, "not_ready", "loading", ("Retry-After", "1"))]) as s:
            with self.assertRaises(TrigraspError):
                Client(s.url, retries=0).model()
            self.assertEqual(len(s.requests), 1)
        with FakeServer([error_reply(400, "invalid_query", "top_k")]) as s:
            with self.assertRaises(TrigraspError):
                Client(s.url).grasps(TINY_PNG, top_k=3)
            self.assertEqual(len(s.requests), 1)

    def test_ready_is_a_single_probe(self):
        with FakeServer([json_reply(503, {"status": "loading"}, ("Retry-After", "1"))]) as s:
            start = time.monotonic()
            self.assertFalse(Client(s.url).ready())
            self.assertLess(time.monotonic() - start, 0.9)
            self.assertEqual(len(s.requests), 1)
            self.assertEqual(s.requests[0].path, "/health/ready")


class ErrorTest(unittest.TestCase):
    def test_error_json(self):
        reply = error_reply(422, "corrupt_image", "truncated PNG", ("x-request-id", "abc-1"))
        with FakeServer([reply]) as server:
            with self.assertRaises(TrigraspError) as caught:
                Client(server.url).grasps(TINY_PNG)
        e = caught.exception
        self.assertEqual(e.status, 422)
        self.assertEqual(e.code, "corrupt_image")
        self.assertEqual(e.message, "truncated PNG")
        self.assertIsNone(e.retry_after)
        self.assertEqual(e.request_id, "abc-1")
        self.assertIn("422 corrupt_image: truncated PNG", str(e))

    def test_body_not_json(self):
        html = Reply(502, b"<html>Bad Gateway</html>", (("Content-Type", "text/html"),))
        other = json_reply(500, {"detail": "not our shape"})
        for reply in (html, other):
            with FakeServer([reply]) as server:
                with self.assertRaises(TrigraspError) as caught:
                    Client(server.url).grasps(TINY_PNG)
            e = caught.exception
            self.assertEqual(e.status, reply.status)
            self.assertIsNone(e.code)
            self.assertIn("not trigrasp error JSON", e.message)
            self.assertIn(str(reply.status), str(e))

    def test_unreadable_success(self):
        broken = copy.deepcopy(DETECTION)
        del broken["grasps"][0]["apex"]
        cases = [Reply(200, b"ok", (("Content-Type", "text/plain"),)), json_reply(200, broken)]
        for reply in cases:
            with FakeServer([reply]) as server:
                with self.assertRaises(TrigraspError) as caught:
                    Client(server.url).grasps(TINY_PNG)
            self.assertEqual(caught.exception.code, "invalid_response")
        with FakeServer([json_reply(200, DETECTION)]) as server:
            with self.assertRaises(TrigraspError) as caught:
                Client(server.url).overlay(TINY_PNG)
        self.assertEqual(caught.exception.code, "invalid_response")
        with FakeServer([json_reply(200, [1, 2])]) as server:
            with self.assertRaises(TrigraspError) as caught:
                Client(server.url).model()
        self.assertEqual(caught.exception.code, "invalid_response")

    def test_unreachable(self):
        client = Client(f"http://127.0.0.1:{closed_port()}")
        with self.assertRaises(TrigraspUnavailable) as caught:
            client.grasps(TINY_PNG)
        self.assertIsInstance(caught.exception, ConnectionError)
        self.assertIn("cannot be reached", str(caught.exception))
        with self.assertRaises(TrigraspUnavailable):
            client.model()
        self.assertFalse(client.health())
        self.assertFalse(client.ready())

    def test_timeout(self):
        with FakeServer([json_reply(200, DETECTION, delay=0.6)]) as server:
            with self.assertRaises(TrigraspUnavailable) as caught:
                Client(server.url, timeout=0.1).grasps(TINY_PNG)
        self.assertIn("timed out", str(caught.exception))


class RequestTest(unittest.TestCase):
    def test_bearer_header(self):
        with FakeServer([json_reply(200, DETECTION)]) as server:
            Client(server.url, api_key="s3cret").grasps(TINY_PNG)
            Client(server.url).grasps(TINY_PNG)
            Client(server.url, api_key="s3cret").model()
        with_key, without_key, model = server.requests
        self.assertEqual(with_key.headers.get("authorization"), "Bearer s3cret")
        self.assertNotIn("authorization", without_key.headers)
        self.assertEqual(model.headers.get("authorization"), "Bearer s3cret")
        self.assertTrue(with_key.headers["user-agent"].startswith("trigrasp-client/0.1.0"))

    def test_query(self):
        with FakeServer([json_reply(200, DETECTION)]) as server:
            client = Client(server.url + "/")
            client.grasps(TINY_PNG, top_k=3, min_confidence=0.2, roi=(145, 65, 351, 351), base=40)
            client.grasps(TINY_PNG, roi="145, 65, 351, 351")
            client.grasps(TINY_PNG)
        full, roi_text, plain = server.requests
        self.assertEqual(full.method, "POST")
        self.assertEqual(full.path, "/v1/grasps")
        self.assertEqual(
            full.query,
            {
                "top_k": ["3"],
                "min_confidence": ["0.2"],
                "roi": ["145,65,351,351"],
                "base": ["40.0"],
            },
        )
        self.assertEqual(roi_text.query, {"roi": ["145,65,351,351"]})
        self.assertEqual(plain.query, {})
        with self.assertRaises(TypeError):
            Client(server.url).grasps(TINY_PNG, top_k=2.5)
        with self.assertRaises(ValueError):
            Client(server.url).grasps(TINY_PNG, roi=(1, 2, 3))

    def test_image_kinds(self):
        with (
            tempfile.TemporaryDirectory() as tmp,
            FakeServer([json_reply(200, DETECTION)]) as server,
        ):
            path = os.path.join(tmp, "frame.png")
            with open(path, "wb") as f:
                f.write(TINY_PNG)
            client = Client(server.url)
            client.grasps(path)
            client.grasps(Path(path))
            client.grasps(bytearray(TINY_PNG))
            client.grasps(io.BytesIO(TINY_PNG))
            client.grasps(TINY_JPEG)
            client.grasps(b"neither")
            with self.assertRaises(TypeError):
                client.grasps(12)
        kinds = [r.headers["content-type"] for r in server.requests]
        self.assertEqual(kinds, ["image/png"] * 4 + ["image/jpeg", "application/octet-stream"])
        self.assertTrue(all(r.body == TINY_PNG for r in server.requests[:4]))

    def test_overlay_and_json_endpoints(self):
        def route(request):
            if request.path == "/v1/grasps/overlay":
                return Reply(200, TINY_PNG, (("Content-Type", "image/png"), ("x-grasp-count", "1")))
            if request.path == "/v1/model":
                return json_reply(200, {"model_id": "m", "workers": 1})
            if request.path == "/v1/latency":
                return json_reply(200, {"window": 8, "stages": {}})
            if request.path in ("/health/live", "/health/ready"):
                return json_reply(200, {"status": "ready"})
            return error_reply(404, "not_found", request.path)

        with FakeServer(route) as server:
            client = Client(server.url)
            self.assertEqual(client.overlay(TINY_PNG, top_k=1), TINY_PNG)
            self.assertEqual(client.model(), {"model_id": "m", "workers": 1})
            self.assertEqual(client.latency()["window"], 8)
            self.assertTrue(client.health())
            self.assertTrue(client.ready())
            self.assertTrue(client.wait_ready(timeout=1))
        self.assertEqual(server.requests[0].query, {"top_k": ["1"]})
        self.assertEqual(
            [r.path for r in server.requests],
            [
                "/v1/grasps/overlay",
                "/v1/model",
                "/v1/latency",
                "/health/live",
                "/health/ready",
                "/health/ready",
            ],
        )

    def test_bad_url(self):
        for url in ("127.0.0.1:8080", "ftp://host", "http://"):
            with self.assertRaises(ValueError):
                Client(url)


class ParseTest(unittest.TestCase):
    def test_typed_answer(self):
        with FakeServer([json_reply(200, DETECTION, ("x-request-id", "r-7"))]) as server:
            d = Client(server.url).grasps(TINY_PNG)
        self.assertIsInstance(d, Detection)
        self.assertEqual((d.image.width, d.image.height), (640, 480))
        self.assertEqual(d.roi, (80, 0, 480, 480))
        self.assertEqual(d.model, "gnac-mbv2-aspp1369-v3")
        self.assertEqual(d.timings.inference, 60.9)
        self.assertEqual(d.request_id, "r-7")
        g = d.best
        self.assertIsInstance(g, Grasp)
        self.assertEqual(
            (g.x, g.y, g.theta_deg, g.confidence), (275.5714, 281.2857, 344.0792, 0.75273526)
        )
        self.assertEqual(g.apex, (255.6043, 275.5901))
        self.assertEqual(g.fingers, ((283.78244, 328.19455), (307.2946, 245.76811)))
        self.assertIsNone(g.spatial)
        self.assertEqual(d.raw, DETECTION)

    def test_spatial_fields_are_typed(self):
        pose = {
            "position": [0.1, -0.02, 0.61],
            "quaternion": [0, 0, 0.2, 0.98],
            "rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
        }
        frame = {
            "center": [0.1, -0.02, 0.61],
            "apex": [0.08, -0.02, 0.61],
            "fingers": [[0.12, -0.03, 0.61], [0.12, -0.01, 0.61]],
            "approach": [0, 0, 1],
            "normal": [0, 0, -1],
            "pose": pose,
        }
        spatial = {
            "feasible": False,
            "flags": {
                "no_valid_depth": False,
                "depth_unreliable": True,
                "opening_out_of_range": False,
                "finger_collision": False,
            },
            "depth_m": 0.61,
            "depth_spread_m": 0.004,
            "holes": 0.1,
            "opening_m": 0.04,
            "base_m": 0.02,
            "camera": frame,
            "future_field": 1,
        }
        later = copy.deepcopy(DETECTION)
        later["grasps"][0]["spatial"] = spatial
        later["grasps"][0]["scale"] = 0.67
        later["grasps"][1]["spatial"] = {
            "feasible": False,
            "flags": {"no_valid_depth": True},
            "depth_m": None,
            "camera": None,
        }
        d = Detection.from_json(later)
        s0 = d.grasps[0].spatial
        self.assertIsInstance(s0, Spatial)
        self.assertEqual((s0.feasible, s0.flags.depth_unreliable, s0.depth_m), (False, True, 0.61))
        self.assertEqual(s0.camera.fingers[1], (0.12, -0.01, 0.61))
        self.assertEqual(s0.camera.pose.quaternion, (0.0, 0.0, 0.2, 0.98))
        self.assertIsNone(s0.base_frame)
        self.assertEqual(s0.raw["future_field"], 1)
        self.assertEqual(d.grasps[0].scale, 0.67)
        s1 = d.grasps[1].spatial
        self.assertTrue(s1.flags.no_valid_depth)
        self.assertIsNone(s1.depth_m)
        self.assertIsNone(s1.camera)
        self.assertIsNone(d.grasps[1].scale)
        bad = copy.deepcopy(later)
        bad["grasps"][0]["spatial"]["camera"]["apex"] = [1, 2]
        with self.assertRaises(ValueError):
            Detection.from_json(bad)

    def test_unknown_fields_are_kept(self):
        later = copy.deepcopy(DETECTION)
        later["grasps"][0]["rank"] = 1
        later["camera"] = {"frame": "base"}
        later["timings_ms"]["spatial"] = 2.5
        d = Detection.from_json(later)
        self.assertEqual(d.grasps[0].raw["rank"], 1)
        self.assertIsNone(d.grasps[1].spatial)
        self.assertEqual(d.raw["camera"], {"frame": "base"})
        self.assertEqual(d.timings.extra, {"spatial": 2.5})
        self.assertEqual(d.timings.total, 66.7)
        no_timings = copy.deepcopy(DETECTION)
        del no_timings["timings_ms"]
        self.assertIsNone(Detection.from_json(no_timings).timings.total)


class PngTest(unittest.TestCase):
    def test_encode_png_standard_library(self):
        width, height = 5, 3
        rgb = bytes(v for y in range(height) for x in range(width) for v in (x * 40, y * 80, 7))
        data = encode_png(width, height, rgb)
        self.assertEqual(png_size(data), (5, 3))
        chunks = png_chunks(data)
        self.assertEqual([k for k, _ in chunks], [b"IHDR", b"IDAT", b"IEND"])
        self.assertEqual(struct.unpack(">IIBBBBB", chunks[0][1]), (5, 3, 8, 2, 0, 0, 0))
        rows = zlib.decompress(chunks[1][1])
        self.assertEqual(rows, b"".join(b"\x00" + rgb[r * 15 : (r + 1) * 15] for r in range(3)))
        with self.assertRaises(ValueError):
            encode_png(5, 3, rgb[:-1])
        with self.assertRaises(ValueError):
            png_size(b"GIF89a" + b"\x00" * 30)

    @unittest.skipIf(
        numpy is None,
        "numpy is not installed (optional extra: pip install "
        "'trigrasp-client[numpy]'): the array-to-PNG test did NOT run",
    )
    def test_array_is_sent_as_png(self):
        height, width = 7, 5
        a = numpy.zeros((height, width, 3), dtype=numpy.uint8)
        a[..., 0] = numpy.arange(width, dtype=numpy.uint8)[None, :] * 50
        a[..., 1] = numpy.arange(height, dtype=numpy.uint8)[:, None] * 30
        a[2, 3] = (1, 2, 3)
        with FakeServer([json_reply(200, DETECTION)]) as server:
            Client(server.url).grasps(a)
            Client(server.url).grasps(a[:, ::-1])  # a view, not contiguous
        sent, flipped = server.requests
        self.assertEqual(sent.headers["content-type"], "image/png")
        self.assertEqual(sent.body[:8], b"\x89PNG\r\n\x1a\n")
        self.assertEqual(png_size(sent.body), (width, height))
        chunks = png_chunks(sent.body)
        self.assertEqual(chunks[0][0], b"IHDR")
        rows = zlib.decompress(b"".join(p for k, p in chunks if k == b"IDAT"))
        stride = 1 + width * 3
        pixels = b"".join(rows[r * stride + 1 : (r + 1) * stride] for r in range(height))
        self.assertEqual(pixels, a.tobytes())
        self.assertEqual(
            flipped.body, encode_png(width, height, numpy.ascontiguousarray(a[:, ::-1]).tobytes())
        )
        with self.assertRaises(TypeError):
            Client(server.url).grasps(a.astype(numpy.float32))
        with self.assertRaises(ValueError):
            Client(server.url).grasps(a[..., 0])

    def test_numpy_is_not_imported_without_an_array(self):
        code = (
            "import sys\n"
            "from trigrasp_client import Client, encode_png\n"
            "from trigrasp_client._client import _image_body\n"
            "_image_body(encode_png(1, 1, b'abc'))\n"
            "Client('http://127.0.0.1:9')\n"
            "print('numpy' in sys.modules)\n"
        )
        out = subprocess.run(
            [sys.executable, "-c", code],
            capture_output=True,
            text=True,
            check=True,
            env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)},
        )
        self.assertEqual(out.stdout.strip(), "False")


if __name__ == "__main__":
    unittest.main(verbosity=2)
