"""A tiny scripted HTTP server on 127.0.0.1 for the unit tests (standard library only)."""

from __future__ import annotations

import json
import threading
import time
import urllib.parse
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Callable, Dict, List, Tuple, Union


@dataclass
class Recorded:
    method: str
    path: str
    query: Dict[str, List[str]]
    headers: Dict[str, str]  # lower-case names
    body: bytes


@dataclass
class Reply:
    status: int = 200
    body: bytes = b""
    headers: Tuple[Tuple[str, str], ...] = ()
    delay: float = 0.0  # seconds to wait before answering


def json_reply(status: int, obj, *headers: Tuple[str, str], delay: float = 0.0) -> Reply:
    return Reply(
        status,
        json.dumps(obj).encode(),
        (("Content-Type", "application/json"),) + tuple(headers),
        delay,
    )


def error_reply(status: int, code: str, message: str, *headers: Tuple[str, str]) -> Reply:
    return json_reply(status, {"error": {"code": code, "message": message}}, *headers)


Script = Union[List[Reply], Callable[[Recorded], Reply]]


class _Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"

    def _handle(self) -> None:
        length = int(self.headers.get("Content-Length") or 0)
        body = self.rfile.read(length) if length else b""
        split = urllib.parse.urlsplit(self.path)
        recorded = Recorded(
            self.command,
            split.path,
            urllib.parse.parse_qs(split.query, keep_blank_values=True),
            {k.lower(): v for k, v in self.headers.items()},
            body,
        )
        reply = self.server.fake._next(recorded)  # type: ignore[attr-defined]
        if reply.delay:
            time.sleep(reply.delay)
        self.send_response(reply.status)
        for name, value in reply.headers:
            self.send_header(name, value)
        self.send_header("Content-Length", str(len(reply.body)))
        self.end_headers()
        self.wfile.write(reply.body)

    do_GET = do_POST = _handle

    def log_message(self, *args) -> None:  # quiet
        pass


class _Server(ThreadingHTTPServer):
    daemon_threads = True

    def handle_error(self, request, client_address) -> None:  # a client that hung up early
        pass


class FakeServer:
    """Answers from ``script``: a list of replies given in turn (the last one repeats), or a
    function of the request. Every request is kept in ``requests``."""

    def __init__(self, script: Script) -> None:
        self.script = script
        self.requests: List[Recorded] = []
        self._lock = threading.Lock()
        self._server = _Server(("127.0.0.1", 0), _Handler)
        self._server.fake = self  # type: ignore[attr-defined]
        self._thread = threading.Thread(
            target=self._server.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True
        )

    @property
    def url(self) -> str:
        host, port = self._server.server_address[:2]
        return f"http://{host}:{port}"

    def _next(self, recorded: Recorded) -> Reply:
        with self._lock:
            self.requests.append(recorded)
            if callable(self.script):
                return self.script(recorded)
            if len(self.script) > 1:
                return self.script.pop(0)
            return self.script[0]

    def __enter__(self) -> "FakeServer":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._server.shutdown()
        self._server.server_close()
        self._thread.join(5)
