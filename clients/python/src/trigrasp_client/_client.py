"""The HTTP client (``urllib.request`` only)."""

from __future__ import annotations

import email.utils
import http.client
import json
import operator
import os
import socket
import time
import urllib.error
import urllib.parse
import urllib.request
from datetime import datetime, timezone
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple, Union

from ._errors import TrigraspError, TrigraspUnavailable
from ._models import Detection
from ._png import (
    PNG_SIGNATURE,
    array_to_depth_png,
    array_to_png,
    content_type,
    depth_content_type,
    is_array,
)

__all__ = ["Client"]

VERSION = "0.1.0"
USER_AGENT = f"trigrasp-client/{VERSION} (python urllib)"

# What ``image`` may be: a path, the encoded bytes, a binary file object, or an HxWx3 uint8 array.
Image = Union[str, "os.PathLike[str]", bytes, bytearray, memoryview, Any]
Roi = Union[str, Sequence[int]]
# What ``depth`` may be: a path, the file's bytes (16-bit PNG or TIFF, float TIFF), a binary file
# object, or an HxW uint16 array (sent as a 16-bit PNG).
Depth = Union[str, "os.PathLike[str]", bytes, bytearray, memoryview, Any]
# What ``camera`` may be: the description as a dict, as JSON text, or a path to a JSON file.
Camera = Union[Mapping[str, Any], str, "os.PathLike[str]", bytes]


def _retry_after(value: Optional[str]) -> Optional[float]:
    """``Retry-After`` in seconds: delta-seconds, or an HTTP date turned into seconds from now."""
    if value is None:
        return None
    value = value.strip()
    try:
        seconds = float(value)
    except ValueError:
        try:
            when = email.utils.parsedate_to_datetime(value)
        except (TypeError, ValueError, IndexError):
            return None
        if when.tzinfo is None:
            when = when.replace(tzinfo=timezone.utc)
        seconds = (when - datetime.now(timezone.utc)).total_seconds()
    if seconds != seconds:  # NaN
        return None
    return max(0.0, seconds)


def _error(status: int, headers: Any, body: bytes) -> TrigraspError:
    """The error an answer stands for, from its ``{"error": {"code", "message"}}`` body."""
    retry_after = _retry_after(headers.get("Retry-After")) if headers is not None else None
    request_id = headers.get("x-request-id") if headers is not None else None
    try:
        err = json.loads(body.decode("utf-8"))["error"]
        code, message = err["code"], err["message"]
        if not isinstance(code, str) or not isinstance(message, str):
            raise TypeError
    except (ValueError, KeyError, TypeError, UnicodeDecodeError):
        kind = headers.get("Content-Type", "no content type") if headers is not None else "?"
        excerpt = body[:200].decode("utf-8", "replace").strip()
        message = f"the answer is not trigrasp error JSON ({kind}, {len(body)} bytes" + (
            f": {excerpt!r})" if excerpt else ")"
        )
        return TrigraspError(status, None, message, retry_after, request_id)
    return TrigraspError(status, code, message, retry_after, request_id)


def _image_body(image: Image) -> Tuple[bytes, str]:
    """The request body for ``image`` and its Content-Type."""
    if isinstance(image, (bytes, bytearray, memoryview)):
        data = bytes(image)
    elif isinstance(image, (str, os.PathLike)):
        with open(image, "rb") as f:
            data = f.read()
    elif is_array(image):
        data = array_to_png(image)
    elif hasattr(image, "read"):
        data = image.read()
        if not isinstance(data, (bytes, bytearray)):
            raise TypeError("a file object must be opened in binary mode ('rb')")
        data = bytes(data)
    else:
        raise TypeError(
            "image must be a path, bytes, a binary file object or an HxWx3 uint8 array, "
            f"not {type(image).__name__}"
        )
    return data, content_type(data)


def _read(value: Any, what: str) -> bytes:
    """The bytes of a path, bytes-like or binary file object."""
    if isinstance(value, (bytes, bytearray, memoryview)):
        return bytes(value)
    if isinstance(value, (str, os.PathLike)):
        with open(value, "rb") as f:
            return f.read()
    if hasattr(value, "read"):
        data = value.read()
        if not isinstance(data, (bytes, bytearray)):
            raise TypeError(f"a {what} file object must be opened in binary mode ('rb')")
        return bytes(data)
    raise TypeError(f"{what} must be a path, bytes or a binary file object, not {type(value).__name__}")


