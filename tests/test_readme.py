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
