#!/usr/bin/env python3
"""Dynamic batching against a live `trigrasp serve`: latency p50/p99 and throughput at
concurrency C, for --max-batch 1 against larger batches (bench/run calls it after bench/harness.py;
`bench/run --no-batching` skips it).

    python3 bench/batching.py [--trigrasp target/release/trigrasp] [--backend cpu]
        [--max-batch 1,2,4,8] [--batch-wait-us 2000] [--concurrency 1,8] [--seconds 15]

For each --max-batch it starts one server (one worker, --batch-wait-us for batches above 1, 0 for
1), warms it up at the highest concurrency (every batch size's plan made), then for each
concurrency runs C client threads, each POSTing the frame (640x480 PNG) to /v1/grasps on its own
keep-alive connection for --seconds. Latency is the whole request seen by the client; throughput
is images answered per second; the batch sizes are the answers' `batch_size`. It checks every
answer's grasps equal the answer of the same frame with batching off (max-batch 1): a batch must
not change a result. Writes its section of docs/benchmarks.md (between the batching markers,
replaced on each run; appended when absent) and bench/out/batching.json. Python's standard
library only.
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import shlex
import socket
import statistics
import subprocess
import sys
import threading
import time
import urllib.request
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FRAME = ROOT.parent / "shared" / "data" / "cornell" / "unlabelled" / "pcd0251r.png"
WEIGHTS = ROOT / "weights" / "gnac-mbv2.safetensors"
START, END = "<!-- batching:start (bench/batching.py) -->", "<!-- batching:end -->"


def log(message: str) -> None:
    print(f"[batching {time.strftime('%H:%M:%S')}] {message}", file=sys.stderr, flush=True)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def percentile(values: list[float], p: float) -> float:
    ordered = sorted(values)
    if not ordered:
        return float("nan")
    k = min(len(ordered) - 1, max(0, round(p / 100 * (len(ordered) - 1))))
    return ordered[k]


class Server:
    """One `trigrasp serve` on a free loopback port."""

    def __init__(self, args, max_batch: int, wait_us: int) -> None:
        self.port = free_port()
        cmd = [str(args.trigrasp), "serve", "--addr", f"127.0.0.1:{self.port}", "--backend", args.backend,
               "--precision", args.precision, "--weights", str(args.weights), "--workers", "1",
               "--max-batch", str(max_batch), "--batch-wait-us", str(wait_us),
               "--queue", "64", "--max-in-flight", "64"]
        log(" ".join(cmd[1:]))
        self.process = subprocess.Popen(cmd, env={**os.environ, "TRIGRASP_LOG": "warn"}, cwd=ROOT,
                                        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        deadline = time.monotonic() + 300
        while True:
            if self.process.poll() is not None:
                raise RuntimeError(f"the server exited: {self.process.stderr.read().decode()[-2000:]}")
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{self.port}/health/ready", timeout=5) as r:
                    if r.status == 200:
                        break
            except OSError:
                pass
            if time.monotonic() > deadline:
                raise RuntimeError("the server was not ready in 300 s")
            time.sleep(0.2)
        with urllib.request.urlopen(f"http://127.0.0.1:{self.port}/v1/model", timeout=30) as r:
            self.model = json.load(r)

    def stop(self) -> None:
        self.process.terminate()
        try:
            self.process.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()


def load(port: int, frame: bytes, clients: int, seconds: float) -> dict:
    """`clients` threads POSTing `frame` for `seconds`; every answer's latency, status, batch size
    and grasps."""
    answers: list[tuple[float, int, int, str]] = []
    lock = threading.Lock()
    barrier = threading.Barrier(clients + 1)
    stop_at = [0.0]

    def client() -> None:
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=60)
        mine = []
        barrier.wait()
        while time.monotonic() < stop_at[0]:
            t0 = time.perf_counter()
            try:
                conn.request("POST", "/v1/grasps", body=frame, headers={"Content-Type": "image/png"})
                response = conn.getresponse()
                body = response.read()
                status = response.status
            except (OSError, http.client.HTTPException):
                conn.close()
                conn = http.client.HTTPConnection("127.0.0.1", port, timeout=60)
                status, body = 0, b"{}"
            ms = (time.perf_counter() - t0) * 1e3
            answer = json.loads(body or b"{}") if status == 200 else {}
            mine.append((ms, status, answer.get("batch_size", 0), json.dumps(answer.get("grasps"))))
        conn.close()
        with lock:
            answers.extend(mine)

    threads = [threading.Thread(target=client) for _ in range(clients)]
    for t in threads:
        t.start()
    stop_at[0] = time.monotonic() + seconds
    t0 = time.perf_counter()
    barrier.wait()
    for t in threads:
        t.join()
    elapsed = time.perf_counter() - t0
    ok = [a for a in answers if a[1] == 200]
    latencies = [a[0] for a in ok]
    sizes = [a[2] for a in ok]
    return {
        "clients": clients, "seconds": round(elapsed, 2), "requests": len(ok), "errors": len(answers) - len(ok),
        "p50_ms": round(percentile(latencies, 50), 1), "p99_ms": round(percentile(latencies, 99), 1),
        "mean_ms": round(statistics.fmean(latencies), 1) if latencies else None,
        "images_per_s": round(len(ok) / elapsed, 2),
        "mean_batch": round(statistics.fmean(sizes), 2) if sizes else None,
        "batch_sizes": {str(s): sizes.count(s) for s in sorted(set(sizes))},
        "grasps": sorted({a[3] for a in ok}),
    }


def without_note(argv: list[str]) -> list[str]:
    """The command line without `--note TEXT` (printed as its own paragraph)."""
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
        elif a == "--note":
            skip = True
        elif not a.startswith("--note="):
            out.append(a)
    return out


def render(args, results: list[dict], meta: dict) -> str:
    lines = [START, "## Dynamic batching: `--max-batch` under concurrent clients",
             f"Written by `bench/batching.py` on {meta['started']} ({meta['minutes']:.1f} min), command "
             f"`{meta['command']}`. Binary `{args.trigrasp.relative_to(ROOT) if args.trigrasp.is_relative_to(ROOT) else args.trigrasp}`, "
             f"backend {meta['backend']}, one worker, the weights at {meta['input_size']}x{meta['input_size']}; "
             f"`--batch-wait-us {args.batch_wait_us}` for the batched rows (0 for max-batch 1). C client threads "
             f"(Python, on the same cores as the server) each POST `{args.frame.name}` (640x480 PNG) to `/v1/grasps` on "
             f"a keep-alive connection for {args.seconds:g} s after a warm-up; latency is the whole request as the "
             "client sees it, throughput the images answered per second, batch the answers' mean `batch_size`. "
             f"Load average at the start: {meta['load_start']}; at the end: {meta['load_end']}.",
             ""]
    if meta.get("note"):
        lines += [meta["note"], ""]
    lines += ["| max-batch | clients | requests | p50 ms | p99 ms | images/s | mean batch | errors |",
              "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in results:
        lines.append(f"| {r['max_batch']} | {r['clients']} | {r['requests']} | {r['p50_ms']} | {r['p99_ms']} | "
                     f"{r['images_per_s']} | {r['mean_batch']} | {r['errors']} |")
    lines += ["", meta["verdict"], "", END]
    return "\n".join(lines) + "\n"


def write_section(path: Path, section: str) -> None:
    text = path.read_text() if path.exists() else "# Benchmarks\n"
    if START in text and END in text:
        head, rest = text.split(START, 1)
        _, tail = rest.split(END, 1)
        text = head + section.rstrip("\n") + tail
    elif "\n## Notes" in text:
        head, tail = text.split("\n## Notes", 1)
        text = head.rstrip("\n") + "\n\n" + section + "\n## Notes" + tail
    else:
        text = text.rstrip("\n") + "\n\n" + section
    path.write_text(text)


def verdict(results: list[dict]) -> str:
    top = max(r["clients"] for r in results)
    rows = {r["max_batch"]: r for r in results if r["clients"] == top}
    base = rows.get(1)
    if not base:
        return ""
    parts = []
    for b, r in sorted(rows.items()):
        if b == 1:
            continue
        parts.append(f"max-batch {b}: {r['images_per_s'] / base['images_per_s']:.2f}x the throughput, "
                     f"p50 {r['p50_ms']} ms against {base['p50_ms']} ms (mean batch {r['mean_batch']})")
    return f"At {top} clients, against max-batch 1 ({base['images_per_s']} images/s): " + "; ".join(parts) + "."


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trigrasp", type=Path, default=ROOT / "target" / "release" / "trigrasp")
    ap.add_argument("--weights", type=Path, default=WEIGHTS)
    ap.add_argument("--frame", type=Path, default=FRAME)
    ap.add_argument("--backend", default="cpu")
    ap.add_argument("--precision", default="f32")
    ap.add_argument("--max-batch", default="1,2,4,8", help="comma-separated --max-batch values (1 first)")
    ap.add_argument("--batch-wait-us", type=int, default=2000)
    ap.add_argument("--concurrency", default="1,8", help="comma-separated client counts")
    ap.add_argument("--seconds", type=float, default=15)
    ap.add_argument("--warmup", type=float, default=3)
    ap.add_argument("--note", default="", help="a line printed under the section's heading")
    ap.add_argument("--quick", action="store_true", help="3 s per row, 1 s warm-up, max-batch 1 and 4")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "benchmarks.md")
    ap.add_argument("--json", type=Path, default=ROOT / "bench" / "out" / "batching.json")
    args = ap.parse_args()
    if args.quick:
        args.seconds, args.warmup, args.max_batch = 3, 1, "1,4"
    batches = [int(b) for b in args.max_batch.split(",")]
    clients = [int(c) for c in args.concurrency.split(",")]
    if batches[0] != 1:
        raise SystemExit("--max-batch must start with 1 (the unbatched baseline)")
    if not args.frame.exists():
        raise SystemExit(f"no frame at {args.frame}: pass --frame PNG")
    frame = args.frame.read_bytes()
    started = datetime.now(timezone.utc)
    load_start = " ".join(Path("/proc/loadavg").read_text().split()[:3])
    t0 = time.perf_counter()
    results, reference, model = [], None, {}
    for b in batches:
        server = Server(args, b, 0 if b == 1 else args.batch_wait_us)
        try:
            model = server.model
            assert model["max_batch"] == b, f"/v1/model says max_batch {model['max_batch']}, not {b}"
            load(server.port, frame, max(clients), args.warmup)
            for c in clients:
                log(f"max-batch {b}, {c} clients, {args.seconds:g} s")
                r = load(server.port, frame, c, args.seconds)
                grasps = r.pop("grasps")
                if len(grasps) != 1:
                    raise SystemExit(f"max-batch {b}, {c} clients: the same frame got {len(grasps)} different answers")
                reference = reference or grasps[0]
                if grasps[0] != reference:
                    raise SystemExit(f"max-batch {b}, {c} clients: the grasps differ from max-batch 1's")
                results.append({"max_batch": b, **r})
                log(f"  p50 {r['p50_ms']} ms, p99 {r['p99_ms']} ms, {r['images_per_s']} images/s, "
                    f"mean batch {r['mean_batch']}, errors {r['errors']}")
        finally:
            server.stop()
    meta = {
        "started": started.strftime("%Y-%m-%d %H:%M UTC"), "minutes": (time.perf_counter() - t0) / 60,
        "command": shlex.join(["python3", "bench/batching.py", *without_note(sys.argv[1:])]),
        "backend": model.get("backend"), "input_size": model.get("config", {}).get("input_size"),
        "load_start": load_start, "load_end": " ".join(Path("/proc/loadavg").read_text().split()[:3]),
        "note": args.note, "verdict": verdict(results),
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"meta": meta, "rows": results}, indent=2) + "\n")
    write_section(args.out, render(args, results, meta))
    print(meta["verdict"])
    log(f"wrote {args.out} and {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
