"""The report's statistics on cases with known answers: the far mode of a displacement
distribution, MSD exponents of ballistic and diffusive motion, the crossover of an MSD with a
known crossover time, drift and diffusivity, and the rule fit recovering the rule it is shown."""

from __future__ import annotations

import math

import numpy as np
import pytest

from colloidnav.common.baselines.policies import RulePolicy
from colloidnav.services.report import displacements, paper_check, rule_fit
from colloidnav.services.report.msd_stats import (
    crossover,
    drift_diffusion,
    exponent,
    fit_intersection,
    local_exponent,
    msd_curve,
)

UNIT = 20.0  # vmax tau in a


def test_far_mode_finds_a_known_mode_and_counts_the_waiting_runs():
    rng = np.random.default_rng(0)
    waiting = rng.normal(0.0, 0.05, 3000)  # the near mode at 0
    moving = rng.normal(0.75, 0.06, 2000)  # the far mode at 0.75 vmax tau
    parallel = np.concatenate([waiting, moving]) * UNIT
    assert displacements.far_mode(parallel, UNIT) == pytest.approx(0.75, abs=0.05)
    for width in displacements.WIDTHS:
        assert displacements.far_mode(parallel, UNIT, width) == pytest.approx(0.75, abs=0.06)
    table = displacements.mode_table(parallel, UNIT, np.array([0.4]))
    assert table["far_share"] == pytest.approx(0.4, abs=0.02)  # the waiting runs count
    assert table["far_median_vmax_tau"] == pytest.approx(0.75, abs=0.02)
    assert table["peak_to_shelf"] > 2  # a peak, not a shelf
    # a flat shelf has no mode: its tallest bin is barely above the median bin
    shelf = np.concatenate([waiting, rng.uniform(0.3, 0.9, 20000)]) * UNIT
    assert displacements.mode_table(shelf, UNIT, np.array([0.5]))["peak_to_shelf"] < 1.2
    assert math.isnan(displacements.far_mode(waiting * 0.0, UNIT))


def _lags() -> np.ndarray:
    return np.geomspace(0.1, 1000.0, 200)


def test_exponents_of_ballistic_and_diffusive_motion():
    t = _lags()
    assert exponent(t, 4.0 * t**2, (0.5, 5.0)) == pytest.approx(2.0, abs=1e-9)
    assert exponent(t, 4 * 1.3 * t, (0.5, 5.0)) == pytest.approx(1.0, abs=1e-9)
    # and from trajectories: straight lines at constant speed, and Brownian walkers
    rng = np.random.default_rng(1)
    steps, dt = 2000, 0.1
    heading = rng.uniform(0, 2 * np.pi, 20)
    line = np.arange(steps + 1)[:, None, None] * dt * 5.0 * np.stack(
        [np.cos(heading), np.sin(heading)], axis=-1)[None]
    tl, ml = msd_curve(line, dt)
    assert exponent(tl, ml, (0.5, 50.0)) == pytest.approx(2.0, abs=1e-6)
    walk = np.cumsum(rng.normal(0, math.sqrt(2 * 1.0 * dt), (steps + 1, 200, 2)), axis=0)
    tw, mw = msd_curve(walk, dt)
    assert exponent(tw, mw, (0.5, 20.0)) == pytest.approx(1.0, abs=0.05)


@pytest.mark.parametrize(("diff", "v"), [(30.0, 5.0), (50.0, 2.0)])
def test_crossover_of_drift_plus_diffusion(diff: float, v: float):
    # MSD = 4 D t + v^2 t^2: local exponent 1 + x / (1 + x), x = v^2 t / (4 D)
    t = _lags()
    msd = 4 * diff * t + v**2 * t**2
    t_eq = 4 * diff / v**2
    mid, slope = local_exponent(t, msd)
    x = v**2 * mid / (4 * diff)
    assert slope == pytest.approx(1 + x / (1 + x), abs=2e-3)
    # the two terms are equal where the exponent reaches 1.5; it reaches 1.9 nine times later
    assert crossover(t, msd, level=1.5) == pytest.approx(t_eq, rel=0.01)
    assert crossover(t, msd, level=1.9) == pytest.approx(9 * t_eq, rel=0.01)
    # the power laws fitted well before and well after meet where the terms are equal
    wide = np.geomspace(1e-4, 1e5, 400)
    assert fit_intersection(wide, 4 * diff * wide + v**2 * wide**2,
                            (t_eq / 1000, t_eq / 300), (300 * t_eq, 1000 * t_eq)) == \
        pytest.approx(t_eq, rel=0.02)


