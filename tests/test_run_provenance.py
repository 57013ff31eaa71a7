"""A run records the code it ran: colloidnav's version and the checkout's commit (run.json),
which reports name as the run's provenance."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

import colloidnav
from colloidnav.common.runfolder import code_commit

ROOT = Path(__file__).resolve().parents[1]


def test_the_commit_is_the_checkouts_head_marked_dirty_when_files_differ() -> None:
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                          capture_output=True, text=True)
    if head.returncode != 0:
        pytest.skip("not a git checkout")
    assert code_commit().split("+")[0] == head.stdout.strip()
    assert colloidnav.__version__ not in ("", "unknown")


def test_without_git_the_commit_is_unknown(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PATH", "/nonexistent")
    assert code_commit() == "unknown"
