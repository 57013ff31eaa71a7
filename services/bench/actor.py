"""`colloidnav bench actor`: env steps/s of one actor process, streaming to a real replay server.

The server runs as its own process on loopback with the rate limiter off, so the figure is
the actor's own speed (simulation + batched inference + chunking + ZeroMQ), on one core.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import torch
from prometheus_client import CollectorRegistry

from colloidnav.common.cliutil import free_port
from colloidnav.common.config import load_config
from colloidnav.services.actor.main import Actor, ActorMetrics


def measure(actor: Actor, seconds: float) -> float:
    actor.run(max_steps=actor.steps + 5)  # warm up (JIT, first chunk)
    start_steps, t0 = actor.steps, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        actor.run(max_steps=actor.steps + 20)
    return (actor.steps - start_steps) * actor.env.num_envs / (time.perf_counter() - t0)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--network", default=None, metavar="NET",
                        help="the actor's network (default: the config's learner.network)")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="config override for the actor (repeatable), e.g. --set "
                             "env.proxy=straight to time the actor without the planner")


def run(args: argparse.Namespace) -> int:
    torch.set_num_threads(1)
    network = getattr(args, "network", None)
    address = f"tcp://127.0.0.1:{free_port()}"
    server = subprocess.Popen(
        [sys.executable, "-m", "colloidnav", "replay", "--bind", address,
         "--metrics-port", "-1", "--samples-per-insert", "0", "--capacity", "200000",
         "--wal", "off"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    results = {}
    try:
        for num_envs in (32, 128):
            sets = [*getattr(args, "set", []), f"actor.num_envs={num_envs}"]
            if network:
                sets.append(f"learner.network={network}")
            config = load_config(sets=sets)
            actor = Actor(config=config, actor_id=0, replay=address,
                          learner="tcp://127.0.0.1:1", metrics=ActorMetrics(0, CollectorRegistry()),
                          seed=0)
            rate = measure(actor, args.seconds)
            actor.close()
            results[f"env_steps_per_s_{num_envs}"] = rate
            print(f"actor with {num_envs} particles ({config.learner.network} net): "
                  f"{rate:,.0f} env steps/s")
    finally:
        server.terminate()
        server.wait(10)
    results["env_steps_per_s"] = results["env_steps_per_s_32"]
    if args.json:
        print(json.dumps(results))
    return 0
