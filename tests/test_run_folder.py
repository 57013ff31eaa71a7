"""The run folder read back: `colloidnav status` and `colloidnav plot`, on made-up runs (a
real one: tests/test_readme.py's walk-through)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from colloidnav.common.runfolder import ProgressWriter, progress_columns, read_progress
from colloidnav.services.plot import plot_run, success_curves
from colloidnav.services.status import format_status, run_status

MAPS = ["FreeSpace", "Moon"]


def make_run(run_dir, *, state="finished", launcher_pid=None, child_pid=None):
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "checkpoints").mkdir(exist_ok=True)
    (run_dir / "checkpoints" / "ckpt-0000000100.pt").write_bytes(b"")
    info = {"replay": "tcp://127.0.0.1:1", "learner": "tcp://127.0.0.1:2", "state": state,
            "launcher_pid": launcher_pid, "join": "colloidnav actor ...", "started": "then"}
    if state != "running":
        info.update(exit_code=0, finished="now", error=None)
    (run_dir / "run.json").write_text(json.dumps(info))
    (run_dir / "processes.json").write_text(json.dumps([
        {"name": "learner", "role": "learner", "pid": child_pid, "restarts": 1},
        {"name": "actor-0", "role": "actor", "pid": None, "restarts": 0},
    ]))
    writer = ProgressWriter(run_dir / "progress.csv", progress_columns(MAPS))
    for i in range(5):
        writer.write({"time_s": 10.0 * i, "env_steps": 1000 * i, "updates": 10 * i,
                      "env_steps_per_s": 100.0, "updates_per_s": 1.0,
                      "loss": 0.1 / (i + 1) if i else None, "mean_q": 0.1 * i,
                      "epsilon": 0.2, "replay_size": 1000 * i,
                      "success_FreeSpace": 0.2 * i if i >= 2 else None})
    with open(run_dir / "eval.jsonl", "w") as f:
        for t, rate in ((15.0, 0.5), (35.0, 0.9)):
            f.write(json.dumps({"time_s": t, "env_steps": -1, "updates": 1, "weights_version": 7,
                                "results": {m: {"success_rate": rate} for m in MAPS}}) + "\n")
        f.write('{"time_s": 40, "res')  # a line cut short by a kill
    return run_dir


def test_status_of_a_finished_run(tmp_path):
    st = run_status(make_run(tmp_path / "run", child_pid=os.getpid()))
    assert st["state"] == "finished" and st["exit_code"] == 0
    assert not any(p["alive"] for p in st["processes"])  # a finished run has nothing alive
    assert st["counters"]["env_steps"] == 4000 and st["counters"]["updates"] == 40
    assert st["counters"]["loss"] == pytest.approx(0.02)
    assert st["evaluations"] == 2
    assert st["last_evaluation"]["success_rate"] == {"FreeSpace": 0.9, "Moon": 0.9}
    assert st["latest_checkpoint"].endswith("ckpt-0000000100.pt")
    text = format_status(st)
    assert "finished" in text and "4,000" in text and "Moon 90%" in text


def test_status_of_a_running_run_shows_live_processes(tmp_path):
    me = os.getpid()
    st = run_status(make_run(tmp_path / "run", state="running", launcher_pid=me, child_pid=me))
    assert st["state"] == "running"
    alive = {p["name"]: p["alive"] for p in st["processes"]}
    assert alive == {"learner": True, "actor-0": False}
    assert "learner up, 1 restarts" in format_status(st) and st["join"]


def test_a_run_whose_launcher_vanished_is_stopped(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    st = run_status(make_run(tmp_path / "run", state="running", launcher_pid=dead.pid))
    assert st["state"] == "stopped" and st["join"] is None


def test_status_json_on_the_command_line(tmp_path):
    run_dir = make_run(tmp_path / "run")
    done = subprocess.run([sys.executable, "-m", "colloidnav", "status", str(run_dir),
                           "--json"], capture_output=True, text=True, check=True)
    assert json.loads(done.stdout)["counters"]["updates"] == 40
    done = subprocess.run([sys.executable, "-m", "colloidnav", "status", str(tmp_path)],
                          capture_output=True, text=True)
    assert done.returncode == 2 and "not a run folder" in done.stderr


def test_success_curves_place_evaluations_at_their_env_steps(tmp_path):
    run_dir = make_run(tmp_path / "run")
    curves = success_curves(run_dir, read_progress(run_dir / "progress.csv"))
    x, y = curves["Moon"]
    assert list(x) == [1500.0, 3500.0] and list(y) == [0.5, 0.9]  # t 15 s, 35 s -> steps
    (run_dir / "eval.jsonl").unlink()  # then the success columns of progress.csv
    x, y = success_curves(run_dir, read_progress(run_dir / "progress.csv"))["FreeSpace"]
    assert list(x) == [2000.0, 3000.0, 4000.0]


def test_plot_writes_pngs(tmp_path):
    run_dir = make_run(tmp_path / "run")
    written = plot_run(run_dir)
    assert [p.name for p in written] == ["success.png", "training.png"]
    for path in written:
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000
