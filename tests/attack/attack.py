#!/usr/bin/env python3
"""The attack suite: a live `trigrasp serve` attacked from loopback, as a hostile or broken
network would (SPEC section 4). Standard library only.

    tests/attack/attack.py --binary target/debug/trigrasp [--only NAME ...] [--fuzz N]

Each scenario starts its own server (the small test model on the cpu backend, flags of the
scenario), attacks it, and asserts the documented answers and a live, responsive server after.
Scenarios: slowloris, descriptors (stalled connections past a lowered descriptor limit),
half_bodies, keepalive_503 (clients honouring Retry-After against a tiny queue), drain (SIGTERM
under load), corpus (bad inputs, truncated JPEGs included), protocol (malformed HTTP), fuzz
(seeded mutations of PNG/JPEG bodies). Exit status 0 only when every scenario passed.
bench/soak reuses this module for its longer runs.
"""

import argparse
import http.client
import io
import json
import os
import random
import re
import resource
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
TEST_WEIGHTS = REPO / "tests/golden/mbv2_aspp1246/weights.safetensors"
FRAMES = REPO.parent / "shared/data/cornell/unlabelled"


class Failure(AssertionError):
    pass


def check(condition, message):
    if not condition:
        raise Failure(message)


# ---------------------------------------------------------------- the server under attack

