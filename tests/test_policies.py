import math

import numpy as np
import pytest

from colloidnav.common.baselines.policies import (
    POLICIES,
    AlwaysOnPolicy,
    RandomPolicy,
    RulePolicy,
    censored_mean_time,
    make_policy,
    register_policy,
    run_episodes,
)
from colloidnav.common.params import PhysicsParams
from colloidnav.common.sim.maps import ObstacleMap

PARAMS = PhysicsParams()
QUIET = PhysicsParams(trans_diffusivity=1e-9, rot_diffusivity=1e-9)


def _at(x: float, y: float, theta: float) -> np.ndarray:
    return np.array([[x, y, theta]])


def test_rule_follows_eq3():
    rule = RulePolicy()
    assert rule.d_c == pytest.approx(8.0) and rule.alpha_c == pytest.approx(math.radians(30))
    cases = [
        ((0, 0, 0.0), (50, 0), 1),  # straight ahead, far
        ((0, 0, 0.0), (-50, 0), 0),  # behind
        ((0, 0, 0.0), (5 * math.cos(0.4), 5 * math.sin(0.4)), 1),  # close, 23 deg
        ((0, 0, 0.0), (5 * math.cos(0.7), 5 * math.sin(0.7)), 0),  # close, 40 deg
        ((0, 0, math.pi / 2), (0, 5), 1),  # heading matters, not the world axes
        # far at 80 deg: d_n = 100 cos 80 = 17 >= d_c with the true offset
        ((0, 0, 0.0), (100 * math.cos(1.4), 100 * math.sin(1.4)), 1),
    ]
    for pose, goal, want in cases:
        got = rule({}, _at(*pose), np.array([goal], dtype=float))
        assert got.tolist() == [want], (pose, goal)


def test_rule_on_the_proxy_target_clips_far_targets():
    far_side = np.array([[100 * math.cos(1.4), 100 * math.sin(1.4)]])
    assert RulePolicy(proxy_radius=30.0)({}, _at(0, 0, 0), far_side).tolist() == [0]


def test_registry_builds_known_policies_and_accepts_new_ones():
    assert {"random", "always-on", "rule", "mdp"} <= set(POLICIES)
    assert isinstance(make_policy("rule", alpha_c=0.1), RulePolicy)
    assert isinstance(make_policy("always-on"), AlwaysOnPolicy)
    with pytest.raises(ValueError, match="unknown policy"):
        make_policy("nope")
    register_policy("test-off", lambda: AlwaysOnPolicy())
    try:
        assert make_policy("test-off")({}, np.zeros((3, 3)), np.zeros((3, 2))).tolist() == [1] * 3
    finally:
        POLICIES.pop("test-off")


def test_random_policy_is_seeded_and_mixes():
    pose, goal = np.zeros((1000, 3)), np.zeros((1000, 2))
    a = RandomPolicy(seed=3)({}, pose, goal)
    assert np.array_equal(a, RandomPolicy(seed=3)({}, pose, goal))
    assert 0.4 < a.mean() < 0.6


def test_run_episodes_deterministic_straight_run():
    # no noise, heading at the target 19 a away: 2 a per step, done within R = 2 of it
    starts = np.array([[0.0, 0.0, 0.0], [5.0, 5.0, 0.0]])
    goals = np.array([[19.0, 0.0], [6.0, 5.0]])  # the second starts inside the target
    out = run_episodes(AlwaysOnPolicy(), ObstacleMap.free_space(), starts, goals, QUIET,
                       np.random.default_rng(0), max_steps=50, record=True)
    assert out["success"].tolist() == [True, True]
    assert out["steps"].tolist() == [9, 0]  # x = 18 after 9 steps; 16 is 3 a away
    assert out["arrival_time"] == pytest.approx([0.9, 0.0])
    assert out["path_length"] == pytest.approx([18.0, 0.0], abs=1e-3)
    traj = out["trajectories"]
    assert np.allclose(traj[9:, 0], traj[9, 0])  # frozen once arrived
    assert (out["actions"][9:, 0] == -1).all() and (out["actions"][:9, 0] == 1).all()


def test_path_length_sums_control_step_displacements():
    rng = np.random.default_rng(1)
    starts = np.column_stack([np.zeros(20), np.zeros(20), rng.uniform(0, 2 * np.pi, 20)])
    goals = np.full((20, 2), 1000.0)  # never reached
    out = run_episodes(RandomPolicy(2), ObstacleMap.free_space(), starts, goals, PARAMS, rng,
                       max_steps=30, record=True)
    steps = np.diff(out["trajectories"][:, :, :2], axis=0)
    assert out["path_length"] == pytest.approx(np.hypot(steps[..., 0], steps[..., 1]).sum(0))
    assert not out["success"].any() and np.isnan(out["arrival_time"]).all()


def test_rule_beats_always_on_in_free_space():
    n, max_steps = 200, 600
    rng = np.random.default_rng(7)
    distance = rng.uniform(20.0, 30.0, n)
    angle = rng.uniform(0, 2 * np.pi, n)
    starts = np.column_stack([np.zeros(n), np.zeros(n), rng.uniform(0, 2 * np.pi, n)])
    goals = np.column_stack([distance * np.cos(angle), distance * np.sin(angle)])
    results = {
        name: run_episodes(make_policy(name), ObstacleMap.free_space(), starts, goals, PARAMS,
                           np.random.default_rng(8), max_steps=max_steps)
        for name in ("rule", "always-on")
    }
    rule, on = results["rule"], results["always-on"]
    assert rule["success"].mean() > 0.95 > on["success"].mean()
    t_rule = censored_mean_time(rule, max_steps, PARAMS.control_interval)
    t_on = censored_mean_time(on, max_steps, PARAMS.control_interval)
    assert t_rule < 0.5 * t_on
