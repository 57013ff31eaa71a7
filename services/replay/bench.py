"""`colloidnav bench replay`: insert and sample throughput against a real server on loopback.

Starts `colloidnav replay` as a subprocess (prioritised sampling, HER k = 4, no rate limit,
a temporary snapshot folder with the write-ahead log on or off: `--wal`), then measures
transitions inserted per second (chunks of 256 transitions, as an actor sends them) and
transitions served per second (batches of 256 with prefetch, sending priority updates back
as a learner does). `--kill9 N` instead kills the server with SIGKILL N times while a client
inserts, restarts it on the same folder each time, and counts acknowledged transitions lost
(`services.replay.bench_kill`).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

from common.params import SENSOR_WIDTH
from common.protocol import TransitionChunk, make_chunk
from common.replay_client import ReplayClient

CHUNK = 256
BATCH = 256
PARTICLES = 32  # a chunk holds CHUNK / PARTICLES steps of this many concurrent episodes


def synthetic_chunk(
    rng: np.random.Generator, n: int, width: int = SENSOR_WIDTH, planes: int = 1
) -> TransitionChunk:
    """Random but well-formed transitions of PARTICLES interleaved episodes; with planes=2
    the images also carry trail marks (value 2)."""
    pose = np.c_[rng.uniform(0, 70, (n, 2)), rng.uniform(-np.pi, np.pi, n)]

    def images() -> np.ndarray:
        u = rng.random((n, width, width))
        return (u < 0.2).astype(np.uint8) + 2 * ((u > 0.9) & (planes > 1))

    return make_chunk(
        ids=np.arange(n),
        actor_id=0,
        episode_id=np.arange(n) % PARTICLES,
        step=np.arange(n) // PARTICLES,
        weights_version=-1,
        image=images(),
        next_image=images(),
        pose=pose,
        next_pose=pose + rng.normal(0, 0.5, (n, 3)),
        target=rng.uniform(0, 70, (n, 2)),
        action=rng.integers(0, 2, n),
        reward=np.zeros(n),
        terminated=np.zeros(n, bool),
        truncated=np.zeros(n, bool),
        width=width,
        planes=planes,
    )


def start_server(extra: list[str]) -> tuple[subprocess.Popen, str, int | None]:
    """Launch `colloidnav replay` on a free loopback port; return it, its endpoint and its
    metrics port (None unless `extra` asks for one with --metrics-port)."""
    cmd = [sys.executable, "-m", "services.cli", "replay", "--bind", "tcp://127.0.0.1:*"]
    if "--metrics-port" not in extra:
        cmd += ["--metrics-port", "-1"]
    proc = subprocess.Popen(
        [*cmd, *extra],
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    metrics_port = None
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        if "metrics port=" in line:
            metrics_port = int(line.split("metrics port=")[1].split()[0])
        if "listening endpoint=" in line:
            endpoint = line.split("listening endpoint=")[1].split()[0]
            # Keep reading its log so that a full pipe can never stall the server.
            threading.Thread(target=proc.stderr.read, daemon=True).start()
            return proc, endpoint, metrics_port
    proc.kill()
    raise RuntimeError("replay server did not start")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--wal", choices=("on", "off"), default="on",
                        help="the server's write-ahead log (acknowledgements after its fsync)")
    parser.add_argument("--kill9", type=int, default=0, metavar="N",
                        help="instead: kill -9 the server N times under inserts and count "
                             "acknowledged transitions lost")


def measure_inserts(client: ReplayClient, chunk: TransitionChunk, seconds: float) -> float:
    n, episodes_per_chunk = chunk.n, PARTICLES
    sent, k = 0, 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        # Fresh ids and episodes each chunk, as a real actor would send.
        chunk.id[:] = np.arange(sent, sent + n, dtype=np.uint64)
        chunk.episode_id[:] = k * episodes_per_chunk + np.arange(n) % episodes_per_chunk
        client.insert(chunk)
        sent += n
        k += 1
    client.flush()
    return sent / (time.perf_counter() - t0)


def measure_samples(client: ReplayClient, seconds: float) -> float:
    rng = np.random.default_rng(1)
    served = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        batch = client.sample(BATCH)
        client.update_priorities(batch.ids, rng.random(len(batch)))
        served += len(batch)
    return served / (time.perf_counter() - t0)


def run(args: argparse.Namespace) -> int:
    wal = getattr(args, "wal", "on")
    if getattr(args, "kill9", 0) > 0:
        from services.replay.bench_kill import run_kill9

        return run_kill9(args.kill9, wal == "on", args.json)
    seconds = max(1.0, float(args.seconds))
    data = tempfile.TemporaryDirectory(prefix="colloidnav-bench-replay-")
    proc, endpoint, _ = start_server(
        [
            "--snapshot-dir",
            data.name,
            "--snapshot-interval",
            "0",
            "--wal",
            wal,
            "--capacity",
            "500000",
            "--samples-per-insert",
            "0",
            "--min-size",
            "1",
            "--her-k",
            "4",
            "--n-step",
            "3",
            "--sampling",
            "prioritized",
        ]
    )
    try:
        chunk = synthetic_chunk(np.random.default_rng(0), CHUNK)
        with ReplayClient(endpoint, max_in_flight=8, prefetch=4) as client:
            client.insert(chunk)  # warm-up: the server compiles its sum tree on first use
            client.flush()
            client.sample(BATCH)
            inserts = measure_inserts(client, chunk, seconds)
            print(f"inserts_per_s {inserts:,.0f} (chunks of {CHUNK})", flush=True)
            samples = measure_samples(client, seconds)
            print(
                f"samples_per_s {samples:,.0f} (batches of {BATCH}, prioritised, HER k=4, 3-step)",
                flush=True,
            )
            size = client.info()["size"]
    finally:
        proc.terminate()
        proc.wait(timeout=60)
        data.cleanup()
    result = {
        "wal": wal == "on",
        "inserts_per_s": round(inserts),
        "samples_per_s": round(samples),
        "chunk": CHUNK,
        "batch": BATCH,
        "final_size": size,
    }
    if args.json:
        print(json.dumps(result))
    return 0
