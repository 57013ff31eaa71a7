"""`colloidnav bench chaos`: faults injected into a live run at random moments (seeded).

Starts `colloidnav train` (its run folder on a small loop-mounted ext4 filesystem where this
process may mount one, so that the disk can be filled), then injects `--faults` faults drawn
from `services.bench.chaos_kinds.FAULTS`: every kind once, then kills and other repeatable
kinds, in a seeded order, each after a random pause. Faults that act inside a process (a
failing fsync, a thread that dies) go through the chaos agent, which the run's processes
import at start-up (`services.bench.chaos_agent`). After each fault it checks that the run goes
on: every service is up and learner updates and actor env steps both grow. A fault counts
as survived when the run went on and the fault was handled as it should be (see each
kind's evidence).

At the end the actors are paused and `acknowledged_lost` is computed: transitions the
replay acknowledged (the actors' colloidnav_actor_acknowledged_transitions_total, over every
actor process, plus the spoofing faults' own) minus the transitions it still accounts for
(its `inserted` count, restored from its snapshot and write-ahead log after a restart; FIFO
eviction does not lower it) and minus those a damaged_log_record fault destroyed on purpose
(`destroyed_by_faults`). `victim_chunks_dropped` counts real actors' chunks the replay
dropped as duplicates of spoofed ones.
`nonfinite_updates_applied` counts non-finite weights the learner had to hold back after an
update (colloidnav_learner_withheld_weights_total) and non-finite weights seen on the
broadcast.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import shutil
import signal
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from colloidnav.common.cliutil import UsageError
from colloidnav.common.config import Config, load_config
from colloidnav.common.wire.replay_client import ReplayClient
from colloidnav.common.wire.weights import WeightsSubscriber
from colloidnav.services.bench.chaos_faults import Chaos, client_keys
from colloidnav.services.bench.chaos_kinds import FAULTS, REPEATABLE
from colloidnav.services.bench.liverun import LiveRun
from colloidnav.services.bench.loopfs import LoopUnavailable, loop_filesystem

RUN_SETTINGS = ("learner.checkpoint_interval_s=10", "replay.snapshot_interval_s=10",
                "replay.capacity=100000", "replay.min_size=500")
"""Checkpoints and snapshots often enough for the faults that damage them; a replay
small enough that its snapshots fit the loop filesystem."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--faults", type=int, default=30, help="faults to inject")
    parser.add_argument("--duration", type=float, default=900.0,
                        help="seconds over which the faults are spread (recoveries may add)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the faults' order and times")
    parser.add_argument("--actors", type=int, default=2, help="actor processes")
    parser.add_argument("--kinds", default=",".join(FAULTS),
                        help="comma-separated fault kinds to draw from")
    parser.add_argument("--check-timeout", type=float, default=120.0,
                        help="seconds the run has to show progress after each fault")
    parser.add_argument("--loop-mb", type=int, default=384,
                        help="size of the loop filesystem holding the run folder (MB)")
    parser.add_argument("--no-loop", action="store_true",
                        help="keep the run folder on the ordinary disk (no disk_full fault)")
    parser.add_argument("--disk-full-s", type=float, default=25.0,
                        help="seconds the disk stays full")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="a config value for the run (repeatable; after the bench's own)")


def plan(kinds: list[str], n: int, rng: np.random.Generator) -> list[str]:
    """Every kind once (as far as n allows), then repeatable kinds; in a seeded order."""
    first = [kinds[i] for i in rng.permutation(len(kinds))][:n]
    again = [k for k in REPEATABLE if k in kinds] or kinds
    rest = [again[int(i)] for i in rng.integers(len(again), size=max(0, n - len(first)))]
    order = first + rest
    return [order[i] for i in rng.permutation(len(order))]


