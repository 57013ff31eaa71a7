"""`colloidnav bench scaling`: add actors to a live run and watch env steps/s and updates/s.

Starts `colloidnav train --actors 1`, then every `--phase` seconds starts one more actor by
hand with the join command the launcher publishes in RUN_DIR/run.json (exactly what a user
does on a 2-core box), and measures each phase's rates from the services' own metrics. The
learner should never starve: updates/s must not fall as actors are added.
"""

from __future__ import annotations

import argparse
import json
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

from colloidnav.common.cliutil import free_port
from colloidnav.common.metrics import scrape, total


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--max-actors", type=int, default=4, help="actors in the last phase")
    parser.add_argument("--phase", type=float, default=45.0, help="seconds per phase")
    parser.add_argument("--out", default="runs/bench-scaling", help="run folder")


def counters(run_dir: Path, extra_ports: list[int]) -> tuple[float, float]:
    processes = json.loads((run_dir / "processes.json").read_text())
    urls = [p["metrics"] for p in processes if p["role"] in ("actor", "learner")]
    urls += [f"http://127.0.0.1:{port}/metrics" for port in extra_ports]
    steps = updates = 0.0
    for url in urls:
        try:
            m = scrape(url, 2.0)
        except OSError:
            continue
        steps += total(m, "colloidnav_actor_env_steps_total")
        updates += total(m, "colloidnav_learner_updates_total")
    return steps, updates


def run(args: argparse.Namespace) -> int:
    run_dir = Path(args.out).resolve()
    subprocess.run(["rm", "-rf", str(run_dir)], check=True)
    train = subprocess.Popen(
        [sys.executable, "-m", "colloidnav", "train", "--actors", "1", "--run-dir",
         str(run_dir), "--no-evaluator"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    extra: list[subprocess.Popen] = []
    ports: list[int] = []
    phases = []
    try:
        deadline = time.monotonic() + 60
        while not (run_dir / "run.json").exists() and time.monotonic() < deadline:
            time.sleep(0.5)
        join = shlex.split(json.loads((run_dir / "run.json").read_text())["join"])
        time.sleep(args.phase / 2)  # warm up: JIT, first weights, replay min size
        for n_actors in range(1, args.max_actors + 1):
            if n_actors > 1:
                port = free_port()
                ports.append(port)
                cmd = [sys.executable, "-m", "colloidnav", *join[1:], "--actor-id",
                       str(100 + n_actors), "--metrics-port", str(port)]
                extra.append(subprocess.Popen(cmd, stdout=subprocess.DEVNULL,
                                              stderr=subprocess.DEVNULL))
                time.sleep(10)  # let it start before measuring
            s0, u0, t0 = *counters(run_dir, ports), time.monotonic()
            time.sleep(args.phase)
            s1, u1, t1 = *counters(run_dir, ports), time.monotonic()
            phase = {"actors": n_actors, "env_steps_per_s": (s1 - s0) / (t1 - t0),
                     "updates_per_s": (u1 - u0) / (t1 - t0)}
            phases.append(phase)
            print(f"{n_actors} actor(s): {phase['env_steps_per_s']:7.0f} env steps/s, "
                  f"{phase['updates_per_s']:6.1f} updates/s", flush=True)
    finally:
        for p in extra:
            p.send_signal(signal.SIGTERM)
        for p in extra:
            p.wait(30)
        train.send_signal(signal.SIGTERM)
        train.wait(120)
    print(json.dumps({"phases": phases}))
    return 0
