"""Compile the simulator's numba kernels once, into numba's on-disk cache.

Every kernel is compiled on its first call and cached (`cache=True`: beside its module, or in
numba's user cache where that folder is read-only). On a fresh install nothing is cached, and
processes started together (the actors and the evaluator of `colloidnav train`, or a test
suite) would each compile the same kernels at once: about 15 CPU-seconds a process, minutes
on 2 cores before the first transition. `precompile()` runs the paths the actors and the
evaluator take, with their argument types, in one process first; the others then load the
cache. Once it is warm a call costs the loading only.

`python -m colloidnav.common.sim.precompile` (`make venv` runs it) prints the seconds taken.
"""

from __future__ import annotations

import time

import numpy as np

from colloidnav.common.agent.policy import QNetworkPolicy
from colloidnav.common.baselines.policies import run_episodes
from colloidnav.common.baselines.teacher import (
    FreeSpaceMDPCone,
    proxy_cone_actions,
    teacher_actions,
)
from colloidnav.common.config import Config
from colloidnav.common.sim.envs import ColloidNavVectorEnv, resolve_map, resolve_physics
from colloidnav.common.sim.geodesic import EpisodeDistances
from colloidnav.common.sim.tasks import sample_tasks

STEPS = 40
"""Control steps of the actor-like rollout: each kernel is called at least once."""


def precompile(config: Config | None = None) -> float:
    """Call every kernel an actor and the evaluator call; the seconds it took."""
    t0 = time.monotonic()
    config = config or Config()
    cfg, env_cfg = config.actor, config.env
    env = ColloidNavVectorEnv(
        4, list(cfg.maps), map_weights=list(cfg.map_weights), physics=env_cfg.physics,
        max_episode_steps=STEPS // 2, distance_range=tuple(cfg.curriculum_start),
        sensor_width=env_cfg.sensor_width, fresh_map_slots=cfg.fresh_map_slots,
        episodes_per_map=1, proxy=env_cfg.proxy,
    )
    env.reset(seed=0)
    distances = EpisodeDistances(env.maps, env.num_envs)
    cone = FreeSpaceMDPCone()
    rng = np.random.default_rng(0)
    for _ in range(STEPS):  # episodes end at STEPS // 2: resets and fresh maps too
        distances.refresh(env.episode_ids, env.map_index, env.goal)
        direction, distance = distances.descent(env.pose[:, :2], env.goal)
        teacher_actions(cone, env.pose[:, 2], direction, distance)
        proxy_cone_actions(cone, env.pose, env.proxy_point)
        env.step(rng.integers(0, 2, env.num_envs))
    obstacle_map = resolve_map(config.evaluator.maps[-1])
    starts, goals = sample_tasks(obstacle_map, 2, rng, tuple(config.evaluator.distance_range))
    policy = QNetworkPolicy.untrained(config.learner.network, width=env_cfg.sensor_width,
                                      proxy=env_cfg.proxy)
    run_episodes(policy, obstacle_map, starts, goals,
                 resolve_physics(env_cfg.physics), rng, max_steps=4)
    return time.monotonic() - t0


if __name__ == "__main__":
    print(f"numba kernels compiled or loaded from the cache in {precompile():.1f} s")