class Server:
    """`trigrasp serve` on a free loopback port; its stderr is kept (bounded) for the report."""

    def __init__(self, binary, *flags, weights=TEST_WEIGHTS, nofile=None, env=None):
        self.log = []
        environment = dict(os.environ, TRIGRASP_LOG_FORMAT="text", TRIGRASP_LOG="info")
        environment.update(env or {})
        def limits():
            if nofile:
                resource.setrlimit(resource.RLIMIT_NOFILE, (nofile, nofile))
        self.proc = subprocess.Popen(
            [str(binary), "serve", "--addr", "127.0.0.1:0", "--weights", str(weights),
             "--backend", "cpu", *map(str, flags)],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=environment,
            preexec_fn=limits, text=True, errors="replace")
        self.port = None
        found = threading.Event()
        def reader():
            for line in self.proc.stderr:
                if len(self.log) < 20000:
                    self.log.append(line.rstrip())
                m = re.search(r"listening addr=127\.0\.0\.1:(\d+)", line)
                if m and self.port is None:
                    self.port = int(m.group(1))
                    found.set()
        threading.Thread(target=reader, daemon=True).start()
        check(found.wait(60), "the server printed no 'listening' line: " + "\n".join(self.log[-20:]))
        deadline = time.time() + 120
        while time.time() < deadline:
            try:
                if get(self.port, "/health/ready").status == 200:
                    return
            except OSError:
                pass
            time.sleep(0.05)
        raise Failure("the server did not become ready")

    def rss_mb(self):
        with open(f"/proc/{self.proc.pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
        return float("nan")

    def alive(self):
        answer = get(self.port, "/health/live", timeout=5)
        check(answer.status == 200, f"/health/live answered {answer.status}")

    def stop(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


# ---------------------------------------------------------------- a small HTTP client

@dataclass
class Answer:
    status: int
    headers: dict
    body: bytes

    def json(self):
        return json.loads(self.body)

    def code(self):
        return self.json()["error"]["code"]


def read_answer(sock):
    """Reads one answer (Content-Length bodies) from a socket; raises on EOF before it."""
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = sock.recv(65536)
        if not chunk:
            raise ConnectionError(f"closed before an answer: {data[:200]!r}")
        data += chunk
    head, _, rest = data.partition(b"\r\n\r\n")
    lines = head.decode("latin-1").split("\r\n")
    status = int(lines[0].split()[1])
    headers = {}
    for line in lines[1:]:
        name, _, value = line.partition(":")
        headers[name.strip().lower()] = value.strip()
    length = int(headers.get("content-length", "0"))
    while len(rest) < length:
        chunk = sock.recv(65536)
        if not chunk:
            break
        rest += chunk
    return Answer(status, headers, rest[:length])


def request(port, method, path, headers=None, body=b"", timeout=30):
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=timeout)
    try:
        conn.request(method, path, body=body or None, headers=headers or {})
        r = conn.getresponse()
        return Answer(r.status, {k.lower(): v for k, v in r.getheaders()}, r.read())
    finally:
        conn.close()


def get(port, path, timeout=30):
    return request(port, "GET", path, timeout=timeout)


def post_image(port, body, content_type="image/png", path="/v1/grasps", timeout=30):
    return request(port, "POST", path, {"Content-Type": content_type}, body, timeout=timeout)


def raw(port, data, timeout=10):
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as s:
        s.sendall(data)
        return read_answer(s)


def assert_json_error(answer, status, code, what):
    check(answer.status == status, f"{what}: status {answer.status}, want {status}: {answer.body[:200]!r}")
    check(answer.headers.get("content-type", "").startswith("application/json"),
          f"{what}: not JSON: {answer.headers}")
    got = answer.code()
    check(got == code, f"{what}: code {got}, want {code}")


def frames():
    paths = sorted(FRAMES.glob("*.png"))
    check(len(paths) >= 2, f"no Cornell frames in {FRAMES}")
    return [p.read_bytes() for p in paths]


def jpeg_of(png):
    """A JPEG of a PNG frame, made by the service's own overlay? No: the frames are PNG; the
    JPEG is written by Pillow when available, else the test JPEGs of the repo."""
    try:
        from PIL import Image
    except ImportError:
        return None
    out = io.BytesIO()
    Image.open(io.BytesIO(png)).convert("RGB").save(out, "JPEG", quality=90)
    return out.getvalue()


def health_latencies(port, stop, out):
    """Samples /health/live latency (ms) on fresh connections until `stop` is set, from a
    process of its own (so that the attacking threads' share of the interpreter does not count
    as the server's latency)."""
    probe = subprocess.Popen([sys.executable, __file__, "--probe-port", str(port)],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    stop.wait()
    result, _ = probe.communicate("stop\n", timeout=30)
    out.extend(float(v) for v in result.split())


def probe_main(port):
    """The probing process: samples until a line arrives on stdin, then prints the latencies."""
    stop = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.readline(), stop.set()), daemon=True).start()
    latencies = []
    while not stop.is_set():
        t = time.perf_counter()
        try:
            a = get(port, "/health/live", timeout=5)
            latencies.append((time.perf_counter() - t) * 1e3 if a.status == 200 else float("inf"))
        except OSError:
            latencies.append(float("inf"))
        time.sleep(0.02)
    print(" ".join(f"{v:.3f}" for v in latencies))


def p99(values):
    if not values:
        return float("nan")
    values = sorted(values)
    return values[min(len(values) - 1, int(round(0.99 * (len(values) - 1))))]


def raise_own_descriptor_limit():
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft < hard:
        resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
    return resource.getrlimit(resource.RLIMIT_NOFILE)[0]


# ---------------------------------------------------------------- scenarios

@dataclass
class Report:
    lines: list = field(default_factory=list)

    def add(self, text):
        self.lines.append(text)
        print("   " + text, flush=True)


# The /health/live p99 bound the scenarios assert. CI's is loose (a debug build on a shared
# 2-core machine); bench/soak asserts the target, 50 ms, on the release build.
LATENCY_BOUND_MS = [250.0]


