"""The files of a run folder that `colloidnav train` writes and `status` and `plot` read.

- run.json: the join addresses, the launcher's pid, the run's state (running, finished,
  failed) with its exit code, and the code it runs: colloidnav's version and, in a git
  checkout, its commit (`code_commit`; "+dirty" with uncommitted changes);
- processes.json: each child process, its pid (null when down) and its restarts;
- progress.csv: one row per progress interval (Stable-Baselines3's convention), the columns
  of PROGRESS_FIELDS then `success_<map>`, the latest greedy success rate of each evaluation
  map (empty until the first evaluation); an unknown value is an empty cell;
- tensorboard/: with `train --tensorboard`, TensorBoard event files of the same scalars as
  progress.csv at each row, env_steps as the step (see TensorBoardWriter);
- eval.jsonl: one JSON object per evaluation (written by the evaluator);
- summary.json: written when the run stops.

A full disk does not stop the launcher: a progress row or JSON file it cannot write is
logged and skipped (the files already there stay whole) and written again at the next row.
"""

from __future__ import annotations

import csv
import errno
import io
import json
import logging
import math
import os
from pathlib import Path
from typing import Any


def code_commit() -> str:
    """The commit of the git checkout this code runs from ("+dirty" where tracked files
    differ from it), or "unknown" (an installed wheel, or no git)."""
    import subprocess

    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "-C", str(here), "rev-parse", "--short", "HEAD"],
                                capture_output=True, text=True, timeout=10, check=True)
        dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain",
                                "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10, check=True)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return commit.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


PROGRESS_FIELDS = (
    "time_s",
    "env_steps",
    "updates",
    "env_steps_per_s",
    "updates_per_s",
    "loss",
    "mean_q",
    "epsilon",
    "replay_size",
)
SUCCESS_PREFIX = "success_"
FULL_DISK = (errno.ENOSPC, errno.EDQUOT)
"""The errnos of a full disk (or quota), which the launcher's writes log and skip."""

log = logging.getLogger("colloidnav.runfolder")


def _full_disk(exc: OSError, path: Path) -> None:
    """Log a write skipped for a full disk; any other error is raised."""
    if exc.errno not in FULL_DISK:
        raise exc
    log.warning("could not write %s (skipped, written again later): %s", path, exc)


def progress_columns(eval_maps: list[str]) -> list[str]:
    return [*PROGRESS_FIELDS, *(SUCCESS_PREFIX + name for name in eval_maps)]


def _cell(value: Any) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return ""
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


class ProgressWriter:
    """Appends rows to progress.csv; a file with other columns is rewritten with these."""

    def __init__(self, path: Path, columns: list[str]) -> None:
        self.path = Path(path)
        self.columns = list(columns)
        if self.path.exists():
            with open(self.path, newline="") as f:
                header = next(csv.reader(f), None)
            if header != self.columns:
                rows = read_progress(self.path)
                self._write_header()
                for row in rows:
                    self.write(row)
        else:
            self._write_header()

    def _write_header(self) -> None:
        with open(self.path, "w", newline="") as f:
            csv.writer(f).writerow(self.columns)

    def write(self, row: dict[str, Any]) -> None:
        """Append one row; on a full disk the row is skipped and no part of it is left."""
        line = io.StringIO()
        csv.writer(line).writerow([_cell(row.get(c)) for c in self.columns])
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        size = os.fstat(fd).st_size
        try:
            view = memoryview(line.getvalue().encode())
            while view:
                view = view[os.write(fd, view) :]
        except OSError as exc:
            os.ftruncate(fd, size)
            _full_disk(exc, self.path)
        finally:
            os.close(fd)


TENSORBOARD_DIR = "tensorboard"
# progress.csv's columns written as TensorBoard scalars (the success_<map> columns too).
TENSORBOARD_FIELDS = ("loss", "mean_q", "epsilon", "updates_per_s", "env_steps_per_s",
                      "replay_size")


