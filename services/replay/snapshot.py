"""Atomic snapshots of the replay buffer: write a temporary file, fsync, rename, fsync the
folder.

The snapshot before the newest stays as `replay-snapshot.prev.npz`. Restoring tries the
newest, then the previous one: a file that does not read back whole (truncated, its zip CRC
wrong, fields missing or of unequal length, values a chunk may not hold: NaN or infinite
poses, actions out of range and the rest `common.wire.chunks` checks) is renamed to
`<name>.bad` (the folder fsynced after), set aside with a log line, so it is neither tried
again nor rotated over the good previous file. A failed write (a full disk) removes its
temporary file and raises OSError; the files already there stay, and the server retries
after a backoff (`RetryBackoff`).
A snapshot also holds the chunk ledger (`ledger_*` arrays: the chunk ids stored, see
`chunk_ledger`); versions from before it set such a snapshot aside as damaged. A field stored
under its former name (`RENAMED`) is read under its present one.
"""

from __future__ import annotations

import contextlib
import logging
import os
from pathlib import Path

import numpy as np

from colloidnav.common.config import RETIRED_AT
from colloidnav.common.files import BAD_SUFFIX, set_aside, sync_directory  # noqa: F401 (re-exported)
from colloidnav.common.wire.chunks import CHUNK_COLUMNS, MAX_RADIUS
from colloidnav.common.wire.columns import check_values
from colloidnav.common.wire.protocol import OPTIONAL_FIELDS, ProtocolError
from colloidnav.services.replay.buffer import ReplayBuffer
from colloidnav.services.replay.chunk_ledger import ChunkLedger
from colloidnav.services.replay.rate_limiter import SampleToInsertRatio

log = logging.getLogger("colloidnav.replay")

SNAPSHOT_NAME = "replay-snapshot.npz"
PREVIOUS_NAME = "replay-snapshot.prev.npz"
_REQUIRED = ("meta", "limiter", "id", "priority", "max_priority")
RENAMED = {"target": "goal"}
"""Former name -> present name of a buffer field, for snapshots written under the former."""


class SnapshotError(ValueError):
    """A snapshot file that does not read back as a whole replay snapshot."""


class RetryBackoff:
    """When to retry a failing snapshot: `first_s` after the first failure, twice as long
    after each further one, at most `longest_s`; a success starts over."""

    def __init__(self, first_s: float = 1.0, longest_s: float = 300.0) -> None:
        self.first_s, self.longest_s = first_s, longest_s
        self.wait_s = 0.0
        """The wait after the latest failure (0: the latest try succeeded)."""
        self.next_try = 0.0
        """time.monotonic() before which no retry is due."""

    def ready(self, now: float) -> bool:
        return now >= self.next_try

    def failed(self, now: float) -> float:
        """Count a failure at `now`; the seconds until the next try."""
        self.wait_s = min(self.longest_s, 2 * self.wait_s if self.wait_s else self.first_s)
        self.next_try = now + self.wait_s
        return self.wait_s

    def succeeded(self) -> None:
        self.wait_s = self.next_try = 0.0


def save_snapshot(
    directory: Path,
    buffer: ReplayBuffer,
    limiter: SampleToInsertRatio,
    ledger: ChunkLedger | None = None,
) -> Path:
    """Write the buffer, rate-limiter counters and chunk ledger; a crash mid-write leaves the
    old files, a failed write leaves no temporary file."""
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / SNAPSHOT_NAME
    tmp = directory / (SNAPSHOT_NAME + ".tmp")
    state = buffer.state()
    state["limiter"] = np.array([limiter.inserts, limiter.samples], dtype=np.int64)
    if ledger is not None:
        state.update(ledger.state())
    try:
        with open(tmp, "wb") as f:
            np.savez(f, allow_pickle=False, **state)
            f.flush()
            os.fsync(f.fileno())
        if path.exists():  # the newest becomes the fallback; a crash here leaves that one
            os.replace(path, directory / PREVIOUS_NAME)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    sync_directory(directory)  # make the renames themselves durable
    return path


