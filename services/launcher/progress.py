"""What `colloidnav train` shows and records of a run: counters summed over its processes
(restarted ones keep what they counted), one progress.csv row per update, and the live
progress line."""

from __future__ import annotations

import contextlib
import ssl
import time
from collections.abc import Sequence
from pathlib import Path

from colloidnav.common.metrics import scrape, total
from colloidnav.common.runfolder import latest_eval
from colloidnav.services.launcher.supervision import Child

HOST = "127.0.0.1"


class MonotoneSum:
    """A total over processes whose counters restart at 0 when the process does."""

    def __init__(self, start: float = 0.0) -> None:
        self.base = start
        self.last: dict[str, float] = {}

    def update(self, source: str, value: float) -> None:
        if value < self.last.get(source, 0.0):  # the process restarted: keep what it counted
            self.base += self.last[source]
        self.last[source] = value

    @property
    def total(self) -> float:
        return self.base + sum(self.last.values())


def _scrape(child: Child, tls: ssl.SSLContext | None) -> dict | None:
    if not child.alive():
        return None
    try:
        return scrape(f"http://{HOST}:{child.metrics_port}/metrics", 1.0, tls)
    except OSError:
        return None


class ProgressMeter:
    """The run's counters and gauges, read from its processes' metrics.

    `previous` is the last progress.csv row of a resumed run (its counters continue), `started`
    the launcher's time.monotonic() at its start, `run_start` the wall-clock origin of
    progress.csv's and the evaluator's time_s; `tls`, where the endpoints are HTTPS, the
    client certificate's context they are read with.
    """

    def __init__(self, run_dir: Path, previous: dict, started: float, run_start: float,
                 tls: ssl.SSLContext | None = None) -> None:
        self.env_steps = MonotoneSum(float(previous.get("env_steps") or 0.0))
        self.updates = MonotoneSum(float(previous.get("updates") or 0.0))
        self.eval_path = run_dir / "eval.jsonl"
        self.started = started
        self.run_start = run_start
        self.tls = tls

    def latest_eval(self) -> dict | None:
        """The newest whole evaluation record (a torn last line is passed over)."""
        return latest_eval(self.eval_path)

    def snapshot(self, children: Sequence[Child], joined: Sequence[str]) -> dict:
        """Counters over every process (a restarted one's count kept) and the latest gauges;
        `joined` are the metrics addresses of actors started by hand."""
        gauges: dict[str, list[float]] = {"loss": [], "mean_q": [], "epsilon": [],
                                          "replay_size": []}
        for child in children:
            m = _scrape(child, self.tls)
            if m is None:
                continue
            if child.role == "actor":
                self.env_steps.update(child.name, total(m, "colloidnav_actor_env_steps_total"))
                if "colloidnav_actor_epsilon" in m:
                    gauges["epsilon"].append(total(m, "colloidnav_actor_epsilon"))
            elif child.role == "learner":
                self.updates.update(child.name, total(m, "colloidnav_learner_updates_total"))
                if total(m, "colloidnav_learner_updates_total") > 0:  # gauges set by an update
                    gauges["loss"].append(total(m, "colloidnav_learner_loss"))
                    gauges["mean_q"].append(total(m, "colloidnav_learner_mean_q"))
            elif child.role == "replay" and "colloidnav_replay_size" in m:
                gauges["replay_size"].append(total(m, "colloidnav_replay_size"))
        for addr in joined:  # actors started by hand count too
            with contextlib.suppress(OSError):
                m = scrape(f"http://{addr}/metrics", 1.0, self.tls)
                self.env_steps.update(addr, total(m, "colloidnav_actor_env_steps_total"))
                if "colloidnav_actor_epsilon" in m:
                    gauges["epsilon"].append(total(m, "colloidnav_actor_epsilon"))
        snap: dict = {"time": time.monotonic(), "env_steps": self.env_steps.total,
                      "updates": self.updates.total}
        for name, values in gauges.items():
            snap[name] = sum(values) / len(values) if values else None
        return snap

    def row(self, prev: dict, cur: dict) -> dict:
        """The progress.csv row between two snapshots."""
        dt = cur["time"] - prev["time"]
        row = {
            "time_s": round(time.time() - self.run_start, 2),
            "env_steps": int(cur["env_steps"]),
            "updates": int(cur["updates"]),
            "env_steps_per_s": (cur["env_steps"] - prev["env_steps"]) / dt if dt > 0 else None,
            "updates_per_s": (cur["updates"] - prev["updates"]) / dt if dt > 0 else None,
            "loss": cur["loss"],
            "mean_q": cur["mean_q"],
            "epsilon": cur["epsilon"],
            "replay_size": None if cur["replay_size"] is None else int(cur["replay_size"]),
        }
        ev = self.latest_eval()
        for name, res in ((ev or {}).get("results") or {}).items():
            if isinstance(res, dict):
                row[f"success_{name}"] = res.get("success_rate")
        return row

    def line(self, prev: dict, cur: dict, children: Sequence[Child]) -> str:
        """The live progress line between two snapshots."""
        dt = max(cur["time"] - prev["time"], 1e-9)
        steps_rate = (cur["env_steps"] - prev["env_steps"]) / dt
        upd_rate = (cur["updates"] - prev["updates"]) / dt
        elapsed = time.monotonic() - self.started
        line = (
            f"[{elapsed:6.0f}s] env steps {cur['env_steps']:9.0f} ({steps_rate:6.0f}/s)  "
            f"updates {cur['updates']:8.0f} ({upd_rate:5.1f}/s)"
        )
        ev = self.latest_eval()
        if ev:
            rates = " ".join(
                f"{name[:4]} {res['success_rate']:.0%}" for name, res in ev["results"].items()
            )
            line += f"  success: {rates}"
        down = [c.name for c in children if not c.alive()]
        if down:
            line += f"  down: {','.join(down)}"
        return line
