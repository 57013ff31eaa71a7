"""Atomic snapshots of the replay buffer: write a temporary file, fsync, rename."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from services.replay.buffer import ReplayBuffer
from services.replay.rate_limiter import SampleToInsertRatio

SNAPSHOT_NAME = "replay-snapshot.npz"


def save_snapshot(directory: Path, buffer: ReplayBuffer, limiter: SampleToInsertRatio) -> Path:
    """Write the buffer and rate-limiter counters; a crash mid-write leaves the old file."""
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / SNAPSHOT_NAME
    tmp = directory / (SNAPSHOT_NAME + ".tmp")
    state = buffer.state()
    state["limiter"] = np.array([limiter.inserts, limiter.samples], dtype=np.int64)
    with open(tmp, "wb") as f:
        np.savez(f, **state)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    dir_fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(dir_fd)  # make the rename itself durable
    finally:
        os.close(dir_fd)
    return path


def load_snapshot(directory: Path, buffer: ReplayBuffer, limiter: SampleToInsertRatio) -> int:
    """Restore from the directory's snapshot if there is one; return transitions restored."""
    path = directory / SNAPSHOT_NAME
    if not path.exists():
        return 0
    with np.load(path, allow_pickle=False) as f:
        state = {k: f[k] for k in f.files}
    width = int(state["meta"][1])
    if width != buffer.width:
        raise ValueError(f"snapshot has sensor width {width}, server {buffer.width}")
    planes = int(state["meta"][2]) if len(state["meta"]) > 2 else 1  # older snapshots: 1
    if not buffer.adopt_planes(planes):
        raise ValueError(f"snapshot has {planes} image planes, server {buffer.planes}")
    buffer.restore(state)
    limiter.inserts, limiter.samples = (int(v) for v in state["limiter"])
    return buffer.size
