"""Builders shared by several test files: synthetic batches and chunk streams, small maps,
the CLI as a child process, parsed `train` arguments, damaged files.

Test files import them as `from conftest import ...` (pytest puts tests/ on sys.path and
loads this module once, as the conftest it also is).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from colloidnav.common.params import SENSOR_WIDTH
from colloidnav.common.sim.maps import ObstacleMap
from colloidnav.common.wire.protocol import TransitionChunk
from colloidnav.services.bench.replay import synthetic_chunk

W = SENSOR_WIDTH


# --- scheduling under pytest-xdist (addopts: -n 4 --dist loadgroup --no-loadscope-reorder) -

LONGEST_FIRST = ("test_bench_chaos.py", "test_readme.py", "test_wheel.py", "test_prometheus.py")
"""The files of the longest `slow` tests, longest first (the other `slow` ones follow)."""


def _start_rank(item: pytest.Item) -> int:
    if item.get_closest_marker("slow") is None:
        return len(LONGEST_FIRST) + 1
    name = item.path.name
    return LONGEST_FIRST.index(name) if name in LONGEST_FIRST else len(LONGEST_FIRST)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Long tests first, and tests that share a module-scoped fixture on one worker.

    xdist hands tests out in collection order, so the `slow` ones (live training runs, the
    wheel build) start at once, side by side, and the many short ones fill the workers
    around them. A module- or session-scoped fixture of a test file (a built wheel, a quick
    report) would be built once per worker that runs one of its tests: its tests form one
    xdist group, so it is built once, as in a serial run (and two workers never build the
    wheel in the source tree at the same time). Without xdist only the order changes."""
    if config.pluginmanager.hasplugin("xdist"):
        for item in items:
            info = getattr(item, "_fixtureinfo", None)
            shared = sorted(
                f"{Path(str(defs[-1].baseid)).name}::{name}"
                for name, defs in (info.name2fixturedefs.items() if info else ())
                if defs and defs[-1].scope in ("module", "session")
                and Path(str(defs[-1].baseid)).name.startswith("test_")
            )
            if shared:
                item.add_marker(pytest.mark.xdist_group(shared[0]))
    items.sort(key=_start_rank)  # stable: collection order within each rank


# --- learner input -----------------------------------------------------------------------


@dataclass
class Batch:
    """Stands in for the replay client's SampleBatch: any object with these attributes."""

    ids: np.ndarray
    image: np.ndarray
    goal_offset: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    next_image: np.ndarray
    next_goal_offset: np.ndarray
    terminated: np.ndarray
    n_steps: np.ndarray
    weights: np.ndarray

    def __len__(self) -> int:
        return len(self.ids)


def make_batch(n: int = 16, seed: int = 0, *, plain: bool = False) -> Batch:
    """n random transitions of W x W images (20% obstacles) from `seed`; plain=True: none
    terminal, all one-step, unit weights (otherwise 30% terminal, 1-3 steps, weights 0.2-1)."""
    rng = np.random.default_rng(seed)

    def images() -> np.ndarray:
        return (rng.random((n, W, W)) < 0.2).astype(np.uint8)

    def offsets() -> np.ndarray:
        return rng.uniform(-W, W, size=(n, 2)).astype(np.float32)

    image, goal_offset = images(), offsets()
    action = rng.integers(0, 2, n).astype(np.int64)
    reward = rng.normal(size=n).astype(np.float32)
    next_image, next_goal_offset = images(), offsets()
    if plain:
        terminated = np.zeros(n, np.float32)
        n_steps = np.ones(n, np.int64)
        weights = np.ones(n, np.float32)
    else:
        terminated = (rng.random(n) < 0.3).astype(np.float32)
        n_steps = rng.integers(1, 4, n).astype(np.int64)
        weights = rng.uniform(0.2, 1.0, n).astype(np.float32)
    return Batch(
        ids=np.arange(n, dtype=np.uint64), image=image, goal_offset=goal_offset, action=action,
        reward=reward, next_image=next_image, next_goal_offset=next_goal_offset,
        terminated=terminated,
        n_steps=n_steps, weights=weights,
    )


# --- replay input and flags --------------------------------------------------------------


