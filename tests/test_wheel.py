"""The package as a user installs it: `python -m build` makes an sdist and a wheel that
`twine check` passes; the wheel, installed (not editable) in a new virtual environment,
gives the `colloidnav` command and the environments, and nothing named `common` or
`services` at the top of site-packages.

The new environment takes the dependencies (torch, numba, ...) from this one's
site-packages through a path file instead of downloading them again; the project itself comes
only from the wheel, and every check runs outside the source tree."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from conftest import run_until

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def run(cmd: list[str], cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    done = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout,
                          env=env)
    assert done.returncode == 0, f"{cmd}: {done.stdout[-2000:]}\n{done.stderr[-2000:]}"
    return done


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(a new venv's bin folder with the wheel installed, a folder outside the source)."""
    tmp = tmp_path_factory.mktemp("wheel")
    dist = tmp / "dist"
    run([sys.executable, "-m", "build", "--no-isolation", "--outdir", str(dist), str(ROOT)],
        cwd=tmp)
    (wheel,) = dist.glob("colloidnav-*.whl")
    (sdist,) = dist.glob("colloidnav-*.tar.gz")
    run([sys.executable, "-m", "twine", "check", "--strict", str(wheel), str(sdist)], cwd=tmp)
    tops = {name.split("/")[0] for name in zipfile.ZipFile(wheel).namelist()}
    assert tops == {"colloidnav", wheel.name.split("-py3")[0] + ".dist-info"}
    venv = tmp / "venv"
    run([sys.executable, "-m", "venv", "--without-pip", str(venv)], cwd=tmp)
    site = Path(sysconfig.get_path("purelib", vars={"base": str(venv)}))
    (site / "dependencies.pth").write_text(sysconfig.get_path("purelib") + "\n")
    run([sys.executable, "-m", "pip", "--python", str(venv / "bin" / "python"), "install",
         "--no-index", "--no-deps", str(wheel)], cwd=tmp)
    work = tmp / "work"
    work.mkdir()
    # The wheel's kernels are compiled into its own site-packages: once, before its processes.
    run([str(venv / "bin" / "python"), "-m", "colloidnav.precompile"], cwd=work)
    return venv / "bin", work


def test_the_wheel_installs_one_import_name(installed: tuple[Path, Path]) -> None:
    bin_dir, work = installed
    python = str(bin_dir / "python")
    where = run([python, "-c", "import colloidnav; print(colloidnav.__file__)"], cwd=work)
    assert str(bin_dir.parent) in where.stdout  # the wheel's copy, not the checkout
    for bare in ("common", "services"):
        done = subprocess.run([python, "-c", f"import {bare}"], cwd=work, capture_output=True)
        assert done.returncode != 0, bare
    version = run([str(bin_dir / "colloidnav"), "--version"], cwd=work)
    assert version.stdout.strip().startswith("colloidnav 0.")
    run([python, "-c", "import gymnasium as gym; "
                       "gym.make('colloidnav:ColloidNav/Moon-v0').reset(seed=0)"], cwd=work)
    shipped = run([python, "-c",
                   "import colloidnav; print(colloidnav.DEFAULT_POLICY.stat().st_size)"], cwd=work)
    assert int(shipped.stdout) > 100_000


def test_a_short_training_runs_from_the_wheel(installed: tuple[Path, Path]) -> None:
    bin_dir, work = installed
    sets = ["actor.num_envs=8", "replay.min_size=200", "learner.batch_size=32",
            "evaluator.episodes=4"]
    progress = work / "run" / "progress.csv"

    def rows() -> list[dict]:
        with open(progress) as f:
            return list(csv.DictReader(f))

    # Until a progress row shows both counters moving (then SIGTERM), not a fixed 20 s.
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    code, out = run_until(
        [str(bin_dir / "colloidnav"), "train", "--actors", "1", "--duration", "300",
         "--run-dir", str(work / "run"), "--max-restarts", "0", "--progress-interval", "1",
         *[arg for s in sets for arg in ("--set", s)]],
        lambda: int(rows()[-1]["env_steps"]) > 0 and int(rows()[-1]["updates"]) > 0,
        work / "train.log", timeout=300, env=env, cwd=work)
    assert code == 0, out
    state = json.loads((work / "run" / "run.json").read_text())
    assert state["state"] == "finished" and state["exit_code"] == 0
    last = rows()[-1]
    assert int(last["env_steps"]) > 0 and int(last["updates"]) > 0
