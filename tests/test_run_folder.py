"""The run folder read back: `colloidnav status` and `colloidnav plot`, on made-up runs and on a
short real one."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from colloidnav.common.runfolder import ProgressWriter, progress_columns, read_progress
from colloidnav.services.plot import plot_run, success_curves
from colloidnav.services.status import format_status, run_status

from conftest import run_until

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


@pytest.mark.slow
def test_a_short_training_run_writes_progress_status_and_plots(tmp_path):
    run_dir = tmp_path / "run"
    sets = ["actor.maps=FreeSpace", "actor.map_weights=1.0", "actor.num_envs=8",
            "evaluator.maps=FreeSpace", "evaluator.interval_s=5", "evaluator.episodes=4",
            "replay.min_size=200", "learner.batch_size=32"]
    cmd = [sys.executable, "-m", "colloidnav", "train", "--actors", "1", "--duration", "300",
           "--run-dir", str(run_dir), "--progress-interval", "1", "--max-restarts", "0"]
    for s in sets:
        cmd += ["--set", s]

    def ready() -> bool:  # what the checks below need, rather than a fixed 25 s
        rows = read_progress(run_dir / "progress.csv")
        return len(rows) >= 10 and rows[-1]["updates"] > 0 and rows[-1]["loss"] is not None \
            and any(r["success_FreeSpace"] is not None for r in rows)

    code, out = run_until(cmd, ready, tmp_path / "train.log", timeout=240)
    assert code == 0, out
    rows = read_progress(run_dir / "progress.csv")
    assert len(rows) >= 10
    header = (run_dir / "progress.csv").read_text().splitlines()[0].split(",")
    assert header == progress_columns(["FreeSpace"])
    last = rows[-1]
    assert last["env_steps"] > 0 and last["updates"] > 0 and last["replay_size"] > 0
    assert last["loss"] is not None and last["mean_q"] is not None and last["epsilon"] > 0
    steps = [r["env_steps"] for r in rows]
    assert steps == sorted(steps) and rows[-1]["time_s"] > rows[0]["time_s"]
    assert any(r["success_FreeSpace"] is not None for r in rows)
    st = run_status(run_dir)
    assert st["state"] == "finished" and st["exit_code"] == 0
    assert st["counters"]["env_steps"] == int(last["env_steps"])
    assert st["last_evaluation"] and not any(p["alive"] for p in st["processes"])
    assert len(plot_run(run_dir)) == 2
    # Every process talked CURVE with the run's own keys, within its role.
    keys = run_dir / "keys"
    assert sorted(p.name for p in keys.glob("*.key_secret")) == [
        "actor.key_secret", "evaluator.key_secret", "learner.key_secret",
        "replay-server.key_secret", "weights-server.key_secret"]
    assert all(p.stat().st_mode & 0o077 == 0 for p in keys.glob("*.key_secret"))
    assert f"--keys {keys}" in json.loads((run_dir / "run.json").read_text())["join"]
    replay_log = (run_dir / "logs" / "replay.log").read_text()
    assert "keys=curve" in replay_log
    assert "forbidden" not in replay_log and "refused" not in replay_log, replay_log
