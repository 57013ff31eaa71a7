"""`colloidnav bench soak`: a live run held for a while, its memory and descriptors watched.

Starts `colloidnav train --actors N --duration S` on a fresh run folder and, from the
learner's first updates on, every `--interval` seconds reads each service's resident memory
(VmRSS of /proc/PID/status) and open file descriptors (/proc/PID/fd). The end is compared
with the state after the warm-up: 5 minutes in, or, for runs shorter than 10 minutes, half
the duration (the output says which). `rss_growth_ratio` is rss_mb_end / rss_mb_start - 1
(0.05 is 5% growth); `fd_growth` is fds_end - fds_start. A service restarted during the
soak is reported with its restarts (its figures are then the new process's). The replay's
memory grows while its buffer fills: `replay_size_start` and `replay_size_end` show how far.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

from colloidnav.common.metrics import total
from colloidnav.services.bench.liverun import LiveRun, proc_fds, proc_rss_mb

FULL_WARMUP_S = 300.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=1800.0, help="seconds of the run")
    parser.add_argument("--actors", type=int, default=2, help="actor processes")
    parser.add_argument("--interval", type=float, default=5.0,
                        help="seconds between samples of memory and descriptors")
    parser.add_argument("--out", default=None,
                        help="run folder (default: a temporary folder, removed afterwards)")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="a config value for the run (repeatable)")


def warmup_s(duration: float) -> float:
    """5 minutes in; half the duration for runs shorter than 10 minutes."""
    return FULL_WARMUP_S if duration >= 2 * FULL_WARMUP_S else duration / 2


def sample(run: LiveRun) -> dict[str, dict]:
    out = {}
    for s in run.services():
        pid = s.pid if s.alive else None
        rss, fds = (proc_rss_mb(pid), proc_fds(pid)) if pid is not None else (None, None)
        if rss is not None and fds is not None:
            out[s.name] = {"pid": s.pid, "rss_mb": rss, "fds": fds, "restarts": s.restarts}
    return out


def compare(start: dict[str, dict], end: dict[str, dict]) -> dict[str, dict]:
    services = {}
    for name, e in end.items():
        s = start.get(name)
        if s is None:
            continue
        services[name] = {
            "rss_mb_start": round(s["rss_mb"], 1), "rss_mb_end": round(e["rss_mb"], 1),
            "rss_growth_ratio": round(e["rss_mb"] / s["rss_mb"] - 1.0, 4),
            "fds_start": s["fds"], "fds_end": e["fds"], "fd_growth": e["fds"] - s["fds"],
            "restarts": e["restarts"] - s["restarts"],
        }
    return services


def run(args: argparse.Namespace) -> int:
    duration = float(args.duration)
    warm = warmup_s(duration)
    tmp = None if args.out else Path(tempfile.mkdtemp(prefix="colloidnav-soak-"))
    run_dir = Path(args.out).resolve() if tmp is None else tmp / "run"
    if args.out:
        shutil.rmtree(run_dir, ignore_errors=True)
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    live = LiveRun(run_dir, actors=args.actors, duration=duration + 60, sets=args.set)
    note = ("warm-up 300 s" if warm == FULL_WARMUP_S else
            f"warm-up {warm:.0f} s: half the duration (the duration is under 600 s)")
    print(f"soak: {duration:.0f} s, {args.actors} actor(s), {note}; run folder {run_dir}",
          flush=True)
    start = end = None
    t_end = size_start = size_end = 0.0
    try:
        live.start()
        live.wait_progress(120.0)  # the clock starts once the learner learns
        t0 = time.monotonic()
        c0 = live.poll()
        c_start = c0
        while (elapsed := time.monotonic() - t0) < duration and live.running():
            time.sleep(min(args.interval, max(0.0, duration - elapsed)))
            snap, counts = sample(live), live.poll()
            elapsed = time.monotonic() - t0
            size = total(live.last_metrics.get("replay", {}), "colloidnav_replay_size")
            if start is None and elapsed >= warm:
                start, c_start, size_start = snap, counts, size
            end, t_end, size_end = snap, elapsed, size
            rss = " ".join(f"{n} {v['rss_mb']:.0f}MB/{v['fds']}fd" for n, v in snap.items())
            print(f"[{elapsed:6.0f}s] updates {counts['updates']:8.0f}  env steps "
                  f"{counts['env_steps']:9.0f}  {rss}", flush=True)
        c_end = live.poll()
    finally:
        code = live.stop()
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    services = compare(start or {}, end or {})
    result = {
        "duration_s": round(t_end, 1), "actors": args.actors, "warmup_s": warm,
        "warmup_note": note,
        "rss_growth_ratio_is": "rss_mb_end / rss_mb_start - 1",
        "learner_updates": c_end["updates"] - c0["updates"],
        "actor_env_steps": c_end["env_steps"] - c0["env_steps"],
        "learner_updates_after_warmup": c_end["updates"] - c_start["updates"],
        "actor_env_steps_after_warmup": c_end["env_steps"] - c_start["env_steps"],
        "max_rss_growth_ratio": max((s["rss_growth_ratio"] for s in services.values()),
                                    default=None),
        "max_fd_growth": max((s["fd_growth"] for s in services.values()), default=None),
        "replay_size_start": size_start, "replay_size_end": size_end,
        "train_exit_code": code,
        "services": services,
    }
    print(json.dumps(result) if args.json else json.dumps(result, indent=1))
    return 0
