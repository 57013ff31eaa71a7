#!/usr/bin/env python3
"""Where a live training run's CPU time goes, by py-spy (a sampling profiler).

Starts `colloidnav train --actors 2` (the default, on this machine), waits until the learner
is updating and the warm-up is past, then samples the learner, the replay, one actor and the
evaluator at once for SECONDS with `py-spy record`, and prints each process's share of its
samples by stage: decode, sampling, hindsight relabelling, the network's forward, backward,
the optimizer, priorities, weight publishing, the simulation, sending, waiting on sockets,
other Python; and how many cores each process used over the window (/proc CPU time).
The collapsed stacks stay in OUT for a closer look (one line per stack,
`frame;frame;... count`; flamegraph.pl and speedscope read them).

    pip install py-spy   # in the project's venv (the dev extras have it)
    python scripts/profile-live.py --out runs/profile --seconds 60
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

# stage -> substrings of a frame (function name and file) that put a sample in it; the first
# stage any frame of the stack (from the leaf up) matches wins
STAGES: list[tuple[str, tuple[str, ...]]] = [
    ("simulation", ("physics.py", "sensing.py", "rollout.py", "proxy.py", "envs.py",
                    "teacher.py", "geodesic.py", "tasks.py", "mapgen.py")),
    ("optimizer", ("optim/", "clip_grad", "_polyak", "_update_target")),
    ("backward", ("backward", "autograd")),
    ("priorities", ("update_priorities", "sumtree", "set_priorities")),
    ("publish weights", ("publish", "state_dict_to_numpy", "weights.py")),
    ("checkpoint", ("checkpoint", "save_snapshot", "snapshot.py")),
    ("hindsight relabel", ("hindsight", "relabel")),
    ("sampling", ("buffer.py", "sample", "_gather", "rate_limiter")),
    ("decode", ("codec.py", "decode", "unpack", "batches.py", "chunks.py", "validate")),
    ("log (write-ahead)", ("wal.py",)),
    ("network forward", ("forward", "conv", "linear", "overlay_goal", "module.py",
                         "greedy_actions", "q_values")),
    ("send", ("insert", "send", "encode", "pack")),
    ("wait on sockets", ("poll", "recv", "_pump", "select", "zmq")),
]


def stage_of(stack: str) -> str:
    frames = stack.split(";")[::-1]  # leaf first
    for frame in frames:
        for stage, keys in STAGES:
            if any(k in frame for k in keys):
                return stage
    return "other Python"


def summarise(raw: Path) -> dict[str, float]:
    counts: Counter[str] = Counter()
    for line in raw.read_text().splitlines():
        stack, _, n = line.rpartition(" ")
        if stack:
            counts[stage_of(stack)] += int(n)
    total = sum(counts.values()) or 1
    return {stage: round(100 * n / total, 1) for stage, n in counts.most_common()}


def cpu_seconds(pid: int) -> float:
    """User plus system CPU seconds of a process so far (all its threads)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def pids(run: Path) -> dict[str, int]:
    procs = json.loads((run / "processes.json").read_text())
    return {p["name"]: p["pid"] for p in procs if p.get("pid")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("runs/profile"))
    ap.add_argument("--seconds", type=int, default=60)
    ap.add_argument("--warmup", type=int, default=120, help="seconds of training first")
    args = ap.parse_args()
    run = args.out / "run"
    duration = args.warmup + args.seconds + 30
    train = subprocess.Popen(
        [sys.executable, "-m", "colloidnav", "train", "--actors", "2", "--duration",
         str(duration), "--run-dir", str(run)], stdout=subprocess.DEVNULL)
    time.sleep(args.warmup)
    found = pids(run)
    names = [n for n in ("learner", "replay", "actor-0", "evaluator") if n in found]
    start = {n: cpu_seconds(pid) for n, pid in found.items()}
    t0 = time.monotonic()
    spies = {n: subprocess.Popen(
        ["py-spy", "record", "--pid", str(found[n]), "--duration", str(args.seconds),
         "--rate", "100", "--format", "raw", "--nonblocking",
         "--output", str(args.out / f"{n}.txt")],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for n in names}
    for spy in spies.values():
        spy.wait()
    elapsed = time.monotonic() - t0
    cores = {n: round((cpu_seconds(pid) - start[n]) / elapsed, 3) for n, pid in found.items()}
    train.wait()
    result: dict[str, object] = {n: summarise(args.out / f"{n}.txt") for n in names}
    for name in names:
        shares = result[name]
        print(f"{name}: " + ", ".join(f"{s} {v}%" for s, v in shares.items()))  # type: ignore[union-attr]
    print("cores used over the window: " + ", ".join(f"{n} {c:.2f}" for n, c in cores.items()))
    result["cores"] = cores
    (args.out / "profile.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
