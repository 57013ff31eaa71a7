"""Physics kernel: statistics of Eq. (1), hard obstacles, periodic wrapping, determinism.

Statistical checks use fixed seeds and 5-standard-error tolerances, so they are deterministic
and would fail on a real bias (e.g. a wrong noise amplitude or a missing drift term).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from colloidnav.common.params import PhysicsParams, physics_preset
from colloidnav.common.sim.maps import ObstacleMap
from colloidnav.common.sim.physics import advance, advance_actions, standard_normals

DEFAULT = PhysicsParams()
SAMPLE_TIMES = (0.1, 0.5, 1.0, 2.0, 5.0, 10.0)  # in tau; multiples of tc = 0.1


def msd_theory(t: float, params: PhysicsParams, on: bool) -> float:
    """Active Brownian particle MSD in 2-D (Dr in 1/tau)."""
    dr, v = params.rot_diffusivity, params.vmax if on else 0.0
    return 4.0 * params.trans_diffusivity * t + 2.0 * v**2 / dr**2 * (
        dr * t + math.exp(-dr * t) - 1.0
    )


def run_free(n: int, on: bool, params: PhysicsParams, seed: int, times=SAMPLE_TIMES):
    """Squared displacements (len(times), n) and orientation changes in free space."""
    rng = np.random.default_rng(seed)
    x, y = np.zeros(n), np.zeros(n)
    theta = rng.uniform(-np.pi, np.pi, n)
    theta0 = theta.copy()
    speeds = np.full(n, params.vmax if on else 0.0)
    free = ObstacleMap.free_space()
    steps = [round(t / params.control_interval) for t in times]
    r2, dtheta = [], []
    for k in range(1, max(steps) + 1):
        collided = advance(x, y, theta, speeds, free, params, rng)
        assert not collided.any()
        if k in steps:
            r2.append(x**2 + y**2)
            dtheta.append(theta - theta0)
    return np.array(r2), np.array(dtheta)


def assert_mean_close(samples: np.ndarray, expected: float, what: str) -> None:
    se = samples.std(ddof=1) / math.sqrt(samples.size)
    assert abs(samples.mean() - expected) < 5 * se, (
        f"{what}: mean {samples.mean():.4g} vs expected {expected:.4g} (se {se:.3g})"
    )


@pytest.mark.parametrize("on", [False, True], ids=["off", "on"])
def test_free_msd_matches_active_brownian_theory(on):
    r2, _ = run_free(3000, on, DEFAULT, seed=11)
    for t, samples in zip(SAMPLE_TIMES, r2, strict=True):
        assert_mean_close(samples, msd_theory(t, DEFAULT, on), f"MSD at t={t}")


def test_on_msd_low_noise_preset_and_coarse_substeps():
    # low noise: the drift term dominates; 10 substeps: rotation takes the exact sin/cos path
    for params in (physics_preset("low-noise"), DEFAULT.replace(substeps=10)):
        r2, _ = run_free(2000, True, params, seed=5, times=(0.5, 3.0))
        for t, samples in zip((0.5, 3.0), r2, strict=True):
            assert_mean_close(samples, msd_theory(t, params, True), f"{params} t={t}")


def test_orientation_diffuses_with_rot_diffusivity():
    _, dtheta = run_free(3000, False, DEFAULT, seed=3, times=(0.5, 2.0))
    for t, d in zip((0.5, 2.0), dtheta, strict=True):
        assert_mean_close(d**2, 2.0 * DEFAULT.rot_diffusivity * t, f"<dtheta^2> at t={t}")
        assert_mean_close(np.cos(d), math.exp(-DEFAULT.rot_diffusivity * t), f"<cos> t={t}")


def test_kernel_normals_are_standard_normal():
    z = standard_normals(2_000_000, np.random.default_rng(0)).astype(np.float64)
    n = z.size
    assert abs(z.mean()) < 5 / math.sqrt(n)
    assert abs(z.var() - 1.0) < 5 * math.sqrt(2.0 / n)
    assert abs(np.mean(z**4) - 3.0) < 5 * math.sqrt(96.0 / n)
    # the tails come from the slow path of the ziggurat: check them explicitly
    for k in (2.0, 3.0, 4.0):
        p = 2 * stats.norm.sf(k)
        assert abs(np.mean(np.abs(z) > k) - p) < 5 * math.sqrt(p * (1 - p) / n)
    assert stats.kstest(z[:200_000], "norm").pvalue > 1e-4


def u_trap(size: int = 40) -> np.ndarray:
    """A bounded map with a U-shaped pocket (open towards +x) and a wall band."""
    grid = np.zeros((size, size), dtype=bool)
    grid[10:30, 10:12] = True  # back of the U
    grid[10:12, 10:25] = True  # lower arm
    grid[28:30, 10:25] = True  # upper arm
    grid[:, 34:36] = True  # wall band near the right edge
    grid[18:22, 34:36] = False  # with a notch
    return grid


@pytest.mark.parametrize("cell", [1.0, 0.5])
def test_centres_never_enter_obstacles_near_walls_and_in_traps(cell):
    grid = u_trap()
    obstacle_map = ObstacleMap(grid, cell=cell)
    rng = np.random.default_rng(7)
    n = 600
    # starts inside the U's pocket, along the wall band and at the map edges
    starts = np.concatenate([
        rng.uniform([12.5, 12.5], [24.0, 27.5], (n // 3, 2)),
        rng.uniform([30.0, 0.5], [33.9, 39.5], (n // 3, 2)),
        rng.uniform([0.1, 0.1], [3.0, 39.9], (n - 2 * (n // 3), 2)),
    ]) * cell
    assert not obstacle_map.blocked(starts).any()
    x, y = starts[:, 0].copy(), starts[:, 1].copy()
    theta = rng.uniform(-np.pi, np.pi, n)
    hits = np.zeros(n, dtype=int)
    for _ in range(150):
        actions = rng.integers(0, 2, n)
        hits += advance_actions(x, y, theta, actions, obstacle_map, DEFAULT, rng)
        assert not obstacle_map.blocked(np.stack([x, y], axis=1)).any()
    assert (hits > 0).mean() > 0.3  # collisions did happen, in every group
    assert (hits[: n // 3] > 0).any() and (hits[-(n // 3):] > 0).any()


def test_boxed_particle_stays_put_but_keeps_turning():
    grid = np.ones((5, 5), dtype=bool)
    grid[2, 2] = False  # one free cell, everything around it blocked
    x, y, theta = np.array([2.5]), np.array([2.5]), np.array([0.3])
    rng = np.random.default_rng(1)
    collided = advance(x, y, theta, np.array([20.0]), ObstacleMap(grid), DEFAULT, rng)
    assert collided[0]
    assert 2.0 <= x[0] < 3.0 and 2.0 <= y[0] < 3.0
    assert theta[0] != 0.3


def test_periodic_positions_stay_unwrapped_and_wrap_for_lookups():
    grid = np.zeros((20, 20), dtype=bool)
    grid[5:8, :] = True  # a horizontal band: y in [5, 8) of every period is blocked
    periodic = ObstacleMap(grid, periodic=True)
    rng = np.random.default_rng(2)
    n = 400
    x = rng.uniform(0, 20, n)
    y = rng.uniform(9, 19, n)
    theta = rng.uniform(-np.pi, np.pi, n)
    for _ in range(200):
        advance(x, y, theta, np.full(n, DEFAULT.vmax), periodic, DEFAULT, rng)
        assert not periodic.blocked(np.stack([x, y], axis=1)).any()
    # particles crossed the x boundary (unwrapped), but the band kept them in their strip
    assert (x < 0).any() and (x > 20).any()
    strip = np.floor((y - 8.0) / 20.0)
    assert (strip == 0).all()


def test_empty_periodic_map_diffuses_like_free_space():
    periodic = ObstacleMap(np.zeros((4, 4), dtype=bool), periodic=True)
    rng = np.random.default_rng(9)
    n = 3000
    x, y, theta = np.full(n, 2.0), np.full(n, 2.0), rng.uniform(-np.pi, np.pi, n)
    for _ in range(20):  # t = 2 tau: most particles have left the 4 x 4 cell
        advance(x, y, theta, np.full(n, DEFAULT.vmax), periodic, DEFAULT, rng)
    assert_mean_close((x - 2.0) ** 2 + (y - 2.0) ** 2, msd_theory(2.0, DEFAULT, True), "MSD")


def test_same_seed_same_trajectory_different_seed_differs():
    obstacle_map = ObstacleMap(u_trap())

    def trajectory(seed: int) -> np.ndarray:
        rng = np.random.default_rng(seed)
        x, y = np.full(64, 15.0), np.full(64, 20.0)
        theta = np.linspace(0, 6, 64)
        out = []
        for _ in range(10):
            advance_actions(x, y, theta, rng.integers(0, 2, 64), obstacle_map, DEFAULT, rng)
            out.append(np.stack([x, y, theta]))
        return np.array(out)

    a, b, c = trajectory(42), trajectory(42), trajectory(43)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_rejects_state_it_cannot_update_in_place():
    x = np.zeros(3, dtype=np.float32)
    with pytest.raises(TypeError):
        advance(x, x, x, 0.0, ObstacleMap.free_space(), DEFAULT, np.random.default_rng())