def read_snapshot(path: Path) -> dict[str, np.ndarray]:
    """Every array of a snapshot file; SnapshotError unless it reads back whole."""
    try:
        with np.load(path, allow_pickle=False) as f:
            state = {RENAMED.get(k, k): f[k] for k in f.files}  # reads each, checking its CRC
    except Exception as exc:  # zipfile, numpy and OS errors of a damaged file
        detail = f"{path.name}: unreadable ({type(exc).__name__}: {exc})"
        raise SnapshotError(detail[:300]) from None
    missing = [k for k in _REQUIRED if k not in state]
    if missing:
        raise SnapshotError(f"{path.name}: lacks {missing}")
    if len(state["meta"]) < 2 or len(state["limiter"]) != 2 or len(state["max_priority"]) < 1:
        raise SnapshotError(f"{path.name}: bad counters")
    rows = len(state["id"])
    for name, a in state.items():
        if name in ("meta", "limiter", "max_priority"):
            continue
        if name.startswith("ledger_"):  # the chunk ledger: (streams, 5) and (seqs, 2)
            if a.ndim != 2 or a.shape[1] != {"ledger_streams": 5}.get(name, 2):
                raise SnapshotError(f"{path.name}: {name} has shape {a.shape}")
            continue
        if (a.ndim == 0 or len(a) != rows):
            raise SnapshotError(f"{path.name}: {name} has {a.shape[:1]} rows, id {rows}")
    _check_values(path, state)
    return state


def _check_values(path: Path, state: dict[str, np.ndarray]) -> None:
    """SnapshotError unless every stored row holds values a chunk may hold (the chunk
    validator's checks), radii and priorities included."""
    try:
        check_values({k: c for k, c in CHUNK_COLUMNS.items() if k in state}, state)
    except ProtocolError as exc:
        raise SnapshotError(f"{path.name}: {exc.detail}") from None
    except (TypeError, ValueError, IndexError) as exc:  # a field of another dtype or shape
        raise SnapshotError(f"{path.name}: values unreadable ({exc})"[:300]) from None
    with np.errstate(invalid="ignore"):
        radius = state.get("radius", np.ones(1))
        if not ((radius > 0) & (radius <= MAX_RADIUS)).all():
            raise SnapshotError(f"{path.name}: a radius not in (0, {MAX_RADIUS:g}]")
        if not (state["priority"] >= 0).all() or not np.isfinite(state["priority"]).all():
            raise SnapshotError(f"{path.name}: a priority that is negative, NaN or infinite")
        if not state["max_priority"][0] > 0 or not np.isfinite(state["max_priority"][0]):
            raise SnapshotError(f"{path.name}: max_priority not positive and finite")


def _check_fits(path: Path, state: dict[str, np.ndarray], buffer: ReplayBuffer) -> None:
    """SnapshotError unless `buffer.restore(state)` can copy every field (checked before it
    writes anything, so a refused file leaves the buffer empty)."""
    optional = {*OPTIONAL_FIELDS, "teacher_action"}  # newer fields read as unknown
    missing = sorted(set(buffer.data) - set(state) - optional)
    if missing:
        raise SnapshotError(f"{path.name}: lacks fields {missing}")
    for name, a in buffer.data.items():
        if name in state and state[name].shape[1:] != a.shape[1:]:
            got, want = state[name].shape[1:], a.shape[1:]
            raise SnapshotError(f"{path.name}: {name} rows {got} != {want}")


def _skip(path: Path, exc: SnapshotError, skipped: list | None) -> None:
    bad = set_aside(path)
    if bad is not None:
        with contextlib.suppress(OSError):  # undone by a crash, it is set aside again
            sync_directory(path.parent)
    log.error("skipped damaged snapshot %s (%s); set aside as %s", path.name, exc,
              bad.name if bad else "-")
    if skipped is not None:
        skipped.append((path, str(exc)))


def load_snapshot(
    directory: Path,
    buffer: ReplayBuffer,
    limiter: SampleToInsertRatio,
    skipped: list[tuple[Path, str]] | None = None,
    ledger: ChunkLedger | None = None,
) -> int:
    """Restore from the newest snapshot of the directory that reads back whole, else the
    previous one; return transitions restored (0: none). Damaged files are set aside and, when
    `skipped` is given, appended to it as (path, reason). A snapshot of another sensor width
    or image depth raises ValueError (a configuration error, not damage)."""
    for path in (directory / SNAPSHOT_NAME, directory / PREVIOUS_NAME):
        if not path.exists():
            continue
        try:
            state = read_snapshot(path)
        except SnapshotError as exc:
            _skip(path, exc, skipped)
            continue
        width = int(state["meta"][1])
        if width != buffer.width:
            raise ValueError(f"snapshot has sensor width {width}, server {buffer.width}")
        planes = int(state["meta"][2]) if len(state["meta"]) > 2 else 1
        if planes != 1:
            raise ValueError(f"snapshot has {planes} image planes (an obstacle-memory run, "
                             f"retired: reproduce on commit {RETIRED_AT}); images have one")
        try:
            _check_fits(path, state, buffer)
        except SnapshotError as exc:
            _skip(path, exc, skipped)
            continue
        buffer.restore(state)
        limiter.inserts, limiter.samples = (int(v) for v in state["limiter"])
        if ledger is not None:
            ledger.restore(state)
        return buffer.size
    return 0
