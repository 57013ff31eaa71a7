"""`colloidnav bench teacher`: how well each teacher navigates, map by map.

Teachers know the map; the agent never does. On every map the straight-line rule (the
paper's Eq. 3, no map), the explorer (the teacher on what its own view has shown it, with
memory: a yardstick for an agent with memory) and the geodesic teacher run the evaluator's
fixed tasks (300 at 20-40 a, seed 5, as `colloidnav evaluator --episodes 300 --seed 5`).
The MDP teacher plans a bank of targets per map (cached on disk,
`common.baselines.teacher.mdp_cache_dir`) and runs starts at 20-40 a from them; the geodesic
teacher runs the same bank tasks beside it. Held-out test maps are scored as a ceiling
only: no teacher is tuned or trained on them.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from colloidnav.common.baselines.explorer import explorer_for
from colloidnav.common.baselines.policies import (
    Policy,
    RulePolicy,
    censored_mean_time,
    run_episodes,
)
from colloidnav.common.baselines.teacher import (
    FreeSpaceMDPCone,
    GeodesicPolicy,
    MDPBankPolicy,
    ProxyConePolicy,
)
from colloidnav.common.config import Config
from colloidnav.common.params import physics_preset
from colloidnav.common.sim.mapgen import TEST_MAPS, get_map, procedural_map
from colloidnav.common.sim.maps import ObstacleMap
from colloidnav.common.sim.tasks import sample_tasks

PROCEDURAL_BENCH_SEED = 7_000_001
"""Seed of the procedural map scored here (actors draw theirs from their own generators)."""
MDP_MAX_CELLS = 100 * 100
"""Maps larger than this get no MDP plan (LargeTest: about a million states)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add = parser.add_argument
    add("--maps", default="FreeSpace,TrainA,TrainB,Procedural," + ",".join(TEST_MAPS),
      help="maps to score, comma-separated")
    add("--episodes", type=int, default=300, help="tasks per map (the evaluator's, seed --seed)")
    add("--seed", type=int, default=5, help="seed of the tasks")
    add("--mdp-targets", type=int, default=4, help="targets planned per map for the MDP (0: none)")


def _score(policy: Policy, m: ObstacleMap, starts: np.ndarray, goals: np.ndarray,
           seed: int, max_steps: int) -> dict[str, float]:
    params = physics_preset(Config().env.physics)
    r = run_episodes(policy, m, starts, goals, params, np.random.default_rng(seed + 1), max_steps)
    tc = params.control_interval
    return {
        "success_rate": float(r["success"].mean()),
        "mean_arrival_time": float(np.mean(r["arrival_time"][r["success"]]))
        if r["success"].any() else float("nan"),
        "censored_mean_time": censored_mean_time(r, max_steps, tc),
        "episodes": len(starts),
    }


def bank_tasks(m: ObstacleMap, targets: int, per_target: int, rng: np.random.Generator,
               distance_range: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """`targets` free targets and `per_target` free starts at distance_range from each."""
    _, goals = sample_tasks(m, targets, rng, distance_range)
    starts, out_goals = [], []
    lo, hi = distance_range
    for goal in goals:
        found = 0
        for _ in range(200):
            cand = m.sample_free(rng, 256)
            d = np.hypot(*(cand - goal).T)
            ok = cand[(d >= lo) & (d <= hi)][: per_target - found]
            starts.append(ok)
            found += len(ok)
            if found >= per_target:
                break
        out_goals.append(np.repeat(goal[None], found, axis=0))
    xy = np.concatenate(starts)
    pose = np.column_stack([xy, rng.uniform(0, 2 * np.pi, len(xy))])
    return pose, np.concatenate(out_goals)


def run(args: argparse.Namespace) -> int:
    config = Config()
    cone = FreeSpaceMDPCone()
    max_steps = config.env.max_episode_steps
    distance = tuple(config.evaluator.distance_range)
    params = physics_preset(config.env.physics)
    results: dict[str, dict] = {}
    for name in [n.strip() for n in args.maps.split(",") if n.strip()]:
        m = procedural_map(PROCEDURAL_BENCH_SEED) if name == "Procedural" else get_map(name)
        t0 = time.perf_counter()
        starts, goals = sample_tasks(m, args.episodes, np.random.default_rng(args.seed), distance)
        row: dict = {"split": "held-out (ceiling only)" if name in TEST_MAPS else "training"}
        row["rule"] = _score(RulePolicy(), m, starts, goals, args.seed, max_steps)
        row["explorer"] = _score(explorer_for(m, cone), m, starts, goals, args.seed, max_steps)
        row["proxy_cone"] = _score(ProxyConePolicy(cone), m, starts, goals, args.seed,
                                   max_steps)
        row["geodesic"] = _score(GeodesicPolicy(m, cone), m, starts, goals, args.seed,
                                 max_steps)
        if args.mdp_targets > 0 and not m.unbounded and m.grid.size <= MDP_MAX_CELLS:
            bank_starts, bank_goals = bank_tasks(
                m, args.mdp_targets, max(1, args.episodes // args.mdp_targets),
                np.random.default_rng(args.seed + 1000), distance,
            )
            mdp = MDPBankPolicy(m, np.unique(bank_goals, axis=0), params)
            row["mdp_bank"] = _score(mdp, m, bank_starts, bank_goals, args.seed, max_steps)
            row["geodesic_bank"] = _score(GeodesicPolicy(m, cone), m, bank_starts, bank_goals,
                                          args.seed, max_steps)
            row["mdp_planned_now"] = mdp.planned
        row["seconds"] = round(time.perf_counter() - t0, 1)
        results[name] = row
        cells = [f"{k} {v['success_rate']:.1%} <T> {v['censored_mean_time']:.1f}"
                 for k, v in row.items() if isinstance(v, dict)]
        print(f"{name:11s} ({row['split']}): " + "; ".join(cells), flush=True)
    if args.json:
        print(json.dumps({"cone": "free-space-mdp", "distance_range": distance,
                          "episodes": args.episodes, "seed": args.seed, "maps": results}))
    return 0
