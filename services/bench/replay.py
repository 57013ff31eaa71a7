"""`colloidnav bench replay`: insert and sample throughput against a real server on loopback.

Starts `colloidnav replay` as a subprocess (prioritised sampling, HER k = 4, no rate limit,
a temporary snapshot folder with the write-ahead log on or off: `--wal`), then measures
transitions inserted per second (chunks of 256 transitions, as an actor sends them) and
transitions served per second (batches of 256 with prefetch, sending priority updates back
as a learner does). With `--keys DIR` it measures three ways: plain, with CURVE (the
actors' shared key inserting, the learner's sampling) and with an actor's own key inserting
(`curve_own_key`, its ratio taken to the shared key's), in rounds that take the three in
turn, and prints the medians side by side. `--kill9 N` instead kills the server with SIGKILL
N times while a client inserts, restarts it on the same folder each time, and counts
acknowledged transitions lost (`services.bench.replay_kill`).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from colloidnav.common.params import SENSOR_WIDTH
from colloidnav.common.wire.keys import actor_names, check_key_set, load_client
from colloidnav.common.wire.protocol import TransitionChunk, make_chunk
from colloidnav.common.wire.replay_client import ReplayClient

CHUNK = 256
BATCH = 256
PARTICLES = 32  # a chunk holds CHUNK / PARTICLES steps of this many concurrent episodes


def synthetic_chunk(
    rng: np.random.Generator, n: int, width: int = SENSOR_WIDTH
) -> TransitionChunk:
    """Random but well-formed transitions of PARTICLES interleaved episodes."""
    pose = np.c_[rng.uniform(0, 70, (n, 2)), rng.uniform(-np.pi, np.pi, n)]

    def images() -> np.ndarray:
        u = rng.random((n, width, width))
        return (u < 0.2).astype(np.uint8)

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
        goal=rng.uniform(0, 70, (n, 2)),
        action=rng.integers(0, 2, n),
        reward=np.zeros(n),
        terminated=np.zeros(n, bool),
        truncated=np.zeros(n, bool),
        width=width,
    )


def start_server(extra: list[str]) -> tuple[subprocess.Popen, str, int | None]:
    """Launch `colloidnav replay` on a free loopback port; return it, its endpoint and its
    metrics port (None unless `extra` asks for one with --metrics-port)."""
    cmd = [sys.executable, "-m", "colloidnav", "replay", "--bind", "tcp://127.0.0.1:*"]
    if "--metrics-port" not in extra:
        cmd += ["--metrics-port", "-1"]
    if "--snapshot-dir" not in extra:
        cmd += ["--wal", "off"]  # a throwaway store: no log, no durable acknowledgements
    proc = subprocess.Popen(
        [*cmd, *extra],
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    stderr = proc.stderr
    assert stderr is not None  # stderr=PIPE
    metrics_port = None
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        line = stderr.readline()
        if not line:
            break
        if "metrics port=" in line:
            metrics_port = int(line.split("metrics port=")[1].split()[0])
        if "listening endpoint=" in line:
            endpoint = line.split("listening endpoint=")[1].split()[0]
            # Keep reading its log so that a full pipe can never stall the server.
            threading.Thread(target=stderr.read, daemon=True).start()
            return proc, endpoint, metrics_port
    proc.kill()
    raise RuntimeError("replay server did not start")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--wal", choices=("on", "off"), default="on",
                        help="the server's write-ahead log (acknowledgements after its fsync)")
    parser.add_argument("--kill9", type=int, default=0, metavar="N",
                        help="instead: kill -9 the server N times under inserts and count "
                             "acknowledged transitions lost")
    parser.add_argument(
        "--keys", type=Path, default=None, metavar="DIR",
        help="also measure with CURVE and this key set (`colloidnav keys`), beside plain, "
        f"in {ROUNDS} rounds taken in turn (medians reported)",
    )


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


class Target(contextlib.AbstractContextManager):
    """A fresh server on a temporary folder and two clients: one inserting (the actor's
    role), one sampling (the learner's); with keys, all of it CURVE-encrypted."""

    def __init__(self, wal: str, keys: Path | None = None, seconds: float = 5.0,
                 actor_name: str = "") -> None:
        self.data = tempfile.TemporaryDirectory(prefix="colloidnav-bench-replay-")
        self.proc, endpoint, _ = start_server(
            # No snapshot while measuring, not even the one a long log triggers (rounds of
            # inserts outgrow its default size); the log goes to a temporary folder.
            ["--snapshot-dir", self.data.name, "--snapshot-interval", "0", "--wal", wal,
             "--set", "replay.wal_max_mb=100000",
             "--capacity", "500000", "--samples-per-insert", "0", "--min-size", "1",
             "--her-k", "4", "--n-step", "3", "--sampling", "prioritized",
             *(["--keys", str(keys)] if keys else [])])
        actor = load_client(keys, "actor", "replay", name=actor_name) if keys else None
        self.endpoint = endpoint
        self.learner = load_client(keys, "learner", "replay") if keys else None
        # Each client waits while the other target is measured: a timeout well beyond that.
        self.timeout_s = max(10.0, 4 * seconds)
        self.inserter = ReplayClient(endpoint, max_in_flight=8, prefetch=4, keys=actor,
                                     timeout_s=self.timeout_s)
        self.sampler: ReplayClient | None = None  # made when sampling starts
        self.chunk = synthetic_chunk(np.random.default_rng(0), CHUNK)
        try:
            self.inserter.insert(self.chunk)  # warm-up: the server compiles its sum tree
            self.inserter.flush()
            with ReplayClient(endpoint, prefetch=1, keys=self.learner) as warm:
                warm.sample(BATCH)
        except BaseException:
            self.__exit__()
            raise

    def inserts(self, seconds: float) -> float:
        return measure_inserts(self.inserter, self.chunk, seconds)

    def samples(self, seconds: float) -> float:
        if self.sampler is None:
            self.sampler = ReplayClient(self.endpoint, max_in_flight=8, prefetch=4,
                                        keys=self.learner, timeout_s=self.timeout_s)
        return measure_samples(self.sampler, seconds)

    def size(self) -> int:
        return int(self.inserter.info()["size"])

    def fill(self, size: int) -> None:
        """Insert until the buffer holds `size` transitions (so that both sample alike)."""
        while self.size() < size:
            for _ in range(64):
                self.inserter.insert(self.chunk)
            self.inserter.flush()

    def __exit__(self, *exc: object) -> None:
        self.inserter.close()
        if self.sampler is not None:
            self.sampler.close()
        self.proc.terminate()
        self.proc.wait(timeout=60)
        self.data.cleanup()


ROUNDS = 3
"""With --keys: rounds of plain and CURVE measurements in turn; the medians are reported."""
ROWS = (("inserts_per_s", f"(chunks of {CHUNK})"),
        ("samples_per_s", f"(batches of {BATCH}, prioritised, HER k=4, 3-step)"))


LABELS = {"plain": "plain", "curve": "CURVE", "curve_own_key": "own key"}
"""The targets of --keys: no keys; CURVE with the actors' shared key; CURVE with an actor's
own key (`colloidnav keys add-actor`), the learner sampling in both."""


def compare_with_keys(wal: str, keys: Path, seconds: float) -> dict:
    """Medians of ROUNDS rounds of each target in LABELS, taken in turn. The key set is
    copied, and the copy gets an actor key of its own, so that `keys` is left as it was."""
    import shutil

    from colloidnav.common.wire.keys import add_actor_key

    with tempfile.TemporaryDirectory(prefix="colloidnav-bench-keys-") as tmp:
        copy = Path(tmp) / "keys"
        shutil.copytree(keys, copy)
        if "bench-actor" not in actor_names(copy):
            add_actor_key(copy, "bench-actor")
        with (Target(wal, seconds=seconds) as plain, Target(wal, copy, seconds) as curve,
              Target(wal, copy, seconds, actor_name="bench-actor") as own):
            targets = (("plain", plain), ("curve", curve), ("curve_own_key", own))
            figures: dict[str, dict[str, list[float]]] = {label: {} for label, _ in targets}
            for name, _note in ROWS:
                if name == "samples_per_s":  # sampling costs grow with the buffer's size
                    size = max(t.size() for _, t in targets)
                    for _, target in targets:
                        target.fill(size)
                for _ in range(ROUNDS):  # in turn, so that a busy spell hits all alike
                    for label, target in targets:
                        rate = target.inserts(seconds) if name == "inserts_per_s" else (
                            target.samples(seconds))
                        figures[label].setdefault(name, []).append(rate)
    median = {label: {n: round(statistics.median(v)) for n, v in f.items()}
              for label, f in figures.items()}
    result: dict = {**median["plain"], "curve": median["curve"],
                    "curve_own_key": median["curve_own_key"]}
    print(f"{'':<14} {'plain':>10} {'CURVE':>10} {'own key':>10} {'CURVE/plain':>12} "
          f"{'own/CURVE':>10}   (medians of {ROUNDS})")
    for name, note in ROWS:
        plain_rate, curve_rate = max(median["plain"][name], 1), median["curve"][name]
        own_rate = median["curve_own_key"][name]
        ratio = name.replace("_per_s", "_ratio")
        result["curve"][ratio] = round(curve_rate / plain_rate, 3)
        result["curve_own_key"][ratio] = round(own_rate / max(curve_rate, 1), 3)
        print(f"{name:<14} {plain_rate:>10,} {curve_rate:>10,} {own_rate:>10,} "
              f"{curve_rate / plain_rate:>12.2f} {own_rate / max(curve_rate, 1):>10.2f} {note}",
              flush=True)
    return result


def run(args: argparse.Namespace) -> int:
    wal = getattr(args, "wal", "on")
    if getattr(args, "kill9", 0) > 0:
        from colloidnav.services.bench.replay_kill import run_kill9

        return run_kill9(args.kill9, wal == "on", args.json)
    seconds = max(1.0, float(args.seconds))
    keys = getattr(args, "keys", None)
    if keys is None:
        with Target(wal, seconds=seconds) as plain:
            result = {"inserts_per_s": round(plain.inserts(seconds))}
            print(f"inserts_per_s {result['inserts_per_s']:,} {ROWS[0][1]}", flush=True)
            result["samples_per_s"] = round(plain.samples(seconds))
            print(f"samples_per_s {result['samples_per_s']:,} {ROWS[1][1]}", flush=True)
            result["final_size"] = plain.size()
    else:
        check_key_set(keys)
        result = compare_with_keys(wal, keys, seconds)
    result.update(wal=wal == "on", chunk=CHUNK, batch=BATCH)
    if args.json:
        print(json.dumps(result))
    return 0
