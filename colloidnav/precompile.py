"""`python -m colloidnav.precompile`: compile every numba kernel of the package once.

Every kernel is compiled on its first call and cached (`cache=True`: beside its module, or in
`NUMBA_CACHE_DIR`). On a fresh install nothing is cached, and processes started together (the
actors and the evaluator of `colloidnav train`, the replay, a test suite's workers) would
each compile the same kernels at once: about 15 CPU-seconds a process, minutes on 2 cores
before the first update. This calls them all in one process first, with the argument types
the services use; the others then load the cache. `make venv` runs it; once the cache is warm
it costs the loading only.
"""

from __future__ import annotations

import time

import numpy as np

from colloidnav.common.agent.policy import QNetworkPolicy
from colloidnav.common.baselines.explorer import explorer_for
from colloidnav.common.baselines.policies import run_episodes
from colloidnav.common.baselines.teacher import (
    FreeSpaceMDPCone,
    proxy_cone_actions,
    teacher_actions,
)
from colloidnav.common.config import Config
from colloidnav.common.sim.envs import ColloidNavVectorEnv, resolve_map, resolve_physics
from colloidnav.common.sim.geodesic import EpisodeDistances
from colloidnav.common.sim.shortest_path import shortest_path_length
from colloidnav.common.sim.tasks import sample_tasks
from colloidnav.services.bench.replay import synthetic_chunk
from colloidnav.services.replay.buffer import ReplayBuffer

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


def precompile(config: Config | None = None) -> float:
    """Call every kernel; the seconds it took."""
    t0 = time.monotonic()
    config = config or Config()
    call_sim_kernels(config)  # the actors' and the evaluator's
    rng = np.random.default_rng(0)
    buffer = ReplayBuffer(256, width=config.env.sensor_width, seed=0)  # the replay's
    for _ in range(3):  # past its capacity: evictions too
        buffer.insert(synthetic_chunk(rng, 128, config.env.sensor_width))
    batch = buffer.sample(32)
    buffer.update_priorities(batch["ids"], np.ones(len(batch["ids"])))
    obstacle_map = resolve_map("Moon")  # the report's and the benchmarks' references
    starts, goals = sample_tasks(obstacle_map, 2, rng, (20.0, 40.0))
    shortest_path_length(obstacle_map, starts[0, :2], goals[0])
    run_episodes(explorer_for(obstacle_map, FreeSpaceMDPCone()), obstacle_map, starts, goals,
                 resolve_physics(config.env.physics), rng, max_steps=4)
    return time.monotonic() - t0


if __name__ == "__main__":
    print(f"numba kernels compiled or loaded from the cache in {precompile():.1f} s")
