"""`colloidnav replay` without a snapshot folder: refused while its write-ahead log is on (it
would have nowhere to log), started with a warning when the log is switched off."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from conftest import cli

ARGS = ["replay", "--bind", "tcp://127.0.0.1:*", "--metrics-port", "-1"]


def test_a_replay_without_a_snapshot_dir_and_with_its_log_on_is_refused_in_one_line():
    done = cli(*ARGS, timeout=30)
    assert done.returncode == 2, done.stdout + done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "error:" in lines[0], done.stderr
    for words in ("--snapshot-dir", "--wal off", "replay.wal=false", "durable"):
        assert words in lines[0], lines[0]


def test_an_explicit_wal_on_without_a_snapshot_dir_is_refused_too():
    done = cli(*ARGS, "--wal", "on", timeout=30)
    assert done.returncode == 2 and "--snapshot-dir" in done.stderr, done.stderr


@pytest.mark.parametrize("off", [["--wal", "off"], ["--set", "replay.wal=false"]])
def test_a_replay_with_its_log_switched_off_starts_with_a_warning(off):
    proc = subprocess.Popen([sys.executable, "-m", "colloidnav", *ARGS, *off],
                            stderr=subprocess.PIPE, text=True)
    try:
        lines: list[str] = []
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not any("listening" in x for x in lines):
            line = proc.stderr.readline()
            if not line:
                break
            lines.append(line)
        assert any("listening" in x for x in lines), lines
        warnings = [x for x in lines if "WARNING" in x and "not durable" in x]
        assert len(warnings) == 1, lines
    finally:
        proc.terminate()
        proc.wait(timeout=30)
