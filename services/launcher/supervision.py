"""What `colloidnav train` needs to supervise its children: restart backoff and the crash
budget, children that die with the launcher, and the run folder's lock.

- **Backoff.** A child that exits is started again after 1 s, doubling with each exit in a
  row (1, 2, 4, 8, 16, then 30 s at most). A child that stayed up for `stable_s` (60 s by
  default, `train --stable-after`) counts as stable: its next exit starts a new streak at 1 s.
- **Crash budget.** `budget` (`train --max-restarts`, 10 by default) restarts are allowed in
  one streak; the next exit of that child stops the run (`train` exits 1, naming the child
  and its last exit status). A stable run gives the streak's budget back, so a long training
  survives occasional crashes while a child that cannot start stops it within minutes. Over
  the whole run a child gets at most `LIFETIME_FACTOR` times that many restarts in all
  (`lifetime_budget`): one that crashes just after each stable spell stops the run too.
- **Dying with the launcher.** Each child asks the kernel (Linux prctl PR_SET_PDEATHSIG) for
  a signal when the launcher dies, even by kill -9: SIGTERM for the replay server and the
  learner (they write their final snapshot and checkpoint, as on a normal stop), SIGKILL
  for actors and the evaluator (they hold nothing worth saving).
- **The run folder's lock.** `RUN/train.lock` is held (flock) by the launcher and inherited
  by its children, so a second `train` or `train --resume` on the folder exits 2 naming the
  holder's pid, also while the children of a launcher that died are still stopping. On a
  file system without locks `train` exits 2 too: it does not run unguarded.
"""

from __future__ import annotations

import ctypes
import errno
import fcntl
import logging
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from colloidnav.common.cliutil import UsageError

log = logging.getLogger("colloidnav.train")

BACKOFF_BASE_S = 1.0
"""Delay before the first restart of a streak."""
BACKOFF_MAX_S = 30.0
"""Longest delay between restarts."""
STABLE_AFTER_S = 60.0
"""Seconds a child must stay up for its next exit to start a new streak."""
LIFETIME_FACTOR = 10
"""A child's restarts over the whole run are capped at this many times its streak budget."""
LOCK_NAME = "train.lock"
PR_SET_PDEATHSIG = 1
DEATH_SIGNALS = {"replay": signal.SIGTERM, "learner": signal.SIGTERM}
"""The signal a child gets when the launcher dies; SIGKILL for roles not listed."""


def exit_description(code: int | None) -> str:
    """'exit status 3', 'killed by SIGKILL'."""
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"


@dataclass
class Backoff:
    """Restart delays of one child, and its crash budget (restarts in one streak)."""

    budget: int = 10
    stable_s: float = STABLE_AFTER_S
    base_s: float = BACKOFF_BASE_S
    max_s: float = BACKOFF_MAX_S
    streak: int = 0
    """Restarts since the child's last stable run."""
    total: int = 0
    """Restarts over the whole run."""

    @property
    def lifetime_budget(self) -> int:
        return LIFETIME_FACTOR * self.budget

    def after_exit(self, uptime_s: float) -> float | None:
        """Seconds to wait before the next start, or None when a budget is spent (the
        streak's, or the run's `lifetime_budget`)."""
        if uptime_s >= self.stable_s:
            self.streak = 0
        if self.streak >= self.budget or self.total >= self.lifetime_budget:
            return None
        delay = min(self.max_s, self.base_s * 2.0 ** self.streak)
        self.streak += 1
        self.total += 1
        return delay


def die_with_parent(sig: int) -> Callable[[], None] | None:
    """A Popen preexec_fn: the child gets `sig` when the process that started it dies
    (None where the kernel has no prctl: not Linux)."""
    parent = os.getpid()
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl  # resolved here, not in the child
    except (AttributeError, OSError):
        return None

    def preexec() -> None:
        prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
        if os.getppid() != parent:  # the launcher died before prctl took effect
            os._exit(1)

    return preexec


@dataclass
class Child:
    """One supervised service process (`colloidnav ROLE ARGS`)."""

    name: str
    role: str
    args: list[str]
    metrics_port: int
    log_path: Path
    process: subprocess.Popen | None = None
    restarts: int = 0
    started_at: float = 0.0
    next_start: float = 0.0
    stopping: bool = False
    exit_codes: list[int] = field(default_factory=list)
    backoff: Backoff = field(default_factory=Backoff)
    keep_fds: tuple[int, ...] = ()
    """File descriptors the child inherits (the run folder's lock)."""

    def argv(self) -> list[str]:
        return [sys.executable, "-m", "colloidnav", self.role, *self.args]

    def start(self, run_start: float) -> None:
        out = open(self.log_path, "ab")  # noqa: SIM115 — the child owns it for its life
        env = dict(os.environ, PYTHONUNBUFFERED="1", COLLOIDNAV_RUN_START=str(run_start))
        self.process = subprocess.Popen(
            self.argv(),
            stdout=out,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,  # Ctrl-C reaches the launcher only; it stops children
            preexec_fn=die_with_parent(DEATH_SIGNALS.get(self.role, signal.SIGKILL)),
            pass_fds=self.keep_fds,
        )
        out.close()
        self.started_at = time.monotonic()

    def running(self) -> subprocess.Popen | None:
        """The process while it runs; None before its start and after its exit."""
        if self.process is not None and self.process.poll() is None:
            return self.process
        return None

    def alive(self) -> bool:
        return self.running() is not None


class RunLock:
    """An exclusive flock on RUN/train.lock that names its holder's pid."""

    def __init__(self, run_dir: Path) -> None:
        self.path = run_dir / LOCK_NAME
        self.fd: int | None = None

    def acquire(self) -> None:
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            if e.errno not in (errno.EAGAIN, errno.EACCES):  # a file system without locks
                os.close(fd)
                raise UsageError(f"cannot lock {self.path} ({e.strerror}): this file system "
                                 "has no working locks, so a second train on the folder "
                                 "could not be kept off; choose a --run-dir on a local "
                                 "disk") from None
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip()
            os.close(fd)
            raise UsageError(self._in_use(holder)) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self.fd = fd

    def _in_use(self, holder: str) -> str:
        folder = self.path.parent
        if not holder.isdigit():
            return f"{folder} is in use by another colloidnav train ({self.path} is locked)"
        try:
            os.kill(int(holder), 0)
        except ProcessLookupError:
            return (f"{folder} is in use: the services of colloidnav train (pid {holder}, "
                    "exited) are still stopping; try again in a moment")
        except PermissionError:
            pass
        return (f"{folder} is in use by colloidnav train (pid {holder}); stop it first or "
                "choose another --run-dir")

    def __del__(self) -> None:
        self.release()

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)  # children that inherited it hold the lock until they exit
            self.fd = None
