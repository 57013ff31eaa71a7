"""`colloidnav train`: the embedded default — every service as a local process on loopback.

Starts replay, learner, N actors and the evaluator as child processes running the very same
commands that docker compose runs (`colloidnav replay|learner|actor|evaluator`), supervises
them (a crashed child is restarted with a growing delay, at most --max-restarts times in a
row; then the run stops and `train` exits 1; see services.launcher.supervision), holds the run
folder's lock, shows one live progress line and appends it to progress.csv (and, with
--tensorboard, to TensorBoard event files; see services.launcher.progress), writes the
Prometheus file-SD targets (and RUN/prometheus/prometheus.yml, which reads them), and on
Ctrl-C / SIGTERM / --duration stops them in data-flow order so that the learner writes a
final checkpoint and the replay server a final snapshot. The run folder's files are described
in common.runfolder. With a key set that holds metrics certificates every metrics endpoint is
HTTPS with client certificates, and the launcher reads them with the client's.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import colloidnav
from colloidnav.common.cliutil import UsageError, free_port
from colloidnav.common.config import add_config_arguments, load_config, save_config
from colloidnav.common.logsetup import add_logging_arguments, setup_logging
from colloidnav.common.runfolder import (
    ProgressWriter,
    TensorBoardWriter,
    code_commit,
    progress_columns,
    read_json,
    read_progress,
    write_json,
)
from colloidnav.common.wire.keys import check_key_set, key_files, load_client, make_key_set
from colloidnav.common.wire.metrics_certs import client_context, has_metrics_certs, metrics_dir
from colloidnav.common.wire.replay_client import ReplayClient
from colloidnav.services.launcher.addresses import ServiceAddresses
from colloidnav.services.launcher.progress import HOST, ProgressMeter
from colloidnav.services.launcher.supervision import (
    STABLE_AFTER_S,
    Backoff,
    Child,
    RunLock,
    exit_description,
)
from colloidnav.services.prometheus_config import scrape_config

log = logging.getLogger("colloidnav.train")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)
    parser.add_argument("--actors", type=int, default=2, help="actor processes")
    parser.add_argument(
        "--duration", type=float, default=None, help="seconds to train (default: until Ctrl-C)"
    )
    parser.add_argument(
        "--run-dir", default=None, help="run folder (default runs/YYYYmmdd-HHMMSS)"
    )
    parser.add_argument(
        "--resume", action="store_true",
        help="continue the run in --run-dir (its config.toml, checkpoint, replay snapshot and "
        "progress.csv); extra --set values apply on top",
    )
    parser.add_argument(
        "--seed", type=int, default=None, help="seed of the learner and actors (default: config)"
    )
    parser.add_argument("--no-evaluator", action="store_true", help="do not run the evaluator")
    parser.add_argument(
        "--progress-interval", type=float, default=2.0,
        help="seconds between progress updates (one row of progress.csv each)",
    )
    parser.add_argument(
        "--tensorboard", action="store_true",
        help="also write progress.csv's scalars as TensorBoard events to RUN/tensorboard "
        "(needs the tensorboard package)",
    )
    parser.add_argument(
        "--max-restarts", type=int, default=10,
        help="restarts allowed to a child in a row (each within --stable-after seconds of its "
        "start); its next exit stops the run (exit status 1)",
    )
    parser.add_argument(
        "--stable-after", type=float, default=STABLE_AFTER_S,
        help="seconds a child must stay up to count as stable: its restart delay (1 s, "
        "doubling to 30 s) and its --max-restarts budget start afresh",
    )
    parser.add_argument(
        "--host", default=HOST, metavar="ADDR",
        help="address the replay and the weight broadcast bind, which actors on other "
        "machines reach (the join command and run.json name it); 0.0.0.0: every interface, "
        "joined at this host's outward address. The run's CURVE keys guard it; metrics "
        "stay on 127.0.0.1",
    )
    parser.add_argument("--replay-port", type=int, default=0, metavar="PORT",
                        help="the replay's port (0: a free one)")
    parser.add_argument("--learner-port", type=int, default=0, metavar="PORT",
                        help="the weight broadcast's port (0: a free one)")
    parser.add_argument(
        "--keys", type=Path, default=None, metavar="DIR",
        help="key set (`colloidnav keys`) every process uses (default: RUN/keys, made for a "
        "new run and reused by --resume; its metrics stay plain HTTP on loopback); one with "
        "metrics certificates makes every metrics endpoint HTTPS with client certificates "
        "[env COLLOIDNAV_KEYS]",
    )
    add_logging_arguments(parser)
    if os.environ.get("COLLOIDNAV_KEYS"):
        parser.set_defaults(keys=Path(os.environ["COLLOIDNAV_KEYS"]))


class Launcher:
    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        stamp = time.strftime("%Y%m%d-%H%M%S")
        self.run_dir = Path(args.run_dir or Path("runs") / stamp).resolve()
        base_config = args.config
        if args.max_restarts < 0 or getattr(args, "stable_after", 1.0) <= 0:
            raise UsageError("--max-restarts must be >= 0 and --stable-after > 0")
        self.lock = RunLock(self.run_dir)
        locked = self.run_dir.is_dir()
        if locked:  # before anything reads or writes it: one launcher a folder
            self.lock.acquire()
        if args.resume:
            if args.run_dir is None:
                raise UsageError("--resume needs --run-dir RUN, the run folder to continue")
            if not (self.run_dir / "config.toml").is_file():
                raise UsageError(f"{self.run_dir} holds no run to resume (no config.toml)")
            base_config = args.config or self.run_dir / "config.toml"
        elif self.run_dir.exists() and any(self.run_dir.iterdir()):
            ckpt = self.run_dir / "checkpoints"
            if (ckpt.exists() and any(ckpt.iterdir())) or (self.run_dir / "progress.csv").exists():
                raise UsageError(
                    f"{self.run_dir} already holds a run; pass --resume to continue it "
                    "or choose another --run-dir"
                )
        sets = list(args.set)
        if args.seed is not None:
            sets.append(f"learner.seed={args.seed}")
        self.config = load_config(base_config, sets)  # before any folder is made
        # Imported only with --tensorboard; without the package, a user error before any folder.
        self.tensorboard: TensorBoardWriter | None = None
        if getattr(args, "tensorboard", False):
            self.tensorboard = TensorBoardWriter(self.run_dir)
        for sub in ("checkpoints", "replay", "logs", "prometheus"):
            (self.run_dir / sub).mkdir(parents=True, exist_ok=True)
        if not locked:
            self.lock.acquire()
        # Every child talks CURVE with the run's keys; a resumed run keeps its own.
        self.keys_dir = Path(args.keys).resolve() if args.keys else self.run_dir / "keys"
        if args.keys or any(f.exists() for f in key_files(self.keys_dir)):
            check_key_set(self.keys_dir)
        else:
            make_key_set(self.keys_dir)
        # A key set with metrics certificates: every endpoint HTTPS, read with the client's.
        self.metrics_tls = metrics_dir(self.keys_dir) if has_metrics_certs(self.keys_dir) else None
        tls = client_context(self.metrics_tls) if self.metrics_tls else None
        self.scheme = "https" if tls else "http"
        self.config_path = self.run_dir / "config.toml"
        save_config(self.config, self.config_path)
        self.addresses = ServiceAddresses.choose(
            getattr(args, "host", HOST), getattr(args, "replay_port", 0),
            getattr(args, "learner_port", 0))
        self.replay_address = self.addresses.replay_local  # what this launcher's children use
        self.weights_address = self.addresses.weights_local
        self.children: list[Child] = []
        self._replay: ReplayClient | None = None  # asks replay which actors joined by hand
        self._joined: list[str] = []  # metrics addresses of actors started by hand
        self.stop_requested = False
        self.failed: str | None = None  # why the run stopped early, if it did
        # A resumed run continues its clock and counters from the last row of progress.csv.
        self.progress_path = self.run_dir / "progress.csv"
        previous = read_progress(self.progress_path)[-1:] if args.resume else []
        prev = previous[0] if previous else {}
        self.time_offset = float(prev.get("time_s") or 0.0)
        self.progress = ProgressWriter(self.progress_path,
                                       progress_columns(list(self.config.evaluator.maps)))
        self.started = time.monotonic()
        self.run_start = time.time() - self.time_offset  # the evaluator's time_s origin too
        self.meter = ProgressMeter(self.run_dir, prev, self.started, self.run_start, tls)
        self._build_children()

    def _child(self, name: str, role: str, extra: list[str]) -> Child:
        port = free_port()
        common_args = ["--metrics-port", str(port), "--config", str(self.config_path),
                       "--keys", str(self.keys_dir), *self._metrics_tls_args(),
                       "--log-level", self.args.log_level, "--log-format", self.args.log_format]
        log_path = self.run_dir / "logs" / f"{name}.log"
        backoff = Backoff(self.args.max_restarts, getattr(self.args, "stable_after",
                                                          STABLE_AFTER_S))
        return Child(name, role, [*common_args, *extra], port, log_path, backoff=backoff,
                     keep_fds=() if self.lock.fd is None else (self.lock.fd,))

    def _metrics_tls_args(self) -> list[str]:
        return ["--metrics-tls", str(self.metrics_tls)] if self.metrics_tls else []

    def _build_children(self) -> None:
        run = self.run_dir
        self.children.append(
            self._child(
                "replay",
                "replay",
                ["--bind", self.addresses.replay_bind, "--snapshot-dir", str(run / "replay")],
            )
        )
        self.children.append(
            self._child(
                "learner",
                "learner",
                [
                    "--replay", self.replay_address,
                    "--bind", self.addresses.weights_bind,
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
        joined = self._joined_actor_targets()
        self._joined = [addr for group in joined for addr in group["targets"]]
        groups += joined
        write_json(self.run_dir / "prometheus" / "targets.json", groups)
        write_json(
            self.run_dir / "processes.json",
            [
                {"name": c.name, "role": c.role,
                 "pid": proc.pid if (proc := c.running()) is not None else None,
                 "metrics": f"{self.scheme}://{HOST}:{c.metrics_port}/metrics",
                 "restarts": c.restarts,
                 "exit_codes": c.exit_codes[-5:]}
                for c in self.children
            ],
        )

    def _joined_actor_targets(self) -> list[dict]:
        """Actors the user started by hand announce their metrics address to the replay."""
        known = {f"{HOST}:{c.metrics_port}" for c in self.children}
        try:
            if self._replay is None:  # the evaluator's role: info only
                self._replay = ReplayClient(self.replay_address, timeout_s=1.0,
                                            keys=load_client(self.keys_dir, "evaluator",
                                                             "replay"))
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
                delay = child.backoff.after_exit(now - child.started_at)
                if delay is None:  # the crash budget is spent
                    b = child.backoff
                    tries = f"{b.streak} restart{'' if b.streak == 1 else 's'}"
                    why = (f"after {tries} in a row, none up for {b.stable_s:g} s "
                           f"(--max-restarts {b.budget})" if b.streak >= b.budget else
                           f"after {b.total} restarts in this run (at most "
                           f"{b.lifetime_budget}: 10 x --max-restarts)")
                    self.failed = (f"{child.name} keeps failing: {exit_description(code)} "
                                   f"{why}; log: {child.log_path}")
                    self.log(self.failed, logging.ERROR)
                    self.stop_requested = True
                    child.next_start = math.inf
                    continue
                child.next_start = now + delay
                self.log(f"{child.name}: {exit_description(code)}; restarting in {delay:g} s "
                         f"(restart {child.backoff.streak} of {child.backoff.budget} in a row; "
                         f"log: {child.log_path})", logging.WARNING)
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
                if (process := child.running()) is not None:
                    process.send_signal(signal.SIGTERM)
            deadline = time.monotonic() + 60.0
            for child in group:
                if child.process is None:
                    continue
                try:
                    child.process.wait(max(0.1, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    self.log(f"{child.name} did not stop within 60 s; killing it",
                             logging.WARNING)
                    child.process.kill()
                    child.process.wait()

    # --- progress ------------------------------------------------------------------------------
    def write_progress(self, row: dict) -> None:
        """One progress row: to progress.csv, and as TensorBoard events with --tensorboard."""
        self.progress.write(row)
        if self.tensorboard is not None:
            self.tensorboard.write(row)

    def log(self, message: str, level: int = logging.INFO) -> None:
        if sys.stdout.isatty():
            sys.stdout.write("\r\033[K")
            sys.stdout.flush()
        log.log(level, message)

    def write_run_json(self, state: str, exit_code: int | None = None) -> None:
        info = read_json(self.run_dir / "run.json") if state != "running" else None
        info = info if isinstance(info, dict) else {}
        info.update({
            "replay": self.addresses.replay_reach, "learner": self.addresses.weights_reach,
            "config": str(self.config_path),
            "join": self.join_command(), "keys": str(self.keys_dir),
            "metrics_tls": str(self.metrics_tls) if self.metrics_tls else None,
            "launcher_pid": os.getpid(), "actors": self.args.actors, "state": state,
        })
        if state == "running":
            info["started"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
            info["version"], info["commit"] = colloidnav.__version__, code_commit()
        else:
            info.update(exit_code=exit_code, error=self.failed,
                        finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"))
        write_json(self.run_dir / "run.json", info)

    def join_command(self) -> str:
        """How to add an actor by hand, at the address other hosts reach (on another
        machine: with copies of config.toml and the actor's key files at those paths)."""
        return " ".join([f"colloidnav actor --replay {self.addresses.replay_reach} --learner "
                         f"{self.addresses.weights_reach} --config {self.config_path} "
                         f"--keys {self.keys_dir}", *self._metrics_tls_args()])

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
            "final_eval": self.meter.latest_eval(),
            "error": self.failed,
        }
        (self.run_dir / "summary.json").write_text(json.dumps(summary, indent=2))

    def run(self) -> int:
        def request_stop(signum: int, _frame: object) -> None:
            self.stop_requested = True

        signal.signal(signal.SIGINT, request_stop)
        signal.signal(signal.SIGTERM, request_stop)
        if signal.getsignal(signal.SIGHUP) is not signal.SIG_IGN:  # unless under nohup
            signal.signal(signal.SIGHUP, request_stop)  # a closed terminal: a clean stop
        self.log(f"run folder {self.run_dir}  (logs in {self.run_dir / 'logs'})")
        self.log(f"more actors: {self.join_command()}")
        self.write_run_json("running")
        # A Prometheus configuration for this run's targets: `prometheus --config.file=` it.
        (self.run_dir / "prometheus" / "prometheus.yml").write_text(scrape_config(
            str(self.run_dir / "prometheus" / "targets.json"), "5s", self.metrics_tls))
        for child in self.children:
            child.start(self.run_start)
        self.write_targets()
        tty = sys.stdout.isatty()
        prev = last = self.meter.snapshot(self.children, self._joined)
        next_progress = time.monotonic() + self.args.progress_interval
        next_plain = time.monotonic() + 30.0
        try:
            while not self.stop_requested:
                if self.args.duration and time.monotonic() - self.started >= self.args.duration:
                    break
                self.supervise_once()
                if time.monotonic() >= next_progress:
                    last = self.meter.snapshot(self.children, self._joined)
                    self.write_progress(self.meter.row(prev, last))
                    line = self.meter.line(prev, last, self.children)
                    if tty:
                        sys.stdout.write("\r\033[K" + line)
                        sys.stdout.flush()
                    elif time.monotonic() >= next_plain:  # one line per 30 s in logs
                        log.info(line)
                        next_plain = time.monotonic() + 30.0
                    prev = last
                    next_progress = time.monotonic() + self.args.progress_interval
                    self.write_targets()
                time.sleep(0.2)
        finally:
            final = self.meter.snapshot(self.children, self._joined)
            self.write_progress(self.meter.row(prev, final))
            self.log("stopping: a last evaluation, final checkpoint and replay snapshot ...")
            if self._replay is not None:
                self._replay.close()
            self.stop()
            self.write_targets()  # every pid now null
            self.write_summary(final)
            if self.tensorboard is not None:
                self.tensorboard.close()
            code = 1 if self.failed else 0
            self.write_run_json("failed" if self.failed else "finished", code)
            self.log(f"summary written to {self.run_dir / 'summary.json'}")
            self.lock.release()
        if self.failed:
            print(f"colloidnav train: error: {self.failed}", file=sys.stderr)
        return code


def run(args: argparse.Namespace) -> int:
    setup_logging("train", args.log_level, args.log_format, stream=sys.stdout)
    if args.log_format == "text":  # the launcher's own lines stay as short as the progress line
        logging.getLogger().handlers[0].setFormatter(logging.Formatter("%(message)s"))
    return Launcher(args).run()
