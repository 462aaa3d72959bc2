#!/usr/bin/env python3
"""The service's memory and CPU under load: the figures behind the manifests' resources.

Starts `trigrasp serve` (the binary given) on a free port for each worker count, waits for
/health/ready, then for each concurrency posts a camera frame from that many client threads
for a fixed time while sampling the server's /proc/PID/status (VmRSS) and CPU time every
50 ms. Prints one row per (workers, concurrency): requests/s, p50/p99 latency, RSS at rest,
the mean and peak RSS under load, the high-water mark (VmHWM) and the CPUs used. Clients
that get a 503 (queue full, too many in flight) wait its Retry-After, as a client should; a
request counts as an error when it gets anything but 200 or 503 (or its connection closed by
the server while the body was still being sent: the early 503 of a full service, counted with
the 503s, and retried after 1 s). The process exits 1 when any
request failed so (a wrong answer is not a measurement).

    deploy/measure-rss.py TARGET/release/trigrasp [--workers 1,2] [--concurrency 8,32]
        [--seconds 20] [--frame ../shared/data/cornell/unlabelled/pcd0251r.png | --synthetic WxH [--noise]]
        [--json]

Standard library only. Other server settings come from the environment (TRIGRASP_*), as the
manifests set them (e.g. TRIGRASP_PRECISION=auto, TRIGRASP_MAX_IN_FLIGHT=24).
"""

import argparse
import http.client
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def status_kib(pid: int) -> dict:
    out = {}
    with open(f"/proc/{pid}/status", encoding="ascii") as f:
        for line in f:
            key, _, value = line.partition(":")
            if key in ("VmRSS", "VmHWM"):
                out[key] = int(value.split()[0])
    return out


def cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat", encoding="ascii") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    # utime and stime, fields 14 and 15 of stat(5); fields[0] here is field 3.
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def get(port: int, path: str) -> int:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
    try:
        conn.request("GET", path)
        return conn.getresponse().status
    finally:
        conn.close()


