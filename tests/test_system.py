"""How well the whole system learns: replay, learner, actors and evaluator as processes on
loopback, timed, so not part of `make test` (the kills and restarts of a live run are
tests/test_bench_chaos.py's; the run folder, end to end, tests/test_readme.py's)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from colloidnav.common.agent.policy import QNetworkPolicy, load_policy
from colloidnav.common.config import load_config
from colloidnav.common.params import PhysicsParams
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
