"""`colloidnav bench replay --kill9 N`: acknowledged transitions lost to kill -9 of the replay.

A client thread inserts chunks of 256 transitions into a real `colloidnav replay` process
(snapshot folder, a snapshot every second, so kills land before, during and after them). N times
the server is killed with SIGKILL once more chunks have been acknowledged, and restarted on
the same folder and port. Right after each restart, the restored server must hold every
transition acknowledged before the kill: what it lacks is `acknowledged_lost`. At the end
the client flushes, and the server must hold each transition it was handed exactly once
(`stored_twice`, `missing`: resends are deduplicated by chunk id).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import tempfile
import threading
import time

import numpy as np

from colloidnav.common.wire.replay_client import ReplayClient, ReplayError, ReplayUnavailable
from colloidnav.services.bench.replay import start_server, synthetic_chunk

CHUNK = 256
ARGS = ["--n-step", "1", "--her-k", "0", "--sampling", "uniform", "--samples-per-insert", "0",
        "--min-size", "1", "--snapshot-interval", "1"]
PAUSE_S = 0.005
"""Between inserts: a steady stream, not a flood (the server's speed is `bench replay`'s)."""


class Inserter(threading.Thread):
    """Inserts fresh chunks until stopped, riding out restarts; then flushes."""

    def __init__(self, endpoint: str) -> None:
        super().__init__(daemon=True, name="inserter")
        self.client = ReplayClient(endpoint, timeout_s=2.0)
        self.taken = 0  # transitions the client took (and must deliver)
        self.stop = threading.Event()
        self.error: BaseException | None = None

    def run(self) -> None:
        chunk = synthetic_chunk(np.random.default_rng(0), CHUNK)
        k = 0
        try:
            while not self.stop.is_set():
                chunk.id[:] = np.arange(k * CHUNK, (k + 1) * CHUNK, dtype=np.uint64)
                try:
                    self.client.insert(chunk, max_wait_s=0.5)
                except (ReplayUnavailable, TimeoutError):
                    continue  # not taken: the same chunk again
                self.taken += CHUNK
                k += 1
                time.sleep(PAUSE_S)
            deadline = time.monotonic() + 60
            while self.client.pending_inserts and time.monotonic() < deadline:
                with contextlib.suppress(ReplayUnavailable, TimeoutError):
                    self.client.flush(max_wait_s=1.0)
        except ReplayError as exc:  # pragma: no cover - a refusal is a failed benchmark
            self.error = exc


def _held(endpoint: str, stream: int) -> tuple[int, int]:
    """(transitions stored from `stream`, inserted overall) by a fresh client."""
    with ReplayClient(endpoint, timeout_s=30.0) as probe:
        info = probe.info(max_wait_s=60)
    rows = [r for r in info["streams"] if r["stream"] == stream]
    return (rows[0]["transitions"] if rows else 0), info["inserted"]


def kill9_rounds(rounds: int, wal: bool = True, every_chunks: int = 20) -> dict:
    """Kill -9 and restart the server `rounds` times under inserts; the figures."""
    data = tempfile.TemporaryDirectory(prefix="colloidnav-kill9-")
    args = [*ARGS, "--capacity", "200000", "--snapshot-dir", data.name,
            "--wal", "on" if wal else "off"]
    proc, endpoint, _ = start_server(args)
    args += ["--bind", endpoint]
    inserter = Inserter(endpoint)
    inserter.start()
    lost, acknowledged_at_kills, t0 = 0, [], time.monotonic()
    try:
        for _ in range(rounds):
            goal = inserter.client.acknowledged_chunks + every_chunks
            deadline = time.monotonic() + 60
            while inserter.client.acknowledged_chunks < goal and time.monotonic() < deadline:
                time.sleep(0.01)
            acked = inserter.client.acknowledged_transitions  # before the kill: all durable
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(30)
            acknowledged_at_kills.append(acked)
            proc, endpoint, _ = start_server(args)
            held, _ = _held(endpoint, inserter.client.stream)
            lost = max(lost, acked - held)  # cumulative counts: the deficit so far
        inserter.stop.set()
        inserter.join(120)
        held, inserted = _held(endpoint, inserter.client.stream)
    finally:
        inserter.stop.set()
        proc.send_signal(signal.SIGTERM)
        proc.wait(120)
        inserter.client.close()
        data.cleanup()
    return {
        "kills": rounds,
        "wal": wal,
        "acknowledged_at_kills": acknowledged_at_kills,
        "acknowledged_lost": lost,
        "taken": inserter.taken,
        "acknowledged": inserter.client.acknowledged_transitions,
        "stored": inserted,
        "stored_twice": max(0, inserted - inserter.taken),
        "missing": max(0, inserter.taken - held),
        "resent_chunks": inserter.client.resent_chunks,
        "seconds": round(time.monotonic() - t0, 1),
    }


def run_kill9(rounds: int, wal: bool, as_json: bool) -> int:
    result = kill9_rounds(rounds, wal)
    print(f"kill -9 x{rounds} (wal {'on' if wal else 'off'}): "
          f"acknowledged_lost {result['acknowledged_lost']} of "
          f"{result['acknowledged_at_kills'][-1] if rounds else 0} acknowledged at the last "
          f"kill; stored {result['stored']} of {result['taken']} taken "
          f"(twice {result['stored_twice']}, missing {result['missing']})", flush=True)
    if as_json:
        print(json.dumps(result))
    return 0
