"""Files the services keep on disk: setting a damaged one aside, making renames durable."""

from __future__ import annotations

import logging
import os
from pathlib import Path

log = logging.getLogger("colloidnav.files")

BAD_SUFFIX = ".bad"
"""Appended to the name of a damaged checkpoint or snapshot that a restore skipped."""


def set_aside(path: str | Path) -> Path | None:
    """Rename a damaged file to `<name>.bad`; None when even that fails (logged)."""
    path = Path(path)
    bad = path.with_name(path.name + BAD_SUFFIX)
    try:
        os.replace(path, bad)
    except OSError as exc:
        log.error("could not set aside %s: %s", path, exc)
        return None
    return bad


def sync_directory(directory: str | Path) -> None:
    """fsync a folder, making the creates and renames in it durable."""
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
