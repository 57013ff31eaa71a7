"""The README's walk-through, run as written: train for half a minute, status, plot, evaluate."""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from colloidnav.common.config import load_config
from colloidnav.common.runfolder import progress_columns, read_eval_log, read_progress
from colloidnav.services.status import run_status

ROOT = Path(__file__).resolve().parents[1]


def walkthrough() -> list[str]:
    """The commands of the first bash block under '## Running'."""
    text = (ROOT / "README.md").read_text()
    section = text.split("\n## Running", 1)[1]
    block = re.search(r"```bash\n(.*?)```", section, re.S).group(1)
    return [line.split("  #", 1)[0].strip() for line in block.splitlines() if line.strip()]


def test_the_walkthrough_names_the_four_steps() -> None:
    commands = walkthrough()
    assert [shlex.split(c)[1] for c in commands] == ["train", "status", "plot", "evaluator"]


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_the_readme_walkthrough_works_word_for_word(tmp_path: Path) -> None:
    env = {**os.environ, "COLLOIDNAV_SET": ""}
    bin_dir = Path(sys.executable).parent
    outputs = []
    for command in walkthrough():
        args = shlex.split(command)
        args[0] = str(bin_dir / args[0]) if (bin_dir / args[0]).exists() else args[0]
        done = subprocess.run(args, cwd=tmp_path, env=env, capture_output=True, text=True,
                              timeout=300)
        assert done.returncode == 0, f"{command}: {done.stderr[-2000:]}"
        outputs.append(done.stdout)
    run = tmp_path / "runs" / "demo"
    logs = {name: (run / "logs" / f"{name}.log").read_text()[-1500:]
            for name in ("evaluator", "learner") if (run / "logs" / f"{name}.log").exists()}
    assert (run / "progress.csv").exists() and (run / "eval.jsonl").exists(), (outputs[0], logs)
    assert "finished" in outputs[1]  # status of a finished run
    assert (run / "plots" / "success.png").stat().st_size > 10_000
    result = json.loads(outputs[3].strip().splitlines()[-1])
    assert result["episodes"] == 100 and 0.0 <= result["success_rate"] <= 1.0
    check_the_run_folder(run)


def check_the_run_folder(run: Path) -> None:
    """What the walk-through's run left: progress rows in order, the status, the summary and
    the scrape targets agreeing, and every process talking CURVE with the run's own keys."""
    config = load_config(run / "config.toml")
    rows = read_progress(run / "progress.csv")
    header = (run / "progress.csv").read_text().splitlines()[0].split(",")
    assert header == progress_columns(list(config.evaluator.maps))
    assert len(rows) >= 3 and [r["time_s"] for r in rows] == sorted(r["time_s"] for r in rows)
    last = rows[-1]
    assert last["env_steps"] > 0 and last["updates"] > 0 and last["replay_size"] > 0
    assert last["loss"] is not None and last["mean_q"] is not None and last["epsilon"] > 0
    st = run_status(run)
    assert st["state"] == "finished" and st["exit_code"] == 0
    assert st["last_evaluation"] and not any(p["alive"] for p in st["processes"])
    summary = json.loads((run / "summary.json").read_text())
    assert summary["updates"] >= last["updates"] and summary["env_steps"] >= last["env_steps"]
    assert st["latest_checkpoint"] and read_eval_log(run / "eval.jsonl")
    targets = json.loads((run / "prometheus" / "targets.json").read_text())
    assert {g["labels"]["service"] for g in targets} == {"replay", "learner", "actor", "evaluator"}
    keys = run / "keys"
    assert sorted(p.name for p in keys.glob("*.key_secret")) == [
        "actor.key_secret", "evaluator.key_secret", "learner.key_secret",
        "replay-server.key_secret", "weights-server.key_secret"]
    assert all(p.stat().st_mode & 0o077 == 0 for p in keys.glob("*.key_secret"))
    assert f"--keys {keys}" in json.loads((run / "run.json").read_text())["join"]
    replay_log = (run / "logs" / "replay.log").read_text()
    assert "keys=curve" in replay_log
    assert "forbidden" not in replay_log and "refused" not in replay_log, replay_log