def load(port: int, frame: bytes, concurrency: int, seconds: float) -> dict:
    stop = time.monotonic() + seconds
    latencies, refused, errors = [], [], []
    lock = threading.Lock()

    def client():
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=120)
        while time.monotonic() < stop:
            t0 = time.monotonic()
            wait = 0.0
            try:
                conn.request("POST", "/v1/grasps", body=frame, headers={"Content-Type": "image/png"})
                resp = conn.getresponse()
                resp.read()
                outcome = resp.status
                # A full queue (503) says when to come back: a well-behaved client waits.
                wait = float(resp.getheader("Retry-After") or 0) if outcome == 503 else 0.0
            except (BrokenPipeError, ConnectionResetError):
                # Refused before the body was read (too many in flight): the server answers 503
                # and closes while the body is still being sent.
                outcome = "closed"
                conn.close()
                conn = http.client.HTTPConnection("127.0.0.1", port, timeout=120)
                wait = 1.0
            except (OSError, http.client.HTTPException) as e:
                outcome = str(e)
                conn.close()
                conn = http.client.HTTPConnection("127.0.0.1", port, timeout=120)
            with lock:
                if outcome == 200:
                    latencies.append(time.monotonic() - t0)
                elif outcome in (503, "closed"):
                    refused.append(outcome)
                else:
                    errors.append(outcome)
            if wait:
                time.sleep(min(wait, max(0.0, stop - time.monotonic())))
        conn.close()

    threads = [threading.Thread(target=client) for _ in range(concurrency)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    latencies.sort()
    n = len(latencies)
    pick = lambda q: 1000 * latencies[min(n - 1, int(q * n))] if n else float("nan")
    if errors:
        kinds = {}
        for e in errors:
            kinds[str(e)] = kinds.get(str(e), 0) + 1
        print(f"concurrency {concurrency}: failed requests {kinds}", file=sys.stderr)
    return {"ok": n, "refused": len(refused), "errors": len(errors), "rps": n / seconds,
            "p50_ms": pick(0.5), "p99_ms": pick(0.99)}


def measure(binary: str, workers: int, concurrencies: list[int], seconds: float, frame: bytes) -> list[dict]:
    port = free_port()
    env = dict(os.environ, TRIGRASP_ADDR=f"127.0.0.1:{port}", TRIGRASP_WORKERS=str(workers),
               TRIGRASP_LOG="warn")
    server = subprocess.Popen([binary, "serve"], env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    rows = []
    try:
        deadline = time.monotonic() + 300
        while True:
            if server.poll() is not None:
                sys.exit(f"the server exited with status {server.returncode}")
            try:
                if get(port, "/health/ready") == 200:
                    break
            except OSError:
                pass
            if time.monotonic() > deadline:
                sys.exit("the server was not ready within 300 s")
            time.sleep(0.2)
        time.sleep(1)
        rest = status_kib(server.pid)["VmRSS"]
        for concurrency in concurrencies:
            samples, done = [], threading.Event()

            def sample():
                while not done.is_set():
                    samples.append(status_kib(server.pid)["VmRSS"])
                    done.wait(0.05)

            sampler = threading.Thread(target=sample)
            cpu0, t0 = cpu_seconds(server.pid), time.monotonic()
            sampler.start()
            result = load(port, frame, concurrency, seconds)
            done.set()
            sampler.join()
            cpus = (cpu_seconds(server.pid) - cpu0) / (time.monotonic() - t0)
            result.update(workers=workers, concurrency=concurrency, rest_mib=rest / 1024,
                          mean_mib=sum(samples) / len(samples) / 1024, peak_mib=max(samples) / 1024,
                          hwm_mib=status_kib(server.pid)["VmHWM"] / 1024, cpus=cpus)
            rows.append(result)
    finally:
        server.send_signal(signal.SIGTERM)
        try:
            server.wait(60)
        except subprocess.TimeoutExpired:
            server.kill()
    return rows


def synthetic_png(width: int, height: int, noise: bool) -> bytes:
    """An RGB PNG of any size: smooth (small to send, full size to decode: the decode's memory)
    or noise (incompressible: the body is as large as the pixels, the bodies' memory)."""
    import struct
    import zlib

    if noise:
        raw = b"".join(b"\x00" + os.urandom(width * 3) for _ in range(height))
    else:
        rgb = bytearray(width * 3)
        for x in range(width):
            v = x * 255 // width
            rgb[3 * x:3 * x + 3] = bytes((v, (x * 7) & 255, 255 - v))
        raw = (b"\x00" + bytes(rgb)) * height

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(raw, 6))
            + chunk(b"IEND", b""))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("binary")
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--concurrency", default="8,32")
    ap.add_argument("--seconds", type=float, default=20)
    ap.add_argument("--frame", default="../shared/data/cornell/unlabelled/pcd0251r.png")
    ap.add_argument("--synthetic", metavar="WxH", help="post a generated smooth WxH PNG instead of --frame")
    ap.add_argument("--noise", action="store_true", help="--synthetic's PNG is random pixels (incompressible)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.synthetic:
        width, _, height = args.synthetic.partition("x")
        frame = synthetic_png(int(width), int(height), args.noise)
        print(f"synthetic {args.synthetic} PNG{' of noise' if args.noise else ''}: {len(frame)} bytes",
              file=sys.stderr)
    else:
        with open(args.frame, "rb") as f:
            frame = f.read()
    ints = lambda s: [int(x) for x in s.split(",") if x]
    rows = []
    for workers in ints(args.workers):
        rows += measure(args.binary, workers, ints(args.concurrency), args.seconds, frame)
    if args.json:
        print(json.dumps(rows, indent=1))
    else:
        print(f"{'workers':>7} {'conc':>4} {'req/s':>6} {'p50 ms':>7} {'p99 ms':>7} {'503s':>5} "
              f"{'errors':>6} {'rest MiB':>8} {'mean MiB':>8} {'peak MiB':>8} {'VmHWM MiB':>9} {'CPUs':>5}")
        for r in rows:
            print(f"{r['workers']:>7} {r['concurrency']:>4} {r['rps']:>6.1f} {r['p50_ms']:>7.1f} "
                  f"{r['p99_ms']:>7.1f} {r['refused']:>5} {r['errors']:>6} {r['rest_mib']:>8.1f} "
                  f"{r['mean_mib']:>8.1f} {r['peak_mib']:>8.1f} {r['hwm_mib']:>9.1f} {r['cpus']:>5.2f}")
    if any(r["errors"] or not r["ok"] for r in rows):
        sys.exit("some requests failed (neither 200 nor 503), or none succeeded")


if __name__ == "__main__":
    main()
