"""Atomic learner checkpoints: networks, optimiser, counters and config in one file.

A checkpoint is written to a temporary file in the same folder, fsynced and renamed over its
final name (`os.replace` is atomic on POSIX), so a crash or kill -9 mid-write never leaves a
truncated newest checkpoint; a failed write (a full disk) removes its temporary file and
raises OSError. Files are `ckpt-<updates, 10 digits>.pt`; the newest `keep` stay.

`load_newest_checkpoint` restores the newest checkpoint that reads back whole and finite: a
damaged one (truncated, foreign, NaN weights or optimiser state) is renamed to `<name>.bad`,
set aside with a log line, and the next older one is tried.
"""

from __future__ import annotations

import logging
import math
import os
import re
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from colloidnav.common.files import BAD_SUFFIX, set_aside, sync_directory  # noqa: F401 (re-exported)
from colloidnav.common.learning.dqn import DoubleDQN

log = logging.getLogger("colloidnav.learner")

FORMAT_VERSION = 1
_NAME = re.compile(r"^ckpt-(\d{10})\.pt$")


class CheckpointError(ValueError):
    """A checkpoint file that does not read back as a whole, finite colloidnav checkpoint."""


@dataclass(frozen=True)
class Checkpoint:
    path: Path
    learner: dict[str, Any]
    """`DoubleDQN.state_dict()`: online, target, optimizer, updates, learner config."""
    counters: dict[str, int]
    """e.g. updates, weights_version, env_steps (what the service needs to continue)."""
    config: dict[str, Any]
    """The resolved run config, as given to `save_checkpoint`."""


def non_finite_entry(obj: Any, path: str = "") -> str | None:
    """The path ("state.3.exp_avg") of the first NaN or inf in nested dicts, lists and
    tuples of tensors and floats (e.g. an optimiser's state_dict), or None."""
    if torch.is_tensor(obj):
        finite = not obj.is_floating_point() or bool(torch.isfinite(obj).all())
        return None if finite else path
    if isinstance(obj, float):
        return None if math.isfinite(obj) else path
    if isinstance(obj, Mapping):
        items: Any = obj.items()
    elif isinstance(obj, list | tuple):
        items = enumerate(obj)
    else:
        return None
    for key, value in items:
        found = non_finite_entry(value, f"{path}.{key}" if path else str(key))
        if found is not None:
            return found
    return None


def checkpoint_path(directory: str | Path, updates: int) -> Path:
    return Path(directory) / f"ckpt-{updates:010d}.pt"


def list_checkpoints(directory: str | Path) -> list[Path]:
    """Checkpoints in `directory`, oldest first (by update count)."""
    folder = Path(directory)
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if _NAME.match(p.name))


def latest_checkpoint(directory: str | Path) -> Path | None:
    paths = list_checkpoints(directory)
    return paths[-1] if paths else None


def save_checkpoint(
    directory: str | Path,
    *,
    learner: DoubleDQN,
    counters: Mapping[str, int] | None = None,
    config: Mapping[str, Any] | None = None,
    keep: int = 3,
) -> Path:
    """Write a checkpoint atomically, then delete all but the newest `keep`; return its path."""
    folder = Path(directory)
    folder.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT_VERSION,
        "learner": learner.state_dict(),
        "counters": {"updates": learner.updates, **dict(counters or {})},
        "config": dict(config or {}),
    }
    path = checkpoint_path(folder, learner.updates)
    fd, tmp_name = tempfile.mkstemp(dir=folder, prefix=".ckpt-", suffix=".tmp")
    try:
        os.fchmod(fd, 0o644)  # mkstemp makes it private; a checkpoint is an ordinary file
        with os.fdopen(fd, "wb") as f:
            torch.save(payload, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp_name, path)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
    sync_directory(folder)  # make the rename itself durable
    for old in list_checkpoints(folder)[:-keep] if keep > 0 else []:
        old.unlink(missing_ok=True)
    return path


def load_checkpoint(path: str | Path, *, learner: DoubleDQN | None = None) -> Checkpoint:
    """Read a checkpoint; when `learner` is given, restore it exactly (next update included).

    Raises CheckpointError for a damaged file (unreadable, unknown format, missing parts,
    non-finite network tensors or optimiser state), ValueError when it holds another network
    or sensor width."""
    map_location = learner.device if learner is not None else "cpu"
    try:
        payload = torch.load(Path(path), map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises many kinds for a truncated or foreign file
        raise CheckpointError(f"{path}: unreadable ({type(exc).__name__}: {exc})"[:300]) from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT_VERSION:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise CheckpointError(f"{path}: unknown checkpoint format {found!r}")
    state = payload.get("learner")
    if (
        not isinstance(state, dict)
        or not isinstance(payload.get("counters"), dict)
        or any(
            not isinstance(state.get(k), dict) for k in ("online", "target", "optimizer", "config")
        )
    ):
        raise CheckpointError(f"{path}: incomplete checkpoint")
    for net in ("online", "target", "acting"):
        for name, t in (state.get(net) or {}).items():
            if torch.is_tensor(t) and t.is_floating_point() and not torch.isfinite(t).all():
                raise CheckpointError(f"{path}: {net}.{name} holds NaN or inf")
    bad = non_finite_entry(state["optimizer"])
    if bad is not None:  # resuming from it would turn the next step's weights NaN
        raise CheckpointError(f"{path}: optimizer.{bad} holds NaN or inf")
    if learner is not None:
        learner.load_state_dict(state)
    return Checkpoint(
        path=Path(path),
        learner=state,
        counters={k: int(v) for k, v in payload["counters"].items()},
        config=payload.get("config") or {},
    )


def load_newest_checkpoint(
    directory: str | Path, *, learner: DoubleDQN | None = None
) -> tuple[Checkpoint | None, list[tuple[Path, str]]]:
    """The newest checkpoint of `directory` that loads (into `learner`, when given), and the
    damaged ones tried before it, each set aside as `<name>.bad` with a log line and listed
    as (path, reason). (None, skipped) when none loads. A checkpoint of another network or
    sensor width raises ValueError, as `load_checkpoint` does: that is a configuration error,
    and older checkpoints would hold the same."""
    skipped: list[tuple[Path, str]] = []
    for path in reversed(list_checkpoints(directory)):
        try:
            ckpt = load_checkpoint(path)  # on the CPU, validated before the learner is touched
        except CheckpointError as exc:
            bad = set_aside(path)
            log.error("skipped damaged checkpoint %s (%s); set aside as %s", path.name,
                      exc, bad.name if bad else "-")
            skipped.append((path, str(exc)))
            continue
        if learner is not None:
            learner.load_state_dict(ckpt.learner)
        return ckpt, skipped
    return None, skipped


VERSION_FILE = "weights_version"
"""Newest weights version published, rewritten on every publish (no fsync: survives kill -9)."""


def record_weights_version(directory: str | Path, version: int) -> None:
    """Remember the newest published version, so a learner resumed from an older checkpoint
    still publishes versions above everything actors have already seen."""
    folder = Path(directory)
    folder.mkdir(parents=True, exist_ok=True)
    tmp = folder / f".{VERSION_FILE}.tmp"
    try:
        tmp.write_text(f"{int(version)}\n")
        os.replace(tmp, folder / VERSION_FILE)
    except BaseException:  # e.g. a full disk: no partial file stays behind
        tmp.unlink(missing_ok=True)
        raise


def recorded_weights_version(directory: str | Path) -> int:
    """The version `record_weights_version` last wrote, 0 when none (or unreadable)."""
    try:
        return int((Path(directory) / VERSION_FILE).read_text().strip())
    except (OSError, ValueError):
        return 0
