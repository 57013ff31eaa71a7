"""The whole system for real: replay, learner, actors and evaluator as processes on loopback."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from colloidnav.common.agent.policy import QNetworkPolicy, load_checkpoint_payload, load_policy
from colloidnav.common.config import load_config
from colloidnav.common.metrics import scrape, total
from colloidnav.common.params import PhysicsParams
from colloidnav.common.runfolder import read_eval_log
from colloidnav.common.sim.mapgen import get_map
from colloidnav.services.evaluator.main import evaluate

FREE_SPACE_ONLY = [
    "actor.maps=FreeSpace",
    "actor.map_weights=1.0",
    "evaluator.maps=FreeSpace",
    "evaluator.interval_s=10",
    "evaluator.episodes=16",
    "replay.min_size=1000",
    "learner.checkpoint_interval_s=10",
]

pytestmark = pytest.mark.slow


def start_training(run_dir: Path, duration: float, extra: list[str] = ()) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "colloidnav", "train", "--actors", "2",
           "--duration", str(duration), "--run-dir", str(run_dir), "--seed", "1"]
    for item in [*FREE_SPACE_ONLY, *extra]:
        cmd += ["--set", item]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def processes(run_dir: Path) -> dict[str, dict]:
    return {p["name"]: p for p in json.loads((run_dir / "processes.json").read_text())}


def metric(run_dir: Path, name: str, metric_name: str) -> float:
    try:
        return total(scrape(processes(run_dir)[name]["metrics"], 2.0), metric_name)
    except (OSError, KeyError, json.JSONDecodeError):
        return -1.0


def wait_for(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(1.0)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


@pytest.mark.skipif(os.environ.get("COLLOIDNAV_LEARNING_TEST") != "1",
                    reason="a learning benchmark (3 minutes alone on the machine), not part of "
                           "make test: COLLOIDNAV_LEARNING_TEST=1 runs it")
def test_training_learns_free_space_navigation(tmp_path):
    """How well the agent learns: timed, so it needs the machine to itself (run it alone:
    COLLOIDNAV_LEARNING_TEST=1 python -m pytest -n 0 tests/test_system.py -k learns)."""
    run_dir = tmp_path / "run"
    # 180 s: about 25 s of start-up, then 4,000-5,000 updates on the shared 2 cores; at
    # 110 s (about 2,300 updates) a CI run once stopped at 50% while still climbing.
    proc = start_training(run_dir, duration=180)
    out, _ = proc.communicate(timeout=320)
    assert proc.returncode == 0, out
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["updates"] > 1000 and summary["env_steps"] > 20_000
    assert (run_dir / "config.toml").exists() and (run_dir / "eval.jsonl").exists()
    targets = json.loads((run_dir / "prometheus" / "targets.json").read_text())
    assert {g["labels"]["service"] for g in targets} == {"replay", "learner", "actor", "evaluator"}

    config = load_config()
    kwargs = dict(episodes=64, seed=777, distance_range=(20.0, 40.0),
                  params=PhysicsParams(),
                  max_steps=config.env.max_episode_steps)
    free = get_map("FreeSpace")
    trained = evaluate(load_policy(run_dir), free, **kwargs)
    untrained = evaluate(QNetworkPolicy.untrained(config.learner.network), free, **kwargs)
    # Some untrained networks already reach 70-80% of these tasks (a random read-out of the
    # target is often "ON when ahead"), but slowly; trained ones reach nearly all, faster.
    assert trained["success_rate"] >= max(0.9, untrained["success_rate"] + 0.15), (
        trained, untrained)
    assert trained["mean_arrival_time"] < 0.8 * untrained["mean_arrival_time"], (
        trained, untrained)


def test_kill_actor_and_learner_the_run_recovers(tmp_path):
    run_dir = tmp_path / "run"
    proc = start_training(run_dir, duration=300)
    try:
        wait_for(lambda: (run_dir / "processes.json").exists(), 30, "processes.json")
        wait_for(lambda: metric(run_dir, "learner", "colloidnav_learner_updates_total") > 200,
                 90, "the learner to make 200 updates")

        # kill -9 an actor: the launcher restarts it and the run goes on.
        actor_pid = processes(run_dir)["actor-0"]["pid"]
        os.kill(actor_pid, signal.SIGKILL)
        wait_for(lambda: processes(run_dir)["actor-0"]["restarts"] >= 1
                 and processes(run_dir)["actor-0"]["pid"] not in (None, actor_pid),
                 30, "actor-0 to be restarted")
        wait_for(lambda: metric(run_dir, "actor-0", "colloidnav_actor_env_steps_total") > 0,
                 60, "the restarted actor to step")

        # kill -9 the learner after a checkpoint: it resumes, versions keep growing, and the
        # replay server keeps every transition it had.
        wait_for(lambda: any((run_dir / "checkpoints").glob("ckpt-*.pt")), 30, "a checkpoint")
        size_before = metric(run_dir, "replay", "colloidnav_replay_size")
        version_before = metric(run_dir, "learner", "colloidnav_learner_weights_version")
        learner_pid = processes(run_dir)["learner"]["pid"]
        os.kill(learner_pid, signal.SIGKILL)
        wait_for(lambda: processes(run_dir)["learner"]["pid"] not in (None, learner_pid),
                 30, "the learner to be restarted")
        wait_for(
            lambda: metric(run_dir, "learner", "colloidnav_learner_weights_version")
            > version_before,
            90, "the resumed learner to publish past its version before the kill",
        )
        assert metric(run_dir, "replay", "colloidnav_replay_size") >= size_before

        # kill -9 the replay server: it comes back (from its snapshot, if one was written),
        # actors reconnect and insert again, and the learner resumes updating.
        replay_pid = processes(run_dir)["replay"]["pid"]
        os.kill(replay_pid, signal.SIGKILL)
        wait_for(lambda: processes(run_dir)["replay"]["pid"] not in (None, replay_pid),
                 30, "the replay server to be restarted")
        wait_for(lambda: metric(run_dir, "replay", "colloidnav_replay_inserts_total") > 2000,
                 90, "actors to insert into the restarted replay server")
        updates_after = metric(run_dir, "learner", "colloidnav_learner_updates_total")
        wait_for(lambda: metric(run_dir, "learner", "colloidnav_learner_updates_total")
                 > updates_after + 50, 90, "the learner to update from the new replay")
    finally:
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0, out
    checkpoints = sorted((run_dir / "checkpoints").glob("ckpt-*.pt"))
    assert checkpoints, "no final checkpoint"
    summary = json.loads((run_dir / "summary.json").read_text())
    assert np.isfinite(summary["updates"])

    # The run end to end, as the learning run below checks it besides how well the agent
    # learned: counters summed over the restarts, the run folder, and a final checkpoint
    # that loads as a policy and plays.
    assert summary["updates"] > 200 and summary["env_steps"] > 2000, summary
    assert (run_dir / "config.toml").exists()
    evaluations = read_eval_log(run_dir / "eval.jsonl")
    assert evaluations and all("FreeSpace" in e["results"] for e in evaluations), evaluations
    targets = json.loads((run_dir / "prometheus" / "targets.json").read_text())
    assert {g["labels"]["service"] for g in targets} == {"replay", "learner", "actor", "evaluator"}
    # the resumed learner made more than 50 updates from the restarted replay
    assert load_checkpoint_payload(run_dir)["learner"]["updates"] > 50
    config = load_config()
    result = evaluate(load_policy(run_dir), get_map("FreeSpace"), episodes=8, seed=777,
                      distance_range=(20.0, 40.0), params=PhysicsParams(),
                      max_steps=config.env.max_episode_steps)
    assert result["episodes"] == 8 and 0.0 <= result["success_rate"] <= 1.0, result