def _depth_body(depth: Depth) -> Tuple[bytes, str]:
    """The ``depth`` part and its Content-Type."""
    data = array_to_depth_png(depth) if is_array(depth) else _read(depth, "depth")
    return data, depth_content_type(data)


def _camera_json(camera: Camera) -> bytes:
    """The ``camera`` part: a dict as JSON, JSON text as is, or a JSON file's bytes."""
    if isinstance(camera, Mapping):
        return json.dumps(camera).encode("utf-8")
    if isinstance(camera, str) and camera.lstrip().startswith("{"):
        return camera.encode("utf-8")
    if isinstance(camera, (bytes, bytearray)):
        return bytes(camera)
    if isinstance(camera, (str, os.PathLike)):
        with open(camera, "rb") as f:
            return f.read()
    raise TypeError(
        f"camera must be a dict, JSON text or a path to a JSON file, not {type(camera).__name__}"
    )


def _multipart(parts: Sequence[Tuple[str, str, str, bytes]]) -> Tuple[bytes, str]:
    """A ``multipart/form-data`` body of ``(name, filename, content type, bytes)`` parts and its
    Content-Type."""
    boundary = "trigrasp-" + os.urandom(12).hex()
    chunks = []
    for name, filename, kind, data in parts:
        chunks.append(
            f'--{boundary}\r\nContent-Disposition: form-data; name="{name}"; '
            f'filename="{filename}"\r\nContent-Type: {kind}\r\n\r\n'.encode("ascii")
        )
        chunks += [data, b"\r\n"]
    chunks.append(f"--{boundary}--\r\n".encode("ascii"))
    return b"".join(chunks), f"multipart/form-data; boundary={boundary}"


def _grasp_body(
    image: Image, depth: Optional[Depth], camera: Optional[Camera]
) -> Tuple[bytes, str]:
    """The body of a grasp request: the image alone, or with depth a multipart form of the
    image, the depth and (when given) the camera."""
    data, kind = _image_body(image)
    if depth is None:
        if camera is not None:
            raise ValueError("camera goes with depth: pass depth=... too")
        return data, kind
    depth_data, depth_kind = _depth_body(depth)
    parts = [("image", "image", kind, data), ("depth", "depth", depth_kind, depth_data)]
    if camera is not None:
        parts.append(("camera", "camera.json", "application/json", _camera_json(camera)))
    return _multipart(parts)


def _query(
    top_k: Optional[int],
    min_confidence: Optional[float],
    roi: Optional[Roi],
    base: Optional[float],
    reject_infeasible: Optional[bool] = None,
) -> List[Tuple[str, str]]:
    query = []
    if top_k is not None:
        query.append(("top_k", str(operator.index(top_k))))
    if min_confidence is not None:
        query.append(("min_confidence", repr(float(min_confidence))))
    if roi is not None:
        if isinstance(roi, str):
            text = roi.replace(" ", "")
        else:
            values = [operator.index(v) for v in roi]
            if len(values) != 4:
                raise ValueError(f"roi must be (x, y, w, h), not {tuple(roi)!r}")
            text = ",".join(str(v) for v in values)
        query.append(("roi", text))
    if base is not None:
        query.append(("base", repr(float(base))))
    if reject_infeasible is not None:
        query.append(("reject_infeasible", "true" if reject_infeasible else "false"))
    return query