class TensorBoardWriter:
    """Writes each progress row's scalars as TensorBoard events into RUN_DIR/tensorboard/,
    at step env_steps: `loss`, `mean_q`, ..., and `success/<map>` for each evaluation map.
    Unknown (empty) values are skipped. Needs the `tensorboard` package (the optional extra
    `pip install colloidnav[tensorboard]`), imported only here."""

    def __init__(self, run_dir: Path) -> None:
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError as e:  # torch's module imports tensorboard
            from colloidnav.common.cliutil import UsageError

            raise UsageError(
                "--tensorboard needs the tensorboard package: pip install tensorboard "
                f"(or colloidnav[tensorboard]) ({e})"
            ) from None
        self.log_dir = Path(run_dir) / TENSORBOARD_DIR
        self.writer = SummaryWriter(log_dir=str(self.log_dir))

    @staticmethod
    def scalars(row: dict[str, Any]) -> dict[str, float]:
        """The row's finite scalars under their TensorBoard tags."""
        out: dict[str, float] = {}
        for key, value in row.items():
            if key in TENSORBOARD_FIELDS:
                tag = key
            elif key.startswith(SUCCESS_PREFIX):
                tag = "success/" + key[len(SUCCESS_PREFIX):]
            else:
                continue
            if isinstance(value, int | float) and math.isfinite(value):
                out[tag] = float(value)
        return out

    def write(self, row: dict[str, Any]) -> None:
        step = int(row.get("env_steps") or 0)
        for tag, value in self.scalars(row).items():
            self.writer.add_scalar(tag, value, global_step=step)
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()


def read_progress(path: Path) -> list[dict[str, float | None]]:
    """The rows of a progress.csv as numbers (None for an empty cell); [] when absent."""
    path = Path(path)
    if not path.is_file():
        return []
    rows = []
    with open(path, newline="") as f:
        for raw in csv.DictReader(f):
            row: dict[str, float | None] = {}
            for key, value in raw.items():
                if key is None:
                    continue
                try:
                    row[key] = float(value) if value not in (None, "") else None
                except ValueError:
                    row[key] = None
            if row.get("time_s") is not None:  # a line cut short by a kill is skipped
                rows.append(row)
    return rows


def read_eval_log(path: Path) -> list[dict[str, Any]]:
    """The records of an eval.jsonl; damaged lines (a torn last line of a writer killed
    mid-write, stray bytes) are skipped, as are records without a results map."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8", errors="replace")
    except OSError:  # absent (no evaluation yet) or unreadable
        return []
    records = []
    for line in text.splitlines():
        try:
            rec = json.loads(line)
        except ValueError:  # JSONDecodeError, and numbers too large for a float
            continue
        if isinstance(rec, dict) and isinstance(rec.get("results"), dict):
            records.append(rec)
    return records


def latest_eval(path: Path) -> dict[str, Any] | None:
    """The newest whole record of an eval.jsonl, None when there is none."""
    records = read_eval_log(path)
    return records[-1] if records else None


def append_jsonl(path: Path, record: object) -> None:
    """Append one JSON object as one line, with a single write on an O_APPEND descriptor
    (unbuffered: nothing is left to flush). Should the file end in a torn line (a writer
    killed mid-write), the record starts on a fresh line, so readers lose only the torn one."""
    data = (json.dumps(record) + "\n").encode()
    fd = os.open(path, os.O_RDWR | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        size = os.fstat(fd).st_size
        if size and os.pread(fd, 1, size - 1) != b"\n":
            data = b"\n" + data
        view = memoryview(data)
        while view:  # a regular file takes it in one write; loop should it not
            view = view[os.write(fd, view) :]
    finally:
        os.close(fd)


def read_json(path: Path) -> Any:
    """A JSON file's content, or None when it is absent or unreadable."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError):
        return None


def write_json(path: Path, data: object) -> bool:
    """Replace a JSON file whole (a temporary file, then a rename). On a full disk the old
    file stays, no temporary file is left, a warning is logged and False returned."""
    path = Path(path)
    tmp = path.with_suffix(".tmp")
    try:
        tmp.write_text(json.dumps(data, indent=1))
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        _full_disk(exc, path)
        return False
    return True


def pid_alive(pid: Any) -> bool:
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, another user's
        return True
    return True
