"""`colloidnav train`: the embedded default — every service as a local process on loopback.

Starts replay, learner, N actors and the evaluator as child processes running the very same
commands that docker compose runs (`colloidnav replay|learner|actor|evaluator`), supervises
them (a crashed child is restarted), shows one live progress line, writes the Prometheus
file-SD targets, and on Ctrl-C / SIGTERM / --duration stops them in data-flow order so that the
learner writes a final checkpoint and the replay server a final snapshot.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from common.cliutil import free_port
from common.config import add_config_arguments, load_config, save_config
from common.metrics import scrape, total
from common.replay_client import ReplayClient

HOST = "127.0.0.1"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)
    parser.add_argument("--actors", type=int, default=2, help="actor processes (default 2)")
    parser.add_argument(
        "--duration", type=float, default=None, help="seconds to train (default: until Ctrl-C)"
    )
    parser.add_argument(
        "--run-dir", default=None, help="run folder (default runs/YYYYmmdd-HHMMSS)"
    )
    parser.add_argument(
        "--resume", action="store_true", help="continue the run in --run-dir from its checkpoint"
    )
    parser.add_argument(
        "--seed", type=int, default=None, help="seed of the learner and actors (default: config)"
    )
    parser.add_argument("--no-evaluator", action="store_true", help="do not run the evaluator")
    parser.add_argument(
        "--progress-interval", type=float, default=2.0, help="seconds between progress updates"
    )


def write_json(path: Path, data: object) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


@dataclass
class Child:
    """One supervised service process."""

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

    def start(self, run_start: float) -> None:
        log = open(self.log_path, "ab")  # noqa: SIM115 — the child owns it for its life
        env = dict(os.environ, PYTHONUNBUFFERED="1", COLLOIDNAV_LOG_FORMAT="plain",
                   COLLOIDNAV_RUN_START=str(run_start))
        self.process = subprocess.Popen(
            [sys.executable, "-m", "services.cli", self.role, *self.args],
            stdout=log,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,  # Ctrl-C reaches the launcher only; it stops children
        )
        log.close()
        self.started_at = time.monotonic()

    def alive(self) -> bool:
        return self.process is not None and self.process.poll() is None


class Launcher:
    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        stamp = time.strftime("%Y%m%d-%H%M%S")
        self.run_dir = Path(args.run_dir or Path("runs") / stamp).resolve()
        if self.run_dir.exists() and any(self.run_dir.iterdir()) and not args.resume:
            ckpt = self.run_dir / "checkpoints"
            if ckpt.exists() and any(ckpt.iterdir()):
                raise SystemExit(
                    f"{self.run_dir} already holds a run; pass --resume to continue it "
                    "or choose another --run-dir"
                )
        for sub in ("checkpoints", "replay", "logs", "prometheus"):
            (self.run_dir / sub).mkdir(parents=True, exist_ok=True)
        sets = list(args.set)
        if args.seed is not None:
            sets.append(f"learner.seed={args.seed}")
        self.config = load_config(args.config, sets)
        self.config_path = self.run_dir / "config.toml"
        save_config(self.config, self.config_path)
        self.replay_address = f"tcp://{HOST}:{free_port()}"
        self.weights_address = f"tcp://{HOST}:{free_port()}"
        self.children: list[Child] = []
        self._replay: ReplayClient | None = None  # asks replay which actors joined by hand
        self.stop_requested = False
        self.started = time.monotonic()
        self.run_start = time.time()
        self._build_children()

    def _child(self, name: str, role: str, extra: list[str]) -> Child:
        port = free_port()
        common_args = ["--metrics-port", str(port), "--config", str(self.config_path)]
        log_path = self.run_dir / "logs" / f"{name}.log"
        return Child(name, role, [*common_args, *extra], port, log_path)

    def _build_children(self) -> None:
        run = self.run_dir
        self.children.append(
            self._child(
                "replay",
                "replay",
                ["--bind", self.replay_address, "--snapshot-dir", str(run / "replay")],
            )
        )
        self.children.append(
            self._child(
                "learner",
                "learner",
                [
                    "--replay", self.replay_address,
                    "--bind", self.weights_address,
                    "--checkpoint-dir", str(run / "checkpoints"),
                    "--resume",  # a restarted learner continues from its newest checkpoint
                ],
            )
        )
        for i in range(self.args.actors):
            self.children.append(
                self._child(
                    f"actor-{i}",
                    "actor",
                    [
                        "--replay", self.replay_address,
                        "--learner", self.weights_address,
                        "--actor-id", str(i),
                        "--seed", str(self.config.learner.seed * 1000 + i),
                    ],
                )
            )
        if not self.args.no_evaluator:
            self.children.append(
                self._child(
                    "evaluator",
                    "evaluator",
                    ["--learner", self.weights_address, "--run-dir", str(run)],
                )
            )

    # --- Prometheus file-based service discovery -------------------------------------------
    def write_targets(self) -> None:
        groups = [
            {
                "targets": [f"{HOST}:{c.metrics_port}"],
                "labels": {"service": c.role, "process": c.name, "run": self.run_dir.name},
            }
            for c in self.children
        ]
        groups += self._joined_actor_targets()
        write_json(self.run_dir / "prometheus" / "targets.json", groups)
        write_json(
            self.run_dir / "processes.json",
            [
                {"name": c.name, "role": c.role, "pid": c.process.pid if c.alive() else None,
                 "metrics": f"http://{HOST}:{c.metrics_port}/metrics", "restarts": c.restarts}
                for c in self.children
            ],
        )

    def _joined_actor_targets(self) -> list[dict]:
        """Actors the user started by hand announce their metrics address to the replay."""
        known = {f"{HOST}:{c.metrics_port}" for c in self.children}
        try:
            if self._replay is None:
                self._replay = ReplayClient(self.replay_address, timeout_s=1.0)
            actors = self._replay.info(max_wait_s=1.0).get("actors", [])
        except Exception:  # replay down or restarting: list the known processes only
            return []
        out = []
        for actor in actors:
            addr = actor.get("metrics_address") if isinstance(actor, dict) else None
            if addr and addr not in known:
                labels = {"service": "actor", "process": f"actor-{actor.get('sender')}"}
                out.append({"targets": [addr], "labels": {**labels, "run": self.run_dir.name}})
        return out

    # --- supervision -------------------------------------------------------------------------
    def supervise_once(self) -> None:
        now = time.monotonic()
        for child in self.children:
            if child.alive() or child.stopping:
                continue
            if child.process is not None and child.next_start == 0.0:
                code = child.process.returncode
                child.exit_codes.append(code)
                # Back off when a child keeps crashing right after its start.
                quick = now - child.started_at < 10.0
                delay = min(30.0, 2.0 ** min(child.restarts, 5)) if quick else 1.0
                child.next_start = now + delay
                self.log(f"{child.name} exited with code {code}; restarting in {delay:.0f} s "
                         f"(log: {child.log_path})")
                continue
            if now >= child.next_start:
                if child.process is not None:
                    child.restarts += 1
                child.start(self.run_start)
                child.next_start = 0.0
                self.write_targets()

    def stop(self) -> None:
        """Stop in data-flow order: actors and evaluator, then learner, then replay."""
        order = [["actor", "evaluator"], ["learner"], ["replay"]]
        for roles in order:
            group = [c for c in self.children if c.role in roles]
            for child in group:
                child.stopping = True
                if child.alive():
                    child.process.send_signal(signal.SIGTERM)
            deadline = time.monotonic() + 60.0
            for child in group:
                if child.process is None:
                    continue
                try:
                    child.process.wait(max(0.1, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    self.log(f"{child.name} did not stop within 60 s; killing it")
                    child.process.kill()
                    child.process.wait()

    # --- progress ------------------------------------------------------------------------------
    def metrics(self, role: str) -> list[dict]:
        out = []
        for child in self.children:
            if child.role == role and child.alive():
                with contextlib.suppress(OSError):
                    out.append(scrape(f"http://{HOST}:{child.metrics_port}/metrics", 1.0))
        return out

    def snapshot(self) -> dict:
        actors = self.metrics("actor")
        learner = self.metrics("learner")
        env_steps = sum(total(m, "colloidnav_actor_env_steps_total") for m in actors)
        updates = sum(total(m, "colloidnav_learner_updates_total") for m in learner)
        return {"time": time.monotonic(), "env_steps": env_steps, "updates": updates}

    def latest_eval(self) -> dict | None:
        path = self.run_dir / "eval.jsonl"
        if not path.exists():
            return None
        lines = path.read_text().strip().splitlines()
        if not lines:
            return None
        try:
            return json.loads(lines[-1])
        except json.JSONDecodeError:
            return None

    def progress_line(self, prev: dict, cur: dict) -> str:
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
        down = [c.name for c in self.children if not c.alive()]
        if down:
            line += f"  down: {','.join(down)}"
        return line

    def log(self, message: str) -> None:
        if sys.stdout.isatty():
            sys.stdout.write("\r\033[K")
        print(message, flush=True)

    def write_summary(self, last: dict) -> None:
        checkpoints = sorted((self.run_dir / "checkpoints").glob("*.pt"))
        summary = {
            "run_dir": str(self.run_dir),
            "wall_time_s": time.monotonic() - self.started,
            "actors": self.args.actors,
            "env_steps": last["env_steps"],
            "updates": last["updates"],
            "latest_checkpoint": str(checkpoints[-1]) if checkpoints else None,
            "restarts": {c.name: c.restarts for c in self.children if c.restarts},
            "final_eval": self.latest_eval(),
        }
        (self.run_dir / "summary.json").write_text(json.dumps(summary, indent=2))

    def run(self) -> int:
        def request_stop(signum: int, _frame: object) -> None:
            self.stop_requested = True

        signal.signal(signal.SIGINT, request_stop)
        signal.signal(signal.SIGTERM, request_stop)
        self.log(f"run folder {self.run_dir}  (logs in {self.run_dir / 'logs'})")
        self.log(f"more actors: colloidnav actor --replay {self.replay_address} "
                 f"--learner {self.weights_address} --config {self.config_path}")
        write_json(
            self.run_dir / "run.json",
            {"replay": self.replay_address, "learner": self.weights_address,
             "config": str(self.config_path),
             "join": f"colloidnav actor --replay {self.replay_address} "
                     f"--learner {self.weights_address} --config {self.config_path}"},
        )
        for child in self.children:
            child.start(self.run_start)
        self.write_targets()
        tty = sys.stdout.isatty()
        prev = last = self.snapshot()
        next_progress = time.monotonic() + self.args.progress_interval
        next_plain = time.monotonic() + 30.0
        try:
            while not self.stop_requested:
                if self.args.duration and time.monotonic() - self.started >= self.args.duration:
                    break
                self.supervise_once()
                if time.monotonic() >= next_progress:
                    last = self.snapshot()
                    line = self.progress_line(prev, last)
                    if tty:
                        sys.stdout.write("\r\033[K" + line)
                        sys.stdout.flush()
                    elif time.monotonic() >= next_plain:  # one line per 30 s in logs
                        print(line, flush=True)
                        next_plain = time.monotonic() + 30.0
                    prev = last
                    next_progress = time.monotonic() + self.args.progress_interval
                    self.write_targets()
                time.sleep(0.2)
        finally:
            last = self.snapshot()
            self.log("stopping: final checkpoint and replay snapshot ...")
            if self._replay is not None:
                self._replay.close()
            self.stop()
            self.write_summary(last)
            self.log(f"summary written to {self.run_dir / 'summary.json'}")
        return 0


def run(args: argparse.Namespace) -> int:
    return Launcher(args).run()