class Client:
    """A trigrasp server at ``url``.

    ``api_key`` is sent as ``Authorization: Bearer <key>``; ``timeout`` (seconds) bounds each
    attempt. A 503 answer (queue full, overloaded, not ready, timed out) is retried up to
    ``retries`` times, each after the answer's ``Retry-After`` seconds (1 s without one),
    capped at ``max_retry_wait``; then its ``TrigraspError`` is raised.
    """

    def __init__(
        self,
        url: str = "http://127.0.0.1:8080",
        api_key: Optional[str] = None,
        timeout: float = 30.0,
        retries: int = 3,
        max_retry_wait: float = 10.0,
    ) -> None:
        parts = urllib.parse.urlsplit(url)
        if parts.scheme not in ("http", "https") or not parts.netloc:
            raise ValueError(f"url must be http://host:port or https://..., not {url!r}")
        if retries < 0:
            raise ValueError(f"retries must be 0 or more, not {retries}")
        self.url = url.rstrip("/")
        self.api_key = api_key
        self.timeout = float(timeout)
        self.retries = int(retries)
        self.max_retry_wait = float(max_retry_wait)
        self._opener = urllib.request.build_opener()

    def __repr__(self) -> str:
        return f"Client({self.url!r})"

    # -- transport ---------------------------------------------------------------------------

    def _request(
        self,
        method: str,
        path: str,
        *,
        query: Optional[List[Tuple[str, str]]] = None,
        body: Optional[bytes] = None,
        headers: Optional[Mapping[str, str]] = None,
        retry: bool = True,
    ) -> Tuple[int, Any, bytes]:
        """(status, headers, body) of a 2xx answer; raises for anything else."""
        url = self.url + path
        if query:
            url += "?" + urllib.parse.urlencode(query, safe=",")
        send = {"User-Agent": USER_AGENT}
        if self.api_key is not None:
            send["Authorization"] = f"Bearer {self.api_key}"
        send.update(headers or {})
        attempt = 0
        while True:
            request = urllib.request.Request(url, data=body, method=method, headers=send)
            try:
                with self._opener.open(request, timeout=self.timeout) as answer:
                    return answer.status, answer.headers, answer.read()
            except urllib.error.HTTPError as e:
                try:
                    data = e.read()
                except (OSError, http.client.HTTPException):
                    data = b""
                finally:
                    e.close()
                err = _error(e.code, e.headers, data)
                if e.code == 503 and retry and attempt < self.retries:
                    attempt += 1
                    wait = err.retry_after if err.retry_after is not None else 1.0
                    time.sleep(min(wait, self.max_retry_wait))
                    continue
                raise err from None
            except urllib.error.URLError as e:
                reason = e.reason
                raise TrigraspUnavailable(self.url, str(reason)) from e
            except (OSError, http.client.HTTPException) as e:
                kind = (
                    "timed out"
                    if isinstance(e, (TimeoutError, socket.timeout))
                    else type(e).__name__
                )
                raise TrigraspUnavailable(self.url, f"{kind}: {e}".rstrip(": ")) from e

    def _json(self, path: str) -> Dict[str, Any]:
        status, headers, data = self._request("GET", path, headers={"Accept": "application/json"})
        obj = _decode_json(status, headers, data)
        if not isinstance(obj, dict):
            raise TrigraspError(
                status,
                "invalid_response",
                f"expected a JSON object, got {type(obj).__name__}",
                None,
                headers.get("x-request-id"),
            )
        return obj

    def _post_image(
        self, path: str, accept: str, body: Tuple[bytes, str], query: List[Tuple[str, str]]
    ) -> Tuple[int, Any, bytes]:
        """POSTs an image body (``(bytes, content type)`` of :func:`_grasp_body`) to ``path``."""
        data, kind = body
        return self._request(
            "POST", path, query=query, body=data, headers={"Content-Type": kind, "Accept": accept}
        )

    # -- endpoints ---------------------------------------------------------------------------

    def grasps(
        self,
        image: Image,
        *,
        top_k: Optional[int] = None,
        min_confidence: Optional[float] = None,
        roi: Optional[Roi] = None,
        base: Optional[float] = None,
        depth: Optional[Depth] = None,
        camera: Optional[Camera] = None,
        reject_infeasible: Optional[bool] = None,
    ) -> Detection:
        """The grasps in ``image``, best first (``POST /v1/grasps``).

        ``image``: a path, PNG or JPEG bytes, a binary file object, or an HxWx3 ``uint8`` RGB
        array (sent as PNG). ``top_k`` (1-100, server default 5), ``min_confidence`` ([0, 1],
        default 0.1), ``roi`` ``(x, y, w, h)`` or ``"x,y,w,h"`` (default the centred square),
        ``base`` (d in pixels, default the model's).

        Grasps in metres: ``depth`` aligned with the image (a path, the bytes of a 16-bit PNG or
        TIFF in the camera's ``depth_scale`` units or of a float TIFF in metres, a binary file
        object, or an HxW ``uint16`` array) and ``camera`` (``{"intrinsics": {"fx", "fy", "cx",
        "cy"}, "depth_scale", "camera_pose", "gripper"}`` as a dict, JSON text or a JSON file's
        path; omit it when the server has ``--camera-config``); every grasp then has
        ``spatial``. ``reject_infeasible=True`` drops the grasps that fail a gripper check.
        """
        status, headers, answer = self._post_image(
            "/v1/grasps",
            "application/json",
            _grasp_body(image, depth, camera),
            _query(top_k, min_confidence, roi, base, reject_infeasible),
        )
        obj = _decode_json(status, headers, answer)
        try:
            return Detection.from_json(obj, request_id=headers.get("x-request-id"))
        except ValueError as e:
            raise TrigraspError(
                status, "invalid_response", str(e), None, headers.get("x-request-id")
            ) from None

    def overlay(
        self,
        image: Image,
        *,
        top_k: Optional[int] = None,
        min_confidence: Optional[float] = None,
        roi: Optional[Roi] = None,
        base: Optional[float] = None,
        depth: Optional[Depth] = None,
        camera: Optional[Camera] = None,
        reject_infeasible: Optional[bool] = None,
    ) -> bytes:
        """PNG of ``image`` with the grasps drawn (``POST /v1/grasps/overlay``); same arguments
        as :meth:`grasps` (with depth, grasps failing a check are drawn dashed in red)."""
        status, headers, answer = self._post_image(
            "/v1/grasps/overlay",
            "image/png",
            _grasp_body(image, depth, camera),
            _query(top_k, min_confidence, roi, base, reject_infeasible),
        )
        if answer[:8] != PNG_SIGNATURE:
            raise TrigraspError(
                status,
                "invalid_response",
                f"expected a PNG, got {headers.get('Content-Type')} ({len(answer)} bytes)",
                None,
                headers.get("x-request-id"),
            )
        return answer

    def health(self) -> bool:
        """Liveness (``GET /health/live``): ``True`` when the process answers 200, ``False``
        otherwise, also when it cannot be reached."""
        return self._probe("/health/live")

    def ready(self) -> bool:
        """Readiness (``GET /health/ready``): ``True`` once the weights are loaded and warmed up;
        ``False`` while loading, draining or failed, and when the server cannot be reached.
        Never retried."""
        return self._probe("/health/ready")

    def wait_ready(self, timeout: float = 60.0, interval: float = 0.25) -> bool:
        """Polls :meth:`ready` until it is ``True`` (returns ``True``) or ``timeout`` seconds
        have passed (returns ``False``)."""
        deadline = time.monotonic() + timeout
        while True:
            if self.ready():
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(interval)

    def model(self) -> Dict[str, Any]:
        """The model served (``GET /v1/model``): configuration, weights id and file, model card
        and accuracy, backend, adapter, workers."""
        return self._json("/v1/model")

    def latency(self) -> Dict[str, Any]:
        """Recent latency per stage (``GET /v1/latency``): ``window`` and ``stages``, each
        with ``count``, ``p50_ms``, ``p90_ms``, ``p99_ms``, ``max_ms``."""
        return self._json("/v1/latency")

    def _probe(self, path: str) -> bool:
        try:
            status, _, _ = self._request("GET", path, retry=False)
        except (TrigraspError, TrigraspUnavailable):
            return False
        return status == 200


def _decode_json(status: int, headers: Any, data: bytes) -> Any:
    try:
        return json.loads(data.decode("utf-8"))
    except (ValueError, UnicodeDecodeError):
        excerpt = data[:200].decode("utf-8", "replace").strip()
        raise TrigraspError(
            status,
            "invalid_response",
            f"expected JSON, got {headers.get('Content-Type')} ({len(data)} bytes"
            + (f": {excerpt!r})" if excerpt else ")"),
            None,
            headers.get("x-request-id"),
        ) from None
