"""Schemathesis hooks of tests/schemathesis/run.sh: an explicit example of a real PNG that must get 200.

Generated image bodies are never decodable images, so without it no request of the run reaches the
model (every one is a 4xx, which the schema allows). This module, loaded through SCHEMATHESIS_HOOKS:

- serves the PNG named by TRIGRASP_SCHEMATHESIS_PNG (run.sh: a real Cornell frame) on a loopback port
  of its own, and adds it to the served /openapi.json as a named example of the `image/png` body of
  `POST /v1/grasps` (detectGrasps), by `externalValue` (an Example Object cannot hold binary bytes;
  Schemathesis fetches an external one and sends it as the body, in its examples phase);
- registers the check `real_png_gets_200`: every request that sends exactly those bytes as an
  `image/png` body must be answered 200 with the grasps JSON, and the run fails if none was sent.

Schemathesis sends a body example together with an example (or the default) of every parameter
that has one, in one request. The `depth_size` example (640x480) goes with a multipart depth part,
so with a raw PNG it is refused 422 missing_depth, rightly; its example is therefore left out of
this one operation (POST /v1/grasps/overlay, with the same parameters, keeps it and sends it), and
the real PNG goes with the other examples and defaults (top_k, min_confidence, roi, scales,
reject_infeasible).
"""

from __future__ import annotations

import http.server
import os
import threading

import schemathesis

PNG_PATH = os.environ["TRIGRASP_SCHEMATHESIS_PNG"]
with open(PNG_PATH, "rb") as _file:
    PNG = _file.read()
assert PNG.startswith(b"\x89PNG\r\n\x1a\n"), f"{PNG_PATH} is not a PNG"
# The size its IHDR chunk declares, which the answer must report.
SIZE = {"width": int.from_bytes(PNG[16:20], "big"), "height": int.from_bytes(PNG[20:24], "big")}

OPERATION = ("/v1/grasps", "post")
EXAMPLE_NAME = "cornell-frame"


class _PngHandler(http.server.BaseHTTPRequestHandler):
    def do_GET(self) -> None:  # noqa: N802 (the stdlib's name)
        self.send_response(200)
        self.send_header("Content-Type", "image/png")
        self.send_header("Content-Length", str(len(PNG)))
        self.end_headers()
        self.wfile.write(PNG)

    def log_message(self, format: str, *args: object) -> None:  # noqa: A002
        pass


_server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _PngHandler)
threading.Thread(target=_server.serve_forever, daemon=True).start()
PNG_URL = f"http://127.0.0.1:{_server.server_address[1]}/{os.path.basename(PNG_PATH)}"


@schemathesis.hook
def before_load_schema(context, raw_schema) -> None:
    path, method = OPERATION
    operation = raw_schema["paths"][path][method]
    content = operation["requestBody"]["content"]["image/png"]
    content.setdefault("examples", {})[EXAMPLE_NAME] = {
        "summary": "A real camera frame (a Cornell RGB PNG): must get 200",
        "externalValue": PNG_URL,
    }
    (depth_size,) = [p for p in operation["parameters"] if p.get("name") == "depth_size"]
    depth_size.pop("example", None)
    depth_size.pop("examples", None)


def _is_the_example(case) -> bool:
    return (
        (case.path, case.method.lower()) == OPERATION
        and case.media_type == "image/png"
        and isinstance(case.body, bytes)
        and case.body == PNG
    )


@schemathesis.check
class real_png_gets_200:  # noqa: N801 (the check's name in the report)
    """The real PNG example of detectGrasps is sent, and every time gets 200 with the grasps JSON."""

    def __init__(self) -> None:
        self.sent = set()

    def after_response(self, ctx, response, case) -> bool | None:
        if not _is_the_example(case):
            return None
        self.sent.add((tuple(sorted(case.query.items())) if case.query else (), response.status_code))
        if response.status_code != 200:
            raise AssertionError(
                f"the real PNG example ({PNG_PATH}, query {case.query}) got {response.status_code}, "
                f"not 200: {response.text[:300]}"
            )
        body = response.json()
        if not isinstance(body.get("grasps"), list) or body.get("image") != SIZE:
            raise AssertionError(f"the real PNG example's answer is not its grasps: {response.text[:300]}")
        return True

    def after_run(self, ctx) -> None:
        if not self.sent:
            raise AssertionError(
                "the real PNG example of POST /v1/grasps was never sent "
                "(the examples phase did not run it)"
            )
        statuses = sorted({status for _, status in self.sent})
        print(f"real_png_gets_200: the real PNG example was sent {len(self.sent)} way(s), answered {statuses}")
