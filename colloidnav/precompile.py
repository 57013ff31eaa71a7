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

from colloidnav.common.baselines.explorer import explorer_for
from colloidnav.common.baselines.policies import run_episodes
from colloidnav.common.baselines.teacher import FreeSpaceMDPCone
from colloidnav.common.config import Config
from colloidnav.common.sim.envs import resolve_map, resolve_physics
from colloidnav.common.sim.precompile import call_sim_kernels
from colloidnav.common.sim.shortest_path import shortest_path_length
from colloidnav.common.sim.tasks import sample_tasks
from colloidnav.services.bench.replay import synthetic_chunk
from colloidnav.services.replay.buffer import ReplayBuffer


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
