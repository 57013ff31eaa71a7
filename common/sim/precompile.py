"""The simulator's numba kernels as the actors and the evaluator call them, in one process.

`colloidnav.precompile` (`python -m colloidnav.precompile`) calls this, and the replay's and
the references' kernels, so that processes started together load numba's cache instead of
each compiling the same kernels at once.
"""

from __future__ import annotations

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


def call_sim_kernels(config: Config) -> None:
    """Call every kernel an actor and the evaluator call, with their argument types."""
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
