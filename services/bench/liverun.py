"""A live local run for the benchmarks that watch one: `colloidnav train` as a child process.

`LiveRun` starts the launcher on a run folder, reads the services' pids and metrics
endpoints from the run folder's `processes.json` (the launcher rewrites it at every start
and progress row), and keeps counters over every process it has seen: a service killed and
restarted by the launcher starts its counters at 0, so each process (name, pid) keeps the
largest value it reported and the totals add them up.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from colloidnav.common.metrics import scrape, total
from colloidnav.common.runfolder import pid_alive, read_json

ROLES = ("replay", "learner", "actor", "evaluator")


@dataclass
class Service:
    """One service as processes.json lists it."""

    name: str
    role: str
    pid: int | None
    metrics: str
    restarts: int

    @property
    def alive(self) -> bool:
        return pid_alive(self.pid)

    def require_pid(self) -> int:
        """The pid processes.json lists; RuntimeError where it lists none."""
        if self.pid is None:
            raise RuntimeError(f"processes.json lists no pid for {self.name}")
        return self.pid


@dataclass
class Counters:
    """Counters summed over processes; a process keeps the largest value it reported."""

    seen: dict[tuple[str, str, int], float] = field(default_factory=dict)

    def update(self, metric: str, service: Service, value: float) -> None:
        key = (metric, service.name, service.pid or 0)
        self.seen[key] = max(value, self.seen.get(key, 0.0))

    def total(self, metric: str, role_prefix: str = "") -> float:
        return sum(v for (m, name, _), v in self.seen.items()
                   if m == metric and name.startswith(role_prefix))


COUNTED = {
    "learner": ("colloidnav_learner_updates_total",
                "colloidnav_learner_withheld_weights_total",
                "colloidnav_learner_skipped_updates_total"),
    "actor": ("colloidnav_actor_env_steps_total",
              "colloidnav_actor_acknowledged_transitions_total"),
    "replay": ("colloidnav_replay_inserts_total",),
    "evaluator": ("colloidnav_evaluator_evaluations_total",),
}
"""The counters `LiveRun.poll` keeps, per role."""


class LiveRun:
    """`colloidnav train` on `run_dir`, its output in `log_path`."""

    def __init__(self, run_dir: Path, *, actors: int, duration: float | None = None,
                 sets: list[str] | tuple[str, ...] = (), extra: list[str] | None = None,
                 log_path: Path | None = None, env: dict[str, str] | None = None) -> None:
        self.run_dir = Path(run_dir)
        self.env = dict(env or {})
        """Variables the launcher (and so every service) gets on top of this process's."""
        self.log_path = Path(log_path or self.run_dir.parent / f"{self.run_dir.name}.log")
        cmd = [sys.executable, "-m", "colloidnav", "train", "--actors", str(actors),
               "--run-dir", str(self.run_dir), "--progress-interval", "1"]
        if duration is not None:
            cmd += ["--duration", str(duration)]
        for s in sets:
            cmd += ["--set", s]
        self.cmd = cmd + list(extra or [])
        self.process: subprocess.Popen | None = None
        self.counters = Counters()
        self._log: IO[bytes] | None = None
        self.last_metrics: dict[str, dict] = {}

    # --- the launcher ----------------------------------------------------------------------
    def start(self, timeout: float = 60.0) -> None:
        self._log = open(self.log_path, "ab")  # noqa: SIM115 — closed in stop()
        env = dict(os.environ, PYTHONUNBUFFERED="1", **self.env)
        self.process = subprocess.Popen(self.cmd, stdout=self._log, stderr=subprocess.STDOUT,
                                        env=env)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"train exited with {self.process.returncode}; see "
                                   f"{self.log_path}")
            if len([s for s in self.services() if s.alive]) == len(self.services()) > 0:
                return
            time.sleep(0.5)
        raise RuntimeError(f"the run's services did not start within {timeout:.0f} s")

    @property
    def launcher_pid(self) -> int:
        return self.process.pid if self.process is not None else 0

    def running(self) -> bool:
        return self.process is not None and self.process.poll() is None

    @property
    def returncode(self) -> int | None:
        """The launcher's exit status as last polled (None while it runs or before it starts)."""
        return self.process.returncode if self.process is not None else None

    def stop(self, timeout: float = 120.0) -> int | None:
        """SIGTERM the launcher (it stops the services in data-flow order) and wait."""
        code = None
        if self.process is not None:
            if self.process.poll() is None:
                os.kill(self.process.pid, signal.SIGCONT)  # in case it was paused
                self.process.send_signal(signal.SIGTERM)
            try:
                code = self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                code = self.process.wait()
            for service in self.services():  # never leave a service behind
                if service.pid is not None and service.alive:
                    os.kill(service.pid, signal.SIGKILL)
        if self._log is not None:
            self._log.close()
            self._log = None
        return code

    # --- services --------------------------------------------------------------------------
    def services(self) -> list[Service]:
        listed = read_json(self.run_dir / "processes.json")
        if not isinstance(listed, list):
            return []
        return [Service(p["name"], p["role"], p.get("pid"), p["metrics"], p.get("restarts", 0))
                for p in listed if isinstance(p, dict)]

    def service(self, name: str) -> Service:
        for s in self.services():
            if s.name == name:
                return s
        raise KeyError(name)

    def by_role(self, role: str) -> list[Service]:
        return [s for s in self.services() if s.role == role]

    def all_up(self) -> bool:
        services = self.services()
        return bool(services) and all(s.alive for s in services)

    def metrics(self, service: Service, timeout: float = 2.0) -> dict | None:
        try:
            m = scrape(service.metrics, timeout)
        except OSError:
            return None
        self.last_metrics[service.name] = m
        for metric in COUNTED.get(service.role, ()):
            self.counters.update(metric, service, total(m, metric))
        return m

    def poll(self) -> dict[str, float]:
        """Scrape every live service; the run's totals (restarted processes included)."""
        for service in self.services():
            if service.alive:
                self.metrics(service, 1.0)
        return self.totals()

    def totals(self) -> dict[str, float]:
        c = self.counters
        return {"updates": c.total("colloidnav_learner_updates_total"),
                "env_steps": c.total("colloidnav_actor_env_steps_total"),
                "acknowledged": c.total("colloidnav_actor_acknowledged_transitions_total")}

    def wait_progress(self, timeout: float, min_updates: float = 1.0,
                      min_steps: float = 1.0) -> tuple[bool, dict]:
        """Wait until every service is up and learner updates and actor env steps both grew;
        returns (grew, evidence)."""
        start = self.poll()
        t0 = time.monotonic()
        now = start
        while time.monotonic() - t0 < timeout:
            time.sleep(1.0)
            now = self.poll()
            grew = (now["updates"] - start["updates"] >= min_updates
                    and now["env_steps"] - start["env_steps"] >= min_steps)
            if grew and self.all_up():
                break
        else:
            grew = False
        evidence = {"updates_after": now["updates"] - start["updates"],
                    "env_steps_after": now["env_steps"] - start["env_steps"],
                    "recovery_s": round(time.monotonic() - t0, 1),
                    "all_up": self.all_up()}
        return grew and self.all_up(), evidence


def proc_rss_mb(pid: int) -> float | None:
    """Resident set size (VmRSS) of a process in MB, None when it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def proc_fds(pid: int) -> int | None:
    """Open file descriptors of a process, None when it is gone."""
    try:
        return len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return None


def dump(obj: object) -> str:
    return json.dumps(obj, sort_keys=False)