PLAIN_REPLAY = ["--n-step", "1", "--her-k", "0", "--sampling", "uniform",
                "--samples-per-insert", "0", "--min-size", "1", "--capacity", "20000"]
"""`colloidnav replay` flags for a plain store: what goes in comes out as it was (one-step,
no relabelling, uniform sampling, no rate limit, sampled from the first transition)."""


def numbered_chunks(
    ks: Iterable[int], size: int, rng: np.random.Generator | None = None
) -> Iterator[TransitionChunk]:
    """For each k, a synthetic chunk of ids k*size .. (k+1)*size - 1 and episodes offset by
    1000 k. Its content comes from `rng`, or without one from default_rng(k): reproducible
    from k alone."""
    for k in ks:
        chunk = synthetic_chunk(np.random.default_rng(k) if rng is None else rng, size)
        chunk.id[:] = np.arange(k * size, (k + 1) * size)
        chunk.episode_id[:] += 1000 * k
        yield chunk


# --- maps --------------------------------------------------------------------------------


def wall_map(
    shape: tuple[int, int], wall: tuple[slice | int, slice | int], name: str = "custom"
) -> ObstacleMap:
    """A bounded map of `shape` (rows = y, cols = x, 1 a cells), free but for grid[wall]."""
    grid = np.zeros(shape, dtype=bool)
    grid[wall] = True
    return ObstacleMap(grid, name=name)


# --- the command line --------------------------------------------------------------------


def cli(
    *args: str, env: dict[str, str] | None = None, timeout: float = 120.0
) -> subprocess.CompletedProcess[str]:
    """`colloidnav ARGS...` as a child process, its output captured; `env` adds variables."""
    return subprocess.run([sys.executable, "-m", "colloidnav", *args], capture_output=True,
                          text=True, timeout=timeout,
                          env=None if env is None else {**os.environ, **env})


def run_until(cmd: list[str], ready: Callable[[], bool], log: Path, timeout: float = 300.0,
              env: dict[str, str] | None = None, cwd: Path | None = None) -> tuple[int, str]:
    """Run `cmd` (a `colloidnav train` with a --duration longer than it needs) until `ready()`
    holds, then end it as its --duration would, with SIGTERM; (its exit status, its output).
    A run that ends or fails by itself first is returned as it ended. Polled every 0.5 s, so
    a run lasts as long as what the test checks needs, on an idle machine or a busy one."""
    with open(log, "wb") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env, cwd=cwd)
    try:
        deadline = time.monotonic() + timeout
        while proc.poll() is None and time.monotonic() < deadline:
            with contextlib.suppress(OSError, LookupError, TypeError, ValueError):  # not yet
                if ready():
                    break
            time.sleep(0.5)
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        code = proc.wait(120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return code, log.read_text(errors="replace")[-4000:]


def train_args(run_dir: Path | str, *extra: str) -> argparse.Namespace:
    """`colloidnav train --run-dir RUN_DIR EXTRA...` as the launcher receives it, parsed."""
    from colloidnav.services.cli import build_parser

    return build_parser("train").parse_args(["train", "--run-dir", str(run_dir), *extra])


# --- damaged files -----------------------------------------------------------------------


def flip_middle_byte(path: Path) -> None:
    """Invert every bit of the byte in the middle of a file."""
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))


def flip_snapshot_byte(path: Path) -> None:
    """Invert every bit of the middle byte of the largest array in a snapshot (.npz): a
    byte its zip CRC covers, wherever the layout puts the headers that it does not."""
    import zipfile

    with zipfile.ZipFile(path) as z:
        info = max(z.infolist(), key=lambda i: i.compress_size)
    data = bytearray(path.read_bytes())
    local = info.header_offset
    name_len = int.from_bytes(data[local + 26 : local + 28], "little")
    extra_len = int.from_bytes(data[local + 28 : local + 30], "little")
    start = local + 30 + name_len + extra_len
    data[start + info.compress_size // 2] ^= 0xFF
    path.write_bytes(bytes(data))


def one_line_error(done: subprocess.CompletedProcess, *words: str) -> None:
    """A user error: exit status 2 and one line on stderr, naming each of `words`."""
    assert done.returncode == 2, done.stdout + done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "error:" in lines[0], done.stderr
    for word in words:
        assert word in lines[0], lines[0]