def test_crossover_moves_with_the_physics_not_with_the_lag_grid():
    # two MSDs 10% apart in crossover time on the report's grid give crossovers 10% apart
    steps, dt = 10000, 0.1
    lags = np.unique(np.geomspace(1, steps // 2, 120).astype(int)) * dt
    a = crossover(lags, 4 * 30.0 * lags + 25.0 * lags**2)
    b = crossover(lags, 4 * 33.0 * lags + 25.0 * lags**2)
    assert b / a == pytest.approx(1.1, rel=0.01)


def test_crossover_edge_cases():
    t = _lags()
    assert crossover(t, t**2) == pytest.approx(t[0])  # always ballistic
    assert math.isnan(crossover(t, t))  # never ballistic
    assert math.isnan(fit_intersection(t, t**2, (0.1, 1.0), (10.0, 100.0)))  # parallel


def test_drift_diffusion_of_a_drifting_brownian_cloud():
    rng = np.random.default_rng(2)
    steps, dt, v, diff = 4000, 0.1, 3.0, 10.0
    noise = rng.normal(0, math.sqrt(2 * diff * dt), (steps, 100, 2))
    drift = np.array([v * dt / math.sqrt(2), v * dt / math.sqrt(2)])
    xy = np.concatenate([np.zeros((1, 100, 2)), np.cumsum(noise + drift, axis=0)])
    v_d, d_eff, t_eq = drift_diffusion(xy, dt)
    assert v_d == pytest.approx(v, rel=0.03)
    assert d_eff == pytest.approx(diff, rel=0.1)
    assert t_eq == pytest.approx(4 * diff / v**2, rel=0.15)


@pytest.mark.parametrize(("d_c", "alpha_deg"), [(8.0, 30.0), (12.0, 45.0), (5.0, 60.0)])
def test_rule_fit_recovers_the_rule_from_its_own_actions(d_c: float, alpha_deg: float):
    offsets, actions = rule_fit.body_frame_actions(
        RulePolicy(d_c=d_c, alpha_c=math.radians(alpha_deg)), step=0.5)
    fit_d, fit_alpha, agreement = rule_fit.fit_rule(offsets, actions)
    assert agreement == 1.0
    assert fit_d == pytest.approx(d_c, abs=0.5)
    assert math.degrees(fit_alpha) == pytest.approx(alpha_deg, abs=2.0)


def test_jitter_speed_of_a_particle_that_never_switches_on():
    # a 2-D Gaussian step of sigma per axis has mean length sigma sqrt(pi / 2)
    summary = {"trans_diffusivity": 4 / 3, "control_interval_tau": 0.1, "vmax": 20.0}
    rng = np.random.default_rng(3)
    steps = rng.normal(0, math.sqrt(2 * 4 / 3 * 0.1), (200000, 2))
    measured = np.mean(np.hypot(*steps.T)) / 0.1 / 20.0
    assert paper_check.jitter_speed(summary) == pytest.approx(measured, rel=0.01)
    assert paper_check.jitter_speed({}) is None


def test_fig4_measure_gives_the_drift_in_vmax():
    from colloidnav.services.report import msd

    steps, dt, vmax = 2000, 0.1, 20.0
    along = np.arange(steps + 1)[:, None] * dt * 5.0  # 5 a/tau along 45 degrees
    xy = np.repeat((along * msd.DIRECTION)[:, None, :], 3, axis=1)
    entry = msd.measure(xy, dt, (40.0, 100.0), vmax)
    assert entry["drift_speed_vmax"] == pytest.approx(5.0 / vmax)
    assert entry["v_d"] == pytest.approx(5.0)
    assert entry["long"] == pytest.approx(2.0)
