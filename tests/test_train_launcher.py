"""`colloidnav train`'s supervision and bookkeeping, without training."""

from __future__ import annotations

import json
import logging
import time

from colloidnav.common.runfolder import ProgressWriter, progress_columns, read_progress
from colloidnav.services.launcher.progress import MonotoneSum
from colloidnav.services.launcher.supervision import Backoff
from colloidnav.services.launcher.train import Child, Launcher

from conftest import cli, train_args


def test_resume_without_a_run_dir_exits_2():
    done = cli("train", "--resume", "--duration", "1")
    assert done.returncode == 2 and "--run-dir" in done.stderr and "Traceback" not in done.stderr


def test_resume_of_a_folder_without_a_run_exits_2(tmp_path):
    done = cli("train", "--resume", "--run-dir", str(tmp_path / "nothing"), "--duration", "1")
    assert done.returncode == 2 and "no run to resume" in done.stderr
    assert not (tmp_path / "nothing").exists()


def test_a_fresh_run_refuses_a_folder_that_holds_one(tmp_path):
    (tmp_path / "progress.csv").write_text("time_s\n1\n")
    done = cli("train", "--run-dir", str(tmp_path), "--duration", "1")
    assert done.returncode == 2 and "--resume" in done.stderr


def test_a_bad_setting_stops_train_before_any_process_starts(tmp_path):
    done = cli("train", "--run-dir", str(tmp_path / "run"), "--set", "learner.network=bogus")
    assert done.returncode == 2 and "learner.network" in done.stderr
    assert not (tmp_path / "run").exists()


def test_resume_uses_the_runs_config(tmp_path):
    Launcher(train_args(tmp_path, "--set", "learner.lr=0.0005")).lock.release()  # config.toml
    resumed = Launcher(train_args(tmp_path, "--resume", "--set", "learner.batch_size=64"))
    assert resumed.config.learner.lr == 0.0005 and resumed.config.learner.batch_size == 64


def test_a_child_that_exhausts_its_restarts_stops_the_run_with_exit_1(tmp_path):
    launcher = Launcher(train_args(tmp_path, "--max-restarts", "1", "--duration", "120",
                                   "--progress-interval", "0.5"))
    # a child that fails at once: `colloidnav config` with a malformed override exits 2
    bad = Child("bad", "config", ["--set", "malformed"], 0, tmp_path / "logs" / "bad.log",
                backoff=Backoff(budget=1))
    launcher.children = [bad]
    t0 = time.monotonic()
    assert launcher.run() == 1
    assert time.monotonic() - t0 < 60
    assert bad.restarts == 1 and bad.exit_codes == [2, 2]
    info = json.loads((tmp_path / "run.json").read_text())
    assert info["state"] == "failed" and info["exit_code"] == 1 and "bad" in info["error"]
    assert json.loads((tmp_path / "summary.json").read_text())["error"]


def test_counters_survive_process_restarts():
    total = MonotoneSum(start=100)
    total.update("actor-0", 50)
    total.update("actor-1", 30)
    assert total.total == 180
    total.update("actor-0", 10)  # restarted: its 50 are kept
    assert total.total == 190
    total.update("actor-0", 25)
    assert total.total == 205


def test_progress_rows_and_a_header_change(tmp_path):
    path = tmp_path / "progress.csv"
    writer = ProgressWriter(path, progress_columns(["FreeSpace"]))
    writer.write({"time_s": 1.0, "env_steps": 10, "loss": float("nan"), "success_FreeSpace": 0.5})
    rows = read_progress(path)
    assert rows == [{**dict.fromkeys(progress_columns(["FreeSpace"])),
                     "time_s": 1.0, "env_steps": 10.0, "success_FreeSpace": 0.5}]
    # other evaluation maps: the file is rewritten with the new columns, rows kept
    ProgressWriter(path, progress_columns(["FreeSpace", "Moon"])).write({"time_s": 2.0})
    rows = read_progress(path)
    assert [r["time_s"] for r in rows] == [1.0, 2.0] and "success_Moon" in rows[0]
    assert path.read_text().splitlines()[0].split(",")[:9] == [
        "time_s", "env_steps", "updates", "env_steps_per_s", "updates_per_s", "loss", "mean_q",
        "epsilon", "replay_size"]


def test_launcher_passes_its_log_flags_to_children_and_logs_json(tmp_path):
    import io

    from colloidnav.common.logsetup import setup_logging

    launcher = Launcher(train_args(tmp_path, "--log-format", "json", "--log-level", "debug"))
    for child in launcher.children:
        flags = " ".join(child.args)
        assert "--log-format json" in flags and "--log-level DEBUG" in flags, child.name
    out = io.StringIO()
    setup_logging("train", "INFO", "json", stream=out)
    try:
        launcher.log("hello", logging.WARNING)
    finally:
        setup_logging("train", "WARNING", "text")
    record = json.loads(out.getvalue())
    assert record["message"] == "hello" and record["level"] == "WARNING"
    assert record["service"] == "train"
