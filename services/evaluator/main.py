"""`colloidnav evaluator`: greedy episodes with fixed seeds on free space and the test maps.

Two modes:
- service: follow the learner's weight broadcast; every `interval_s` evaluate the newest
  weights, append one JSON line to RUN_DIR/eval.jsonl and update the metrics; on SIGTERM,
  evaluate the newest weights once more if they have not been, then exit;
- standalone: `--checkpoint FILE --map NAME|--map-path FILE --episodes N --json` evaluates a
  checkpoint once and prints a JSON object as the last line.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import time
from pathlib import Path

import numpy as np
import torch
from prometheus_client import CollectorRegistry, Counter, Gauge

from colloidnav.common.agent.network import WeightsMismatch
from colloidnav.common.agent.policy import QNetworkPolicy, load_policy
from colloidnav.common.baselines.policies import Policy, run_episodes
from colloidnav.common.cliutil import UsageError, apply_env_defaults
from colloidnav.common.config import Config, add_config_arguments, load_config
from colloidnav.common.logsetup import add_logging_arguments, setup_logging
from colloidnav.common.metrics import endpoint_tls, register_service_metrics, serve_metrics
from colloidnav.common.params import PhysicsParams
from colloidnav.common.runfolder import append_jsonl
from colloidnav.common.sim.envs import resolve_map, resolve_physics
from colloidnav.common.sim.maps import ObstacleMap
from colloidnav.common.sim.tasks import sample_tasks
from colloidnav.common.wire.keys import (
    add_key_arguments,
    check_metrics_bind,
    load_client,
)
from colloidnav.common.wire.weights import WeightsLinkMetrics, WeightsSubscriber

log = logging.getLogger("colloidnav.evaluator")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)
    parser.add_argument("--learner", default=None, help="weight broadcast to follow (service)")
    parser.add_argument("--run-dir", default=None, help="run folder; eval.jsonl goes there")
    parser.add_argument("--metrics-port", type=int, default=0, help="metrics port (0 = any)")
    parser.add_argument("--checkpoint", default=None, help="evaluate this checkpoint once")
    parser.add_argument("--map", default=None, help="map name for --checkpoint (e.g. Moon)")
    parser.add_argument("--map-path", default=None, help="map file (.txt, .npy, .png)")
    parser.add_argument("--episodes", type=int, default=None, help="episodes per map")
    parser.add_argument("--seed", type=int, default=None, help="seed of the fixed tasks")
    parser.add_argument("--json", action="store_true", help="print a JSON object last")
    add_key_arguments(parser)
    add_logging_arguments(parser)
    apply_env_defaults(parser)


def evaluate(
    policy: Policy,
    obstacle_map: ObstacleMap,
    *,
    episodes: int,
    seed: int,
    distance_range: tuple[float, float],
    params: PhysicsParams,
    max_steps: int,
) -> dict[str, float | int | None]:
    """Greedy success rate, mean arrival time (tau) and mean path length (a) of successes."""
    rng = np.random.default_rng(seed)
    starts, goals = sample_tasks(obstacle_map, episodes, rng, distance_range)
    result = run_episodes(
        policy, obstacle_map, starts, goals, params, np.random.default_rng(seed + 1), max_steps
    )
    success = result["success"]

    def mean_of_successes(values: np.ndarray) -> float | None:
        return float(np.mean(values[success])) if success.any() else None

    return {
        "success_rate": float(success.mean()),
        "mean_arrival_time": mean_of_successes(result["arrival_time"]),
        "mean_path_length": mean_of_successes(result["path_length"]),
        "episodes": int(episodes),
    }


class EvaluatorMetrics:
    def __init__(self, registry: CollectorRegistry) -> None:
        register_service_metrics(registry)
        self.success = Gauge(
            "colloidnav_evaluator_success_ratio",
            "Share of the greedy policy's evaluation episodes that reached the goal",
            ["map"], registry=registry,
        )
        # Simulation time, not wall time: no `_seconds` suffix (Prometheus' base unit of
        # time is the wall-clock second); the unit is in the help text.
        self.arrival = Gauge(
            "colloidnav_evaluator_mean_arrival_time",
            "Mean first-arrival time of successful episodes, in tau (simulation time units)",
            ["map"], registry=registry,
        )
        self.path = Gauge(
            "colloidnav_evaluator_mean_path_length",
            "Mean path length of successful episodes, in a",
            ["map"], registry=registry,
        )
        self.version = Gauge(
            "colloidnav_evaluator_weights_version", "Weights version last evaluated",
            registry=registry,
        )
        self.evaluations = Counter(
            "colloidnav_evaluator_evaluations", "Evaluations completed", registry=registry
        )
        self.seconds = Gauge(
            "colloidnav_evaluator_duration_seconds", "Wall time of the last evaluation",
            registry=registry,
        )
        self.weights_link = WeightsLinkMetrics("evaluator", registry)

    def record(self, results: dict[str, dict]) -> None:
        for name, res in results.items():
            self.success.labels(name).set(res["success_rate"])
            nan = math.nan
            self.arrival.labels(name).set(nan if res["mean_arrival_time"] is None
                                          else res["mean_arrival_time"])
            self.path.labels(name).set(nan if res["mean_path_length"] is None
                                       else res["mean_path_length"])


def evaluate_all(policy: Policy, config: Config, maps: dict[str, ObstacleMap],
                 episodes: int, seed: int) -> dict[str, dict]:
    cfg = config.evaluator
    params = resolve_physics(config.env.physics)
    return {
        name: evaluate(
            policy, m, episodes=episodes, seed=seed, distance_range=tuple(cfg.distance_range),
            params=params, max_steps=config.env.max_episode_steps,
        )
        for name, m in maps.items()
    }


def run_service(args: argparse.Namespace, config: Config) -> int:
    if args.learner is None or args.run_dir is None:
        raise UsageError("give --learner and --run-dir (service), or --checkpoint")
    cfg = config.evaluator
    keys = load_client(args.keys, "evaluator", "weights") if args.keys is not None else None
    check_metrics_bind(args)
    tls = endpoint_tls(args)
    registry = CollectorRegistry()
    metrics = EvaluatorMetrics(registry)
    port = serve_metrics(args.metrics_port, registry, args.metrics_addr, tls=tls)
    maps = {name: resolve_map(name) for name in cfg.maps}
    episodes = args.episodes or cfg.episodes
    seed = cfg.seed if args.seed is None else args.seed
    out_path = Path(args.run_dir) / "eval.jsonl"
    out_path.parent.mkdir(parents=True, exist_ok=True)
    run_start = float(os.environ.get("COLLOIDNAV_RUN_START", time.time()))
    subscriber = WeightsSubscriber(args.learner, heartbeat_s=config.learner.weights_heartbeat_s,
                                   keys=keys)
    metrics.weights_link.follow(subscriber)
    policy = QNetworkPolicy.untrained(config.learner.network, width=config.env.sensor_width,
                                      proxy=config.env.proxy)
    stop = False

    def request_stop(signum: int, _frame: object) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, request_stop)
    signal.signal(signal.SIGINT, request_stop)
    log.info("evaluating %s every %.0f s (%d episodes each); weights %s; metrics :%d",
             ",".join(maps), cfg.interval_s, episodes, args.learner, port)
    evaluated_version = -2
    meta: dict[str, float] = {}
    next_eval = time.monotonic()

    def unevaluated() -> bool:
        return policy.version not in (evaluated_version, -1)

    def evaluate_newest() -> None:
        nonlocal evaluated_version, next_eval
        t0 = time.monotonic()
        results = evaluate_all(policy, config, maps, episodes, seed)
        record = {
            "time_s": round(time.time() - run_start, 2),
            "env_steps": int(meta.get("env_steps", -1)),
            "updates": int(meta.get("updates", -1)),
            "weights_version": policy.version,
            "results": results,
        }
        append_jsonl(out_path, record)  # one whole line, one write
        metrics.record(results)
        metrics.version.set(policy.version)
        metrics.evaluations.inc()
        metrics.seconds.set(time.monotonic() - t0)
        evaluated_version = policy.version
        next_eval = t0 + cfg.interval_s
        log.info("version %d: %s (%.1f s)", policy.version,
                 " ".join(f"{k} {v['success_rate']:.0%}" for k, v in results.items()),
                 time.monotonic() - t0)

    while not stop:
        weights = subscriber.poll(timeout_ms=200)
        if weights is not None:
            try:
                policy.load_weights(weights.version, weights.arch, weights.tensors)
                meta = weights.meta
            except WeightsMismatch as e:  # evaluate the weights we have
                subscriber.refuse(str(e))
        metrics.weights_link.update()
        if time.monotonic() >= next_eval and unevaluated():
            evaluate_newest()
    if unevaluated():  # stopped between evaluations: the newest weights still get one
        evaluate_newest()
    subscriber.close()
    return 0


def run_standalone(args: argparse.Namespace, config: Config) -> int:
    policy = load_policy(args.checkpoint)
    try:
        if args.map_path is not None:
            maps = {Path(args.map_path).stem: resolve_map(map_path=args.map_path)}
        elif args.map is not None:
            maps = {args.map: resolve_map(args.map)}
        else:
            maps = {name: resolve_map(name) for name in config.evaluator.maps}
    except KeyError as e:  # an unknown map name
        raise UsageError(e.args[0]) from None
    episodes = args.episodes or config.evaluator.episodes
    seed = config.evaluator.seed if args.seed is None else args.seed
    results = evaluate_all(policy, config, maps, episodes, seed)
    for name, res in results.items():
        print(f"{name}: success {res['success_rate']:.1%} over {res['episodes']} episodes, "
              f"mean arrival {res['mean_arrival_time']} tau, "
              f"mean path {res['mean_path_length']} a")
    if args.json:
        print(json.dumps(next(iter(results.values())) if len(results) == 1 else results))
    return 0


def run(args: argparse.Namespace) -> int:
    setup_logging("evaluator", args.log_level, args.log_format)
    torch.set_num_threads(1)
    config = load_config(args.config, args.set)
    if args.checkpoint is not None:
        return run_standalone(args, config)
    return run_service(args, config)