class WeightsWatch(threading.Thread):
    """Reads the weights broadcast as an actor does and counts non-finite versions."""

    def __init__(self, address: str, keys: dict) -> None:
        super().__init__(daemon=True)
        logging.getLogger("colloidnav.weights").setLevel(logging.ERROR)  # its own reconnects
        self.sub = WeightsSubscriber(address, **keys)
        self.versions = 0
        self.nonfinite = 0
        self.halt = threading.Event()

    def run(self) -> None:
        while not self.halt.is_set():
            w = self.sub.poll(200)
            if w is None:
                continue
            self.versions += 1
            if not all(np.isfinite(t).all() for t in w.tensors.values()
                       if np.issubdtype(t.dtype, np.floating)):
                self.nonfinite += 1

    def stop(self) -> None:
        self.halt.set()
        self.join(5)
        self.sub.close()


@contextlib.contextmanager
def run_folder(work: Path, use_loop: bool, size_mb: int) -> Iterator[tuple[Path, bool]]:
    """The run folder: on a loop filesystem when it can be mounted, else on `work`."""
    if use_loop:
        try:
            with loop_filesystem(work / "disk.img", work / "disk", size_mb) as mount:
                yield mount / "run", True
                return
        except LoopUnavailable as exc:
            print(f"no loop filesystem ({exc}): disk_full is skipped", flush=True)
    yield work / "run", False


def acknowledged_lost(ctx: Chaos, keys: dict) -> dict:
    """Pause the actors, then compare what the replay acknowledged with what it holds."""
    run = ctx.run
    actors = [s for s in run.by_role("actor") if s.alive]
    for s in actors:
        run.metrics(s)
        signal_pid(s.pid, signal.SIGSTOP)
    try:
        time.sleep(2.0)
        for s in actors:
            run.metrics(s)
        acked = run.totals()["acknowledged"]
        with ReplayClient(ctx.replay_address, timeout_s=10.0, **keys) as client:
            info = client.info(max_wait_s=10.0)
    finally:
        for s in actors:
            signal_pid(s.pid, signal.SIGCONT)
    inserted = int(info.get("inserted", 0))
    acked = int(acked) + ctx.extra_acknowledged
    return {"acknowledged_lost": max(0, acked - ctx.destroyed - inserted),
            "acknowledged": acked, "destroyed_by_faults": ctx.destroyed,
            "replay_inserted": inserted, "replay_size": int(info.get("size", 0))}


def agent_env(folder: Path) -> dict[str, str]:
    """The variables that make the run's processes load the chaos agent, asked through
    `folder`."""
    from colloidnav.services.bench import chaos_agent

    path = [str(Path(chaos_agent.__file__).parent), os.environ.get("PYTHONPATH", "")]
    return {"COLLOIDNAV_CHAOS_DIR": str(folder),
            "PYTHONPATH": os.pathsep.join(x for x in path if x)}


def signal_pid(pid: int | None, sig: int) -> None:
    if pid:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, sig)


def run(args: argparse.Namespace) -> int:
    kinds = [k.strip() for k in args.kinds.split(",") if k.strip()]
    unknown = sorted(set(kinds) - set(FAULTS))
    if unknown or not kinds:
        raise UsageError(f"--kinds: unknown {', '.join(unknown) or '(none)'}; choose from "
                         f"{', '.join(FAULTS)}")
    if args.faults < 1:
        raise UsageError("--faults must be at least 1")
    sets = [*RUN_SETTINGS, *args.set]
    config = load_config(None, sets)
    rng = np.random.default_rng(args.seed)
    order = plan(kinds, args.faults, rng)
    work = Path(tempfile.mkdtemp(prefix="colloidnav-chaos-"))
    results: list[dict] = []
    summary: dict = {}
    print(f"chaos: {len(order)} faults over {args.duration:.0f} s, seed {args.seed}: "
          f"{', '.join(order)}", flush=True)
    try:
        with run_folder(work, "disk_full" in kinds and not args.no_loop, args.loop_mb) as (
                run_dir, mounted):
            agent = work / "agent"
            agent.mkdir()
            live = LiveRun(run_dir, actors=args.actors, sets=sets, log_path=work / "train.log",
                           extra=["--max-restarts", "1000"], env=agent_env(agent))
            watch = None
            try:
                summary = inject(args, live, config, rng, order, mounted, results)
                watch = summary.pop("_watch", None)
            finally:
                if watch is not None:
                    watch.stop()
                summary["train_exit_code"] = live.stop()
                summary["train_log_tail"] = tail(work / "train.log")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    survived = sum(r["survived"] for r in results)
    out = {"faults_injected": len(results), "faults_survived": survived,
           "acknowledged_lost": summary.get("acknowledged_lost"),
           "victim_chunks_dropped": summary.get("victim_chunks_dropped"),
           "nonfinite_updates_applied": summary.get("nonfinite_updates_applied"),
           "seed": args.seed, **{k: v for k, v in summary.items() if k != "_watch"},
           "faults": results}
    print(json.dumps(out) if args.json else json.dumps(out, indent=1))
    return 0


