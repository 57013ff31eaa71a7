"""`colloidnav train --tensorboard`: progress rows as TensorBoard events in RUN/tensorboard."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

# tensorboard is in the dev extra: a missing package fails here rather than skipping.
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from colloidnav.common.runfolder import (
    ProgressWriter,
    TensorBoardWriter,
    progress_columns,
    read_progress,
)
from colloidnav.services import cli
from colloidnav.services.launcher.train import Launcher

ROOT = Path(__file__).resolve().parents[1]
MAPS = ["empty", "maze"]


def rows() -> list[dict]:
    return [
        {"time_s": 2.0, "env_steps": 1000, "updates": 0, "env_steps_per_s": 500.0,
         "updates_per_s": 0.0, "loss": None, "mean_q": None, "epsilon": 0.4,
         "replay_size": 1000},
        {"time_s": 4.0, "env_steps": 2500, "updates": 30, "env_steps_per_s": 750.0,
         "updates_per_s": 15.0, "loss": 0.25, "mean_q": 1.5, "epsilon": 0.4,
         "replay_size": 2500, "success_empty": 0.5, "success_maze": 0.0},
        {"time_s": 6.0, "env_steps": 4000, "updates": 70, "env_steps_per_s": 750.0,
         "updates_per_s": 20.0, "loss": 0.125, "mean_q": 2.0, "epsilon": 0.4,
         "replay_size": 4000, "success_empty": 0.75, "success_maze": float("nan")},
    ]


def read_events(log_dir: Path) -> EventAccumulator:
    acc = EventAccumulator(str(log_dir), size_guidance={"scalars": 0})
    acc.Reload()
    return acc


def test_launcher_rows_are_written_as_tensorboard_scalars(tmp_path: Path) -> None:
    """Launcher.write_progress, the launcher's one way to write a row: progress.csv and
    the same scalars as events, env_steps as the step."""
    fake = SimpleNamespace(
        progress=ProgressWriter(tmp_path / "progress.csv", progress_columns(MAPS)),
        tensorboard=TensorBoardWriter(tmp_path),
    )
    for row in rows():
        Launcher.write_progress(fake, row)
    fake.tensorboard.close()

    acc = read_events(tmp_path / "tensorboard")
    tags = set(acc.Tags()["scalars"])
    assert tags == {"loss", "mean_q", "epsilon", "updates_per_s", "env_steps_per_s",
                    "replay_size", "success/empty", "success/maze"}

    def series(tag: str) -> list[tuple[int, float]]:
        return [(e.step, pytest.approx(e.value)) for e in acc.Scalars(tag)]

    assert series("loss") == [(2500, 0.25), (4000, 0.125)]  # an unknown value is skipped
    assert series("env_steps_per_s") == [(1000, 500.0), (2500, 750.0), (4000, 750.0)]
    assert series("replay_size") == [(1000, 1000.0), (2500, 2500.0), (4000, 4000.0)]
    assert series("success/empty") == [(2500, 0.5), (4000, 0.75)]
    assert series("success/maze") == [(2500, 0.0)]  # NaN is not written

    # The events carry what progress.csv carries.
    csv_rows = read_progress(tmp_path / "progress.csv")
    assert [r["env_steps"] for r in csv_rows] == [e.step for e in acc.Scalars("epsilon")]
    assert [r["mean_q"] for r in csv_rows if r["mean_q"] is not None] == [
        e.value for e in acc.Scalars("mean_q")]


def test_without_the_flag_no_event_files(tmp_path: Path) -> None:
    fake = SimpleNamespace(
        progress=ProgressWriter(tmp_path / "progress.csv", progress_columns(MAPS)),
        tensorboard=None,
    )
    Launcher.write_progress(fake, rows()[1])
    assert not (tmp_path / "tensorboard").exists()
    assert len(read_progress(tmp_path / "progress.csv")) == 1


def test_tensorboard_is_imported_only_with_the_flag() -> None:
    code = ("import sys, colloidnav.services.launcher.train, colloidnav.common.runfolder; "
            "print(any(m == 'tensorboard' or m.startswith(('tensorboard.', "
            "'torch.utils.tensorboard')) for m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, check=True, timeout=120)
    assert out.stdout.strip() == "False"


def test_flag_without_the_package_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys) -> None:
    # A None entry in sys.modules makes the import fail as if the package were absent.
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)
    run_dir = tmp_path / "run"
    code = cli.main(["train", "--tensorboard", "--run-dir", str(run_dir), "--duration", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and "tensorboard" in err[0] and err[0].startswith("colloidnav train:")
    assert not (run_dir / "checkpoints").exists()  # stopped before any child or folder
