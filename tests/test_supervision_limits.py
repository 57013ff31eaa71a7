"""The launcher's limits: a run-wide cap on a child's restarts, and a run lock that refuses to
run unguarded where the file system has no locks."""

from __future__ import annotations

import errno
import fcntl
from pathlib import Path

import pytest

from colloidnav.common.cliutil import UsageError
from colloidnav.services.launcher.supervision import LIFETIME_FACTOR, Backoff, RunLock


def test_a_child_that_crashes_after_each_stable_spell_runs_out_of_restarts() -> None:
    """Each crash comes after a stable spell, so the streak never grows: only the run-wide
    cap stops the loop (before it, a crash every 61 s restarted the child forever)."""
    backoff = Backoff(budget=3, stable_s=60.0)
    delays = [backoff.after_exit(61.0) for _ in range(LIFETIME_FACTOR * 3 + 5)]
    assert delays[: LIFETIME_FACTOR * 3] == [1.0] * (LIFETIME_FACTOR * 3)
    assert all(d is None for d in delays[LIFETIME_FACTOR * 3:])
    assert backoff.streak == 0 and backoff.total == backoff.lifetime_budget == 30


def test_the_run_lock_refuses_where_flock_does_not_work(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def no_locks(fd: int, operation: int) -> None:
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(fcntl, "flock", no_locks)
    with pytest.raises(UsageError, match="no working locks"):
        RunLock(tmp_path).acquire()
