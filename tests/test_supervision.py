"""`colloidnav train` as a supervisor: restart backoff and crash budget, children that die
with the launcher (also on kill -9), and one launcher per run folder. Real processes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from colloidnav.common.cliutil import UsageError
from colloidnav.services.launcher.supervision import Backoff, Child, RunLock
from colloidnav.services.launcher.train import Launcher

from conftest import train_args


@dataclass
class Script(Child):
    """A child that runs a Python snippet instead of a colloidnav service."""

    code: str = ""

    def argv(self) -> list[str]:
        return [sys.executable, "-c", self.code]


def gone(pid: int) -> bool:
    """True once `pid` has exited (a zombie nobody reaped yet counts as gone)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except (FileNotFoundError, ProcessLookupError):
        return True


def test_backoff_doubles_in_a_streak_and_starts_afresh_after_a_stable_run():
    backoff = Backoff(budget=7, stable_s=60.0)
    quick = [backoff.after_exit(uptime_s=2.0) for _ in range(7)]
    assert quick == [1, 2, 4, 8, 16, 30, 30]
    assert backoff.after_exit(uptime_s=2.0) is None  # the 8th exit in a row: budget spent
    assert backoff.after_exit(uptime_s=61.0) == 1  # up for a minute: a new streak
    assert backoff.after_exit(uptime_s=1.0) == 2


@pytest.mark.timeout(60)
def test_a_child_that_runs_stably_between_crashes_keeps_its_restart_budget(tmp_path):
    launcher = Launcher(train_args(tmp_path, "--max-restarts", "1", "--stable-after", "1",
                                   "--duration", "8", "--progress-interval", "0.5"))
    # up for 1.3 s (stable at --stable-after 1), then exit 3: every restart after 1 s
    flaky = Script("flaky", "flaky", [], 0, tmp_path / "logs" / "flaky.log",
                   backoff=Backoff(budget=1, stable_s=1.0),
                   code="import sys, time; time.sleep(1.3); sys.exit(3)")
    launcher.children = [flaky]
    assert launcher.run() == 0  # the budget of 1 restart was never spent
    assert len(flaky.exit_codes) >= 2 and set(flaky.exit_codes) == {3}  # more than 1 + 1
    assert flaky.backoff.streak == 1
    assert json.loads((tmp_path / "run.json").read_text())["state"] == "finished"


@pytest.mark.timeout(90)
def test_a_spent_crash_budget_ends_the_run_with_exit_1_and_one_line_naming_the_child(tmp_path):
    # a learner that cannot start: its --torch-threads taken from a malformed variable
    env = dict(os.environ, COLLOIDNAV_TORCH_THREADS="many")
    t0 = time.monotonic()
    done = subprocess.run(
        [sys.executable, "-m", "colloidnav", "train", "--run-dir", str(tmp_path / "run"),
         "--actors", "0", "--no-evaluator", "--max-restarts", "1", "--duration", "80"],
        capture_output=True, text=True, timeout=85, env=env)
    assert done.returncode == 1
    assert time.monotonic() - t0 < 60
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("colloidnav train: error: learner keeps failing: exit status 1 "
                           "after 1 restart in a row"), done.stderr
    assert "--max-restarts 1" in last and "learner.log" in last
    info = json.loads((tmp_path / "run" / "run.json").read_text())
    assert info["state"] == "failed" and info["exit_code"] == 1


@pytest.mark.timeout(150)
def test_kill_9_of_the_launcher_takes_every_child_down(tmp_path):
    run = tmp_path / "run"
    launcher = subprocess.Popen(
        [sys.executable, "-m", "colloidnav", "train", "--run-dir", str(run), "--actors", "1",
         "--duration", "300", "--set", "actor.num_envs=4", "--set", "evaluator.episodes=2",
         "--set", "evaluator.maps=FreeSpace"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        from colloidnav.common.metrics import scrape

        def children() -> dict[str, dict]:
            try:
                return {p["name"]: p for p in json.loads((run / "processes.json").read_text())}
            except (OSError, json.JSONDecodeError):
                return {}

        def serving(entry: dict) -> bool:
            try:
                scrape(entry["metrics"], 1.0)
                return True
            except OSError:
                return False

        deadline = time.monotonic() + 100
        while time.monotonic() < deadline:  # every service up and serving its metrics
            procs = children()
            if len(procs) == 4 and all(p["pid"] for p in procs.values()) and all(
                    serving(p) for p in procs.values()):
                break
            time.sleep(1.0)
        else:
            raise AssertionError(f"the services did not come up: {children()}")
        pids = {name: p["pid"] for name, p in children().items()}
        assert set(pids) == {"replay", "learner", "actor-0", "evaluator"}
        launcher.kill()
        launcher.wait(10)
        # actors and the evaluator at once; the learner and replay after their final save
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not all(gone(pid) for pid in pids.values()):
            time.sleep(0.2)
        left = {name: pid for name, pid in pids.items() if not gone(pid)}
        assert not left, f"still running after the launcher's kill -9: {left}"
        lock = RunLock(run)  # the folder is free again once the last of them has exited
        while True:
            try:
                lock.acquire()
                break
            except UsageError:
                assert time.monotonic() < deadline, "the run folder stayed locked"
                time.sleep(0.2)
        lock.release()
    finally:
        if launcher.poll() is None:
            launcher.kill()
        for p in (children() if run.exists() else {}).values():
            if p.get("pid") and not gone(p["pid"]):
                os.kill(p["pid"], signal.SIGKILL)


@pytest.mark.timeout(60)
def test_a_second_launcher_on_a_run_folder_in_use_exits_2_naming_the_holder(tmp_path):
    holder = Launcher(train_args(tmp_path))  # holds the lock; starts nothing
    try:
        for extra in (["--resume"], []):
            done = subprocess.run(
                [sys.executable, "-m", "colloidnav", "train", "--run-dir", str(tmp_path),
                 "--duration", "1", *extra], capture_output=True, text=True, timeout=50)
            assert done.returncode == 2, done.stderr
            lines = done.stderr.strip().splitlines()
            assert len(lines) == 1 and f"in use by colloidnav train (pid {os.getpid()})" in lines[0]
            assert not (tmp_path / "run.json").exists()  # the second one wrote nothing
    finally:
        holder.lock.release()
    assert (tmp_path / "train.lock").read_text().strip() == str(os.getpid())
