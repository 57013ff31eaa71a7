"""`colloidnav bench sim`: throughput of the physics kernel, image rendering and vector env.

All figures are for ONE core (the kernels are single-threaded; actors run a process per core),
N = 256 particles on the obstacle training map TrainA. Each figure is measured for about
`--seconds`, after a warm-up call that also triggers (or loads the cached) JIT compile. Rates
are per wall-clock second; `cpu_*` figures divide by this process's CPU time instead, which is
the steadier number on a shared machine.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable

import numpy as np

from colloidnav.common.params import PhysicsParams
from colloidnav.common.sim.maps import ObstacleMap
from colloidnav.common.sim.physics import advance_actions
from colloidnav.common.sim.sensing import body_frame_goal_offset, render_images

N = 256
SEED = 0


def obstacle_map() -> ObstacleMap:
    try:
        from colloidnav.common.sim.mapgen import get_map
    except ImportError:  # map generators not available: a comparable random 80 x 80 field
        grid = np.random.default_rng(SEED).random((80, 80)) < 0.18
        return ObstacleMap(grid, name="random80")
    return get_map("TrainA")


def rate(work: Callable[[], int], seconds: float) -> tuple[float, float]:
    """(units per wall second, units per CPU second) of `work`, which returns its units."""
    work()  # warm-up: JIT compile or cache load, first-touch allocations
    units = 0
    wall0, cpu0 = time.perf_counter(), time.process_time()
    while True:
        units += work()
        wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
        if wall >= seconds:
            return units / wall, units / max(cpu, 1e-9)


def numpy_substeps(
    x: np.ndarray, y: np.ndarray, theta: np.ndarray, speeds: np.ndarray,
    obstacle_map: ObstacleMap, params: PhysicsParams, rng: np.random.Generator,
) -> None:
    """The same control interval as a plain numpy loop over substeps: the baseline."""
    rows, cols = obstacle_map.grid.shape
    padded = np.pad(obstacle_map.grid, 1, constant_values=True)  # the border is off-map
    dt = params.dt
    sig_t = math.sqrt(2 * params.trans_diffusivity * dt)
    sig_r = math.sqrt(2 * params.rot_diffusivity * dt)
    for _ in range(params.substeps):
        noise = rng.standard_normal((3, x.size))
        nx = x + speeds * dt * np.cos(theta) + sig_t * noise[0]
        ny = y + speeds * dt * np.sin(theta) + sig_t * noise[1]
        c = np.clip(np.floor(nx / obstacle_map.cell), -1, cols).astype(np.int64) + 1
        r = np.clip(np.floor(ny / obstacle_map.cell), -1, rows).astype(np.int64) + 1
        blocked = padded[r, c]
        x[:] = np.where(blocked, x, nx)
        y[:] = np.where(blocked, y, ny)
        theta += sig_r * noise[2]


def measure(seconds: float) -> dict[str, float | str]:
    omap = obstacle_map()
    params = PhysicsParams()
    rng = np.random.default_rng(SEED)
    start = omap.sample_free(rng, N)
    x, y = start[:, 0].copy(), start[:, 1].copy()
    theta = rng.uniform(-np.pi, np.pi, N)
    targets = omap.sample_free(rng, N)
    per_step = N * params.substeps

    def physics() -> int:
        advance_actions(x, y, theta, rng.integers(0, 2, N), omap, params, rng)
        return per_step

    def baseline() -> int:
        speeds = rng.integers(0, 2, N) * params.vmax
        numpy_substeps(x, y, theta, speeds, omap, params, rng)
        return per_step

    images = np.empty((N, 30, 30), dtype=np.uint8)

    def render() -> int:
        theta[:] += 0.01  # new poses each call
        render_images(omap, x, y, theta, out=images)
        return N

    def env_step_parts() -> int:
        advance_actions(x, y, theta, rng.integers(0, 2, N), omap, params, rng)
        render_images(omap, x, y, theta, out=images)
        body_frame_goal_offset(x, y, theta, targets[:, 0], targets[:, 1])
        return N

    results: dict[str, float | str] = {"map": omap.name, "n": N}
    for name, work in (
        ("particle_substeps_per_s", physics),
        ("numpy_baseline_particle_substeps_per_s", baseline),
        ("observations_per_s", render),
        ("kernel_env_steps_per_s", env_step_parts),
    ):
        results[name], results[f"cpu_{name}"] = rate(work, seconds)
    try:
        from colloidnav.common.sim.envs import ColloidNavVectorEnv
    except ImportError:
        results["env_steps_per_s_source"] = "kernel parts (vector env not importable)"
        results["env_steps_per_s"] = results["kernel_env_steps_per_s"]
        return results
    env = ColloidNavVectorEnv(N, maps=omap, physics=params)
    env.reset(seed=SEED)

    def env_step() -> int:
        env.step(rng.integers(0, 2, N))
        return N

    results["env_steps_per_s"], results["cpu_env_steps_per_s"] = rate(env_step, seconds)
    results["env_steps_per_s_source"] = "ColloidNavVectorEnv"
    return results


def run(args: argparse.Namespace) -> int:
    results = measure(float(args.seconds))
    base = float(results["cpu_numpy_baseline_particle_substeps_per_s"])
    print(f"sim benchmark: N = {results['n']} particles on map {results['map']}, one core")
    for key, value in results.items():
        if isinstance(value, float):
            print(f"  {key:45s} {value:12.4g}")
    print(f"  kernel speed-up over the numpy loop (CPU time): "
          f"{float(results['cpu_particle_substeps_per_s']) / base:.1f}x")
    if args.json:
        print(json.dumps(results))
    return 0