def inject(args: argparse.Namespace, live: LiveRun, config: Config, rng: np.random.Generator,
           order: list[str], mounted: bool, results: list[dict]) -> dict:
    live.start()
    info = json.loads((live.run_dir / "run.json").read_text())
    keys_dir: Path | None = live.run_dir / "keys"  # the key set `train` makes for its run
    keys_dir = keys_dir if keys_dir is not None and keys_dir.is_dir() else None
    ctx = Chaos(run=live, rng=rng, replay_address=info["replay"],
                weights_address=info["learner"], arch=config.learner.network,
                width=config.env.sensor_width, loop_mounted=mounted, keys_dir=keys_dir,
                disk_full_s=args.disk_full_s,
                agent_dir=Path(live.env["COLLOIDNAV_CHAOS_DIR"]))
    watch = WeightsWatch(info["learner"], client_keys(keys_dir, "evaluator", "weights"))
    watch.start()
    t0 = time.monotonic()
    _, warm = live.wait_progress(args.check_timeout, min_updates=10)
    print(f"[{time.monotonic() - t0:5.0f}s] run started: {warm}", flush=True)
    deadline = t0 + args.duration
    for i, kind in enumerate(order):
        if not live.running():
            print(f"the launcher exited ({live.returncode}): no further faults",
                  flush=True)
            break
        left = len(order) - i
        gap = max(0.0, (deadline - time.monotonic()) / left - 15.0)
        time.sleep(float(rng.uniform(0.0, 2.0 * gap)) if gap > 0 else 0.0)
        at = time.monotonic() - t0
        try:
            handled, evidence = FAULTS[kind](ctx)
        except Exception as exc:  # a fault that could not be injected is reported, not fatal
            handled, evidence = False, {"error": f"{type(exc).__name__}: {exc}"}
        goes_on, progress = live.wait_progress(args.check_timeout)
        survived = bool(handled and goes_on)
        results.append({"kind": kind, "time_s": round(at, 1), "survived": survived,
                        "handled": handled, "run_goes_on": goes_on,
                        "evidence": {**evidence, **progress}})
        print(f"[{at:5.0f}s] {i + 1}/{len(order)} {kind}: "
              f"{'survived' if survived else 'NOT survived'} {evidence} {progress}", flush=True)
    totals = live.poll()
    try:
        lost = acknowledged_lost(ctx, client_keys(keys_dir, "evaluator", "replay"))
    except Exception as exc:  # the replay is gone: nothing to compare with
        lost = {"acknowledged_lost": None, "acknowledged_lost_error": str(exc)}
    withheld = live.counters.total("colloidnav_learner_withheld_weights_total")
    return {
        **lost,
        "victim_chunks_dropped": ctx.victim_chunks_dropped,
        "nonfinite_updates_applied": int(withheld) + watch.nonfinite,
        "nonfinite_updates_skipped": live.counters.total(
            "colloidnav_learner_skipped_updates_total"),
        "weights_versions_checked": watch.versions,
        "learner_updates": totals["updates"], "actor_env_steps": totals["env_steps"],
        "restarts": {s.name: s.restarts for s in live.services()},
        "wall_s": round(time.monotonic() - t0, 1), "loop_filesystem": mounted,
        "_watch": watch,
    }


def tail(path: Path, lines: int = 5) -> list[str]:
    try:
        return path.read_text(errors="replace").splitlines()[-lines:]
    except OSError:
        return []