def slowloris(binary, report, connections=200, header_timeout_ms=1500):
    """Connections sending their headers a byte at a time: each is closed (408) within the
    header timeout, probes stay fast meanwhile, the server lives."""
    with Server(binary, "--header-timeout-ms", header_timeout_ms) as server:
        socks = []
        for _ in range(connections):
            s = socket.create_connection(("127.0.0.1", server.port))
            s.sendall(b"GET /health/live HTTP/1.1\r\nHost: x\r\n")
            socks.append(s)
        stop, lat = threading.Event(), []
        prober = threading.Thread(target=health_latencies, args=(server.port, stop, lat))
        prober.start()
        started = time.time()
        closed_at = {}
        while len(closed_at) < len(socks) and time.time() - started < header_timeout_ms / 1e3 + 5:
            for i, s in enumerate(socks):
                if i in closed_at:
                    continue
                try:
                    s.setblocking(False)
                    data = s.recv(4096)
                    if data == b"" or b"408" in data:
                        closed_at[i] = time.time() - started
                        continue
                except BlockingIOError:
                    pass
                except OSError:
                    closed_at[i] = time.time() - started
                    continue
                try:
                    s.send(b"X")
                except OSError:
                    closed_at[i] = time.time() - started
            time.sleep(0.1)
        stop.set()
        prober.join()
        for s in socks:
            s.close()
        check(len(closed_at) == connections, f"{connections - len(closed_at)} slowloris connections still open")
        slowest = max(closed_at.values())
        check(slowest < header_timeout_ms / 1e3 + 2, f"closed after {slowest:.1f} s")
        check(p99(lat) < LATENCY_BOUND_MS[0], f"/health/live p99 {p99(lat):.1f} ms during slowloris")
        server.alive()
        report.add(f"{connections} slowloris connections closed within {slowest:.2f} s "
                   f"(header timeout {header_timeout_ms} ms); /health/live p99 {p99(lat):.1f} ms "
                   f"over {len(lat)} probes")


def descriptors(binary, report, stalled=3000, nofile=512, hold_s=3.0):
    """Far more stalled connections than the server has descriptors: probes and grasp requests
    are still served (each new connection closes the oldest stalled one), RSS comes back."""
    own = raise_own_descriptor_limit()
    stalled = min(stalled, own - 200)
    png = frames()[0]
    with Server(binary, nofile=nofile) as server:
        rss_before = server.rss_mb()
        stop, lat = threading.Event(), []
        prober = threading.Thread(target=health_latencies, args=(server.port, stop, lat))
        prober.start()
        socks, failed_connects = [], 0
        for _ in range(stalled):
            try:
                s = socket.create_connection(("127.0.0.1", server.port), timeout=5)
                s.sendall(b"GET /health/live HTTP/1.1\r\nHost: x\r\nX-Stall: ")
                socks.append(s)
            except OSError:
                failed_connects += 1
        served = 0
        deadline = time.time() + hold_s
        while time.time() < deadline:
            a = post_image(server.port, png, timeout=30)
            check(a.status == 200, f"a grasp request during the flood got {a.status}: {a.body[:200]!r}")
            served += 1
        stop.set()
        prober.join()
        rss_peak = server.rss_mb()
        for s in socks:
            s.close()
        time.sleep(1.0)
        server.alive()
        rss_after = server.rss_mb()
        metrics = get(server.port, "/metrics").body.decode()
        evicted = re.search(r'trigrasp_connections_total\{outcome="evicted"\} (\d+)', metrics)
        check(p99(lat) < LATENCY_BOUND_MS[0], f"/health/live p99 {p99(lat):.1f} ms with {stalled} stalled connections")
        check(rss_after < 300, f"RSS {rss_after:.0f} MB after the stalled connections closed")
        limit = f"a descriptor limit of {nofile}" if nofile else "the server's own descriptor limit"
        report.add(f"{stalled} stalled connections against {limit}: "
                   f"/health/live p99 {p99(lat):.1f} ms over {len(lat)} probes, {served} grasp "
                   f"requests served, {evicted.group(1) if evicted else '?'} evicted, RSS "
                   f"{rss_before:.0f} -> {rss_peak:.0f} -> {rss_after:.0f} MB")


