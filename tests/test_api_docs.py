"""Every example of docs/api.md runs: the blocks in order, in one fresh interpreter, in a
folder where `runs/my-run` is a run folder (an untrained default network's checkpoint)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

from colloidnav.common.agent.policy import QNetworkPolicy
from colloidnav.services.bench.imitation import save_policy

ROOT = Path(__file__).resolve().parents[1]


def test_every_example_of_the_api_page_runs(tmp_path: Path) -> None:
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "docs" / "api.md").read_text(),
                        flags=re.S)
    assert len(blocks) >= 4
    save_policy(QNetworkPolicy.untrained("goal-overlay", seed=0, proxy="seen"),
                tmp_path / "runs" / "my-run" / "checkpoints" / "ckpt-0000000001.pt", 1)
    script = tmp_path / "examples.py"
    script.write_text("\n".join(blocks))
    done = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    out = done.stdout
    assert "Discrete(2)" in out and "unknown reset option 'target'" in out
    assert "success " in out and "arrival_time" in out


def test_the_public_names_are_importable_from_colloidnav() -> None:
    import colloidnav

    for name in colloidnav.__all__:
        assert getattr(colloidnav, name) is not None, name
    assert set(colloidnav.__all__) <= set(dir(colloidnav))
