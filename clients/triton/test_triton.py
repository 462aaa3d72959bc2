"""Triton's own client (``tritonclient`` from PyPI) against a live trigrasp server, over the KServe
v2 HTTP/REST and gRPC protocols: health, server and model metadata, and inference of a real
Cornell frame, whose grasps must equal those of trigrasp's own ``POST /v1/grasps`` for the same
frame and options. Run by ``clients/triton/run-tests.sh``, which starts the server and sets:

    TRIGRASP_URL        http://127.0.0.1:PORT  (the HTTP service: /v1 and /v2)
    TRIGRASP_GRPC       127.0.0.1:PORT         (the gRPC service, --grpc-addr)
    TRIGRASP_FRAME      a Cornell frame (PNG)

Exits non-zero on the first failed check.
"""

import json
import os
import sys
import urllib.request

import numpy as np
import tritonclient.grpc as grpcclient
import tritonclient.http as httpclient
from PIL import Image
from tritonclient.utils import InferenceServerException

URL = os.environ["TRIGRASP_URL"]
GRPC = os.environ["TRIGRASP_GRPC"]
FRAME = os.environ["TRIGRASP_FRAME"]
OPTIONS = {"min_confidence": 0.0, "top_k": 5}
MODEL = "trigrasp"


def v1_grasps(png):
    """[N, 6] float32 (x, y, theta, w, d, confidence) from POST /v1/grasps with OPTIONS."""
    query = "&".join(f"{k}={v}" for k, v in OPTIONS.items())
    request = urllib.request.Request(
        f"{URL}/v1/grasps?{query}", data=png, headers={"Content-Type": "image/png"}
    )
    with urllib.request.urlopen(request, timeout=60) as answer:
        body = json.load(answer)
    keys = ("x", "y", "theta", "w", "d", "confidence")
    return np.array([[g[k] for k in keys] for g in body["grasps"]], dtype=np.float32).reshape(-1, 6), body


def check(condition, what):
    if not condition:
        raise AssertionError(what)
    print(f"   ok: {what}")


def run(name, module, client, png, pixels, expected, v1_body):
    print(f"== tritonclient.{name}")
    check(client.is_server_live(), f"{name}: server live")
    check(client.is_server_ready(), f"{name}: server ready")
    check(client.is_model_ready(MODEL), f"{name}: model {MODEL!r} ready")
    check(client.is_model_ready("gnac"), f"{name}: alias 'gnac' ready")
    as_json = {"as_json": True} if name == "grpc" else {}
    server = client.get_server_metadata(**as_json)
    check(server["name"] == "trigrasp", f"{name}: server metadata names trigrasp ({server})")
    model = client.get_model_metadata(MODEL, **as_json)
    inputs = [(t["name"], t["datatype"]) for t in model["inputs"]]
    outputs = [t["name"] for t in model["outputs"]]
    check(inputs == [("image", "BYTES")], f"{name}: model input image BYTES ({inputs})")
    check(outputs == ["grasps", "fingers", "detection_json"], f"{name}: model outputs {outputs}")
    try:
        client.get_model_metadata("resnet50")
        check(False, f"{name}: an unknown model is refused")
    except InferenceServerException as e:
        check("resnet50" in str(e), f"{name}: an unknown model is refused ({e})")

    # The encoded frame as a BYTES tensor.
    image = module.InferInput("image", [1], "BYTES")
    image.set_data_from_numpy(np.array([png], dtype=np.object_))
    result = client.infer(MODEL, [image], parameters=OPTIONS)
    grasps = result.as_numpy("grasps")
    fingers = result.as_numpy("fingers")
    check(grasps.dtype == np.float32 and grasps.shape == expected.shape,
          f"{name}: grasps FP32 {grasps.shape}")
    check(np.array_equal(grasps, expected), f"{name}: BYTES grasps equal POST /v1/grasps's")
    v1_fingers = np.array(
        [[g["apex"], g["fingers"][0], g["fingers"][1]] for g in v1_body["grasps"]], dtype=np.float32
    ).reshape(-1, 3, 2)
    check(np.array_equal(fingers, v1_fingers), f"{name}: fingers equal /v1's apex and fingers")

    # The decoded pixels as a UINT8 [H, W, 3] tensor, asking for the JSON output too.
    image = module.InferInput("image", list(pixels.shape), "UINT8")
    image.set_data_from_numpy(pixels)
    wanted = [module.InferRequestedOutput("grasps"), module.InferRequestedOutput("detection_json")]
    result = client.infer(MODEL, [image], outputs=wanted, parameters=OPTIONS, request_id="frame-1")
    check(np.array_equal(result.as_numpy("grasps"), expected),
          f"{name}: UINT8 grasps equal POST /v1/grasps's")
    detection = json.loads(result.as_numpy("detection_json")[0])
    check(len(detection["grasps"]) == len(expected)
          and detection["image"] == v1_body["image"],
          f"{name}: detection_json is the /v1 answer ({len(detection['grasps'])} grasps)")

    # A bad parameter: the /v1 check and message.
    image = module.InferInput("image", [1], "BYTES")
    image.set_data_from_numpy(np.array([png], dtype=np.object_))
    try:
        client.infer(MODEL, [image], parameters={"top_k": 0})
        check(False, f"{name}: top_k=0 is refused")
    except InferenceServerException as e:
        check("top_k" in str(e), f"{name}: top_k=0 is refused ({e.message()})")


def main():
    with open(FRAME, "rb") as f:
        png = f.read()
    pixels = np.asarray(Image.open(FRAME).convert("RGB"), dtype=np.uint8)
    expected, v1_body = v1_grasps(png)
    print(f"== POST /v1/grasps: {len(expected)} grasps for {os.path.basename(FRAME)} {pixels.shape}")
    check(len(expected) > 0, "the frame has grasps to compare")
    http = httpclient.InferenceServerClient(URL.split("://", 1)[1], network_timeout=120.0)
    run("http", httpclient, http, png, pixels, expected, v1_body)
    grpc = grpcclient.InferenceServerClient(GRPC)
    run("grpc", grpcclient, grpc, png, pixels, expected, v1_body)
    print("== tritonclient: every check passed")


if __name__ == "__main__":
    try:
        main()
    except AssertionError as e:
        print(f"FAIL: {e}", file=sys.stderr)
        sys.exit(1)