def half_bodies(binary, report, connections=48):
    """Uploads that stop half way: they hold only their bytes, others are served, and they are
    cut off with 408 body_too_slow."""
    png = frames()[0]
    with Server(binary, "--max-in-flight", 8, "--min-body-rate", 65536) as server:
        socks = []
        for _ in range(connections):
            s = socket.create_connection(("127.0.0.1", server.port), timeout=30)
            s.sendall(f"POST /v1/grasps HTTP/1.1\r\nHost: x\r\nContent-Type: image/png\r\n"
                      f"Content-Length: {len(png)}\r\n\r\n".encode() + png[: len(png) // 2])
            socks.append(s)
        for _ in range(5):
            a = post_image(server.port, png)
            check(a.status == 200, f"a whole request beside {connections} half bodies got {a.status}: {a.body[:200]!r}")
        codes = {}
        for s in socks:
            try:
                a = read_answer(s)
                codes[(a.status, a.code())] = codes.get((a.status, a.code()), 0) + 1
            except (OSError, ConnectionError) as e:
                codes[("closed", type(e).__name__)] = codes.get(("closed", type(e).__name__), 0) + 1
            s.close()
        check(list(codes) == [(408, "body_too_slow")], f"half bodies answered {codes}")
        server.alive()
        report.add(f"{connections} half-sent bodies: 5 whole requests served beside them, each "
                   f"cut off with 408 body_too_slow")


def retrying_client(port, body, until, tally, lock):
    """Posts on one keep-alive connection, honouring Retry-After; tallies outcomes."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
    while time.time() < until:
        try:
            conn.request("POST", "/v1/grasps", body=body, headers={"Content-Type": "image/png"})
            r = conn.getresponse()
            data = r.read()
            kind = str(r.status)
            if r.status != 200:
                try:
                    kind += " " + json.loads(data)["error"]["code"]
                except (ValueError, KeyError):
                    kind += " non-json"
            with lock:
                tally[kind] = tally.get(kind, 0) + 1
            if r.status == 503:
                time.sleep(min(float(r.getheader("Retry-After", "1")), 1.0) * random.random())
        except (ConnectionError, http.client.HTTPException, OSError) as e:
            with lock:
                tally[type(e).__name__] = tally.get(type(e).__name__, 0) + 1
            conn.close()
            conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
    conn.close()


def keepalive_503(binary, report, clients=128, seconds=6.0):
    """Many clients against a tiny queue: only 200 and 503 JSON answers, no resets."""
    png = frames()[0]
    with Server(binary, "--queue", 2, "--max-in-flight", 4, "--retry-after-s", 1) as server:
        tally, lock = {}, threading.Lock()
        until = time.time() + seconds
        threads = [threading.Thread(target=retrying_client, args=(server.port, png, until, tally, lock))
                   for _ in range(clients)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        server.alive()
        bad = {k: v for k, v in tally.items() if k not in ("200", "503 queue_full", "503 overloaded")}
        check(not bad, f"{clients} clients: unexpected outcomes {bad} (all: {tally})")
        check(tally.get("200", 0) > 0, f"nothing served: {tally}")
        report.add(f"{clients} clients honouring Retry-After for {seconds:.0f} s: {tally}")


def drain(binary, report, clients=32, before_s=2.0):
    """SIGTERM under load: every request written gets an answer; afterwards connections are
    refused (not lost)."""
    png = frames()[0]
    server = Server(binary, "--drain-delay-ms", 500, "--queue", 64, "--workers", 1)
    lost, answered, refused = [0], [0], [0]
    lock = threading.Lock()
    stop_at = [None]

    def client():
        conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=60)
        while True:
            try:
                conn.request("POST", "/v1/grasps", body=png, headers={"Content-Type": "image/png"})
            except (ConnectionRefusedError, ConnectionResetError, BrokenPipeError, OSError):
                with lock:
                    refused[0] += 1
                if server.proc.poll() is not None or stop_at[0] and time.time() > stop_at[0] + 1:
                    return
                conn.close()
                conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=60)
                time.sleep(0.05)
                continue
            try:
                r = conn.getresponse()
                r.read()
                with lock:
                    answered[0] += 1
                check(r.status in (200, 503), f"status {r.status}")
            except (http.client.RemoteDisconnected, ConnectionResetError, BrokenPipeError):
                # Written, never answered: lost.
                with lock:
                    lost[0] += 1
                conn.close()
                conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=60)

    threads = [threading.Thread(target=client, daemon=True) for _ in range(clients)]
    for t in threads:
        t.start()
    time.sleep(before_s)
    server.proc.send_signal(signal.SIGTERM)
    stop_at[0] = time.time()
    code = server.proc.wait(60)
    for t in threads:
        t.join(10)
    check(code == 0, f"exit status {code}")
    check(lost[0] == 0, f"{lost[0]} requests written and never answered ({answered[0]} answered)")
    check(answered[0] > 0, "nothing answered")
    report.add(f"SIGTERM at {clients} clients: {answered[0]} answered, 0 lost, "
               f"{refused[0]} refused at connect after the drain, exit 0")


def corpus(binary, report):
    """The bad-input corpus: each input gets its documented answer, JSON."""
    png = frames()[0]
    jpeg = jpeg_of(png)
    cases = [
        ("empty body", lambda p: post_image(p, b""), 400, "empty_body"),
        ("text body", lambda p: post_image(p, b"hello", "text/plain"), 415, "unsupported_media_type"),
        ("no content type", lambda p: request(p, "POST", "/v1/grasps", {}, png), 415, "unsupported_media_type"),
        ("garbage png", lambda p: post_image(p, os.urandom(4096)), 422, "not_an_image"),
        ("png header only", lambda p: post_image(p, png[:64]), 422, "corrupt_image"),
        ("truncated png", lambda p: post_image(p, png[: len(png) // 2]), 422, "corrupt_image"),
        ("top_k=0", lambda p: post_image(p, png, path="/v1/grasps?top_k=0"), 400, "invalid_query"),
        ("top_k=abc", lambda p: post_image(p, png, path="/v1/grasps?top_k=abc"), 400, "invalid_query"),
        ("unknown param", lambda p: post_image(p, png, path="/v1/grasps?topk=3"), 400, "invalid_query"),
        ("min_confidence=nan", lambda p: post_image(p, png, path="/v1/grasps?min_confidence=nan"), 400, "invalid_query"),
        ("base=5e-324", lambda p: post_image(p, png, path="/v1/grasps?base=5e-324"), 400, "invalid_query"),
        ("roi outside", lambda p: post_image(p, png, path="/v1/grasps?roi=600,400,300,300"), 422, "invalid_roi"),
        ("scales=9", lambda p: post_image(p, png, path="/v1/grasps?scales=9"), 400, "invalid_query"),
        ("multipart no image", lambda p: request(p, "POST", "/v1/grasps", *multipart([("depth", png, "image/png")])), 400, "missing_image"),
        ("multipart unknown field", lambda p: request(p, "POST", "/v1/grasps", {"Content-Type": "multipart/form-data; boundary=b"}, b"--b\r\nContent-Disposition: form-data; name=\"x\"\r\n\r\n1\r\n--b--\r\n"), 400, "invalid_multipart"),
        ("multipart garbage", lambda p: request(p, "POST", "/v1/grasps", {"Content-Type": "multipart/form-data; boundary=b"}, b"not multipart"), 400, "invalid_multipart"),
        ("huge declared body", lambda p: raw(p, b"POST /v1/grasps HTTP/1.1\r\nHost: x\r\nContent-Type: image/png\r\nContent-Length: 99999999999\r\n\r\n"), 413, "body_too_large"),
        ("unknown path", lambda p: get(p, "/v9/nothing"), 404, "not_found"),
        ("wrong method", lambda p: request(p, "DELETE", "/v1/grasps"), 405, "method_not_allowed"),
        ("depth without camera", lambda p: request(p, "POST", "/v1/grasps", *multipart([("image", png, "image/png"), ("depth", png, "image/png")])), 400, "missing_camera"),
    ]
    if jpeg:
        for cut in (0.02, 0.1, 0.5, 0.9, 0.99):
            body = jpeg[: int(len(jpeg) * cut)]
            cases.append((f"jpeg cut at {cut:.0%}", lambda p, b=body: post_image(p, b, "image/jpeg"), 422, "corrupt_image"))
    with Server(binary) as server:
        for what, send, status, code in cases:
            assert_json_error(send(server.port), status, code, what)
        # Request ids: a long or binary one is replaced, not echoed.
        a = request(server.port, "GET", "/health/live", {"X-Request-Id": "x" * 5000})
        check(len(a.headers.get("x-request-id", "")) <= 64, "a 5000-byte request id was echoed")
        check(post_image(server.port, png).status == 200, "a good request after the corpus")
        server.alive()
    report.add(f"{len(cases)} bad inputs, each its documented status and JSON code"
               f"{'' if jpeg else ' (no Pillow: the truncated-JPEG cases did not run)'}")
    check(jpeg is not None, "Pillow is needed for the truncated JPEG cases (pip install pillow)")


def multipart(parts):
    boundary = "attackboundary7MA4YWxk"
    body = b""
    for name, data, content_type in parts:
        body += (f"--{boundary}\r\nContent-Disposition: form-data; name=\"{name}\"; filename=\"f\"\r\n"
                 f"Content-Type: {content_type}\r\n\r\n").encode() + data + b"\r\n"
    body += f"--{boundary}--\r\n".encode()
    return {"Content-Type": f"multipart/form-data; boundary={boundary}"}, body


def protocol(binary, report):
    """Malformed HTTP: the documented error JSON from the protocol layer, a live server after."""
    cases = [
        (b"GET /a<\"b\"> HTTP/1.1\r\nHost: x\r\n\r\n", 400, "malformed_request"),
        (b"POST /v1/grasps HTTP/1.1\r\nHost: x\r\nContent-Length: 5\r\nContent-Length: 6\r\n\r\nhello", 400, "malformed_request"),
        (b"POST /v1/grasps HTTP/1.1\r\nHost: x\r\nContent-Length: -1\r\n\r\n", 400, "malformed_request"),
        (b"POST /v1/grasps HTTP/1.1\r\nHost: x\r\nContent-Type: image/png\r\nTransfer-Encoding: chunked\r\n\r\nzz\r\n", 400, "malformed_request"),
        (b"GET /" + b"a" * 100_000 + b" HTTP/1.1\r\nHost: x\r\n\r\n", 414, "uri_too_long"),
        (b"GET / HTTP/1.1\r\nHost: x\r\n" + b"X-A: b\r\n" * 120 + b"\r\n", 431, "headers_too_large"),
        (b"GET / HTTP/1.1\r\nHost: x\r\nX-Big: " + b"a" * (1 << 20) + b"\r\n\r\n", 431, "headers_too_large"),
        (b"GARBAGE\r\n\r\n", 400, "malformed_request"),
    ]
    with Server(binary) as server:
        for data, status, code in cases:
            assert_json_error(raw(server.port, data), status, code, repr(data[:40]))
        server.alive()
    report.add(f"{len(cases)} malformed HTTP requests, each the documented JSON error")


def mutate(data, rng):
    data = bytearray(data)
    for _ in range(rng.randint(1, 8)):
        op = rng.random()
        if op < 0.4 and data:
            i = rng.randrange(len(data))
            data[i] ^= 1 << rng.randrange(8)
        elif op < 0.55:
            data = data[: rng.randrange(max(1, len(data)))]
        elif op < 0.7 and data:
            i = rng.randrange(len(data))
            data[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 64)))
        elif op < 0.85 and len(data) > 16:
            i, j = sorted(rng.randrange(len(data)) for _ in range(2))
            data[i:i] = data[i:j][:4096]
        elif data:
            i = rng.randrange(len(data))
            data[i : i + 4] = rng.choice([b"\xff\xff\xff\xff", b"\x00\x00\x00\x00", b"\x7f\xff\xff\xff"])
    return bytes(data)


def fuzz(binary, report, count=2000, seed=1, workers=4):
    """Seeded mutations of PNG and JPEG bodies: never a 5xx (but 503 refusals), never a hang,
    always JSON, a live server after."""
    png = frames()[0]
    small = frames()[1]
    seeds = [(png, "image/png"), (small, "image/png")]
    jpeg = jpeg_of(png)
    if jpeg:
        seeds.append((jpeg, "image/jpeg"))
    def body(i):
        # Made when sent, from its own seed: a run of 100,000 holds one body per worker.
        rng = random.Random(seed * 1_000_003 + i)
        data, content_type = rng.choice(seeds)
        return mutate(data, rng), content_type

    tally, lock, problems = {}, threading.Lock(), []
    with Server(binary, "--queue", 64, "--workers", 2) as server:
        def work(indices):
            for data, content_type in map(body, indices):
                try:
                    a = post_image(server.port, data, content_type, timeout=60)
                except OSError as e:
                    with lock:
                        problems.append(f"{type(e).__name__}: {e}")
                    continue
                kind = str(a.status) if a.status == 200 else f"{a.status} {a.code()}"
                with lock:
                    tally[kind] = tally.get(kind, 0) + 1
                    if a.status >= 500 and a.status != 503:
                        problems.append(kind)
        threads = [threading.Thread(target=work, args=(range(i, count, workers),)) for i in range(workers)]
        started = time.time()
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        server.alive()
    check(not problems, f"fuzz problems: {problems[:10]} ({len(problems)})")
    kinds = "PNG and JPEG" if jpeg else "PNG (no Pillow: no JPEG seed)"
    report.add(f"{count} mutated {kinds} bodies (seed {seed}) in {time.time() - started:.0f} s: "
               f"{dict(sorted(tally.items()))}")


SCENARIOS = {
    "protocol": protocol,
    "corpus": corpus,
    "slowloris": slowloris,
    "descriptors": descriptors,
    "half_bodies": half_bodies,
    "keepalive_503": keepalive_503,
    "drain": drain,
    "fuzz": fuzz,
}


def main():
    if len(sys.argv) == 3 and sys.argv[1] == "--probe-port":
        return probe_main(int(sys.argv[2]))
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--binary", required=True, type=Path)
    parser.add_argument("--only", nargs="*", choices=sorted(SCENARIOS))
    parser.add_argument("--fuzz", type=int, default=2000, help="mutated bodies (default 2000)")
    parser.add_argument("--latency-bound-ms", type=float, default=LATENCY_BOUND_MS[0],
                        help="the /health/live p99 asserted under attack (default %(default)s)")
    args = parser.parse_args()
    LATENCY_BOUND_MS[0] = args.latency_bound_ms
    check(args.binary.is_file(), f"{args.binary} is not a file")
    failed = []
    for name, scenario in SCENARIOS.items():
        if args.only and name not in args.only:
            continue
        print(f"== {name}", flush=True)
        started = time.time()
        try:
            if name == "fuzz":
                scenario(args.binary, Report(), count=args.fuzz)
            else:
                scenario(args.binary, Report())
            print(f"   ok ({time.time() - started:.1f} s)", flush=True)
        except Failure as e:
            failed.append(name)
            print(f"   FAILED: {e}", flush=True)
    print(f"attack suite: {len(failed)} failed" + (f": {', '.join(failed)}" if failed else ""))
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
