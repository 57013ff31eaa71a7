import json
import math
import subprocess
import sys

import numpy as np
import pytest

from colloidnav.common.baselines.mdp import MDPPolicy, MDPResult, solve_map
from colloidnav.common.baselines.policies import censored_mean_time, make_policy, run_episodes
from colloidnav.common.params import PhysicsParams
from colloidnav.common.sim.maps import ObstacleMap, save_map

from conftest import wall_map

PARAMS = PhysicsParams()
QUIET = PhysicsParams(trans_diffusivity=1e-9, rot_diffusivity=1e-9)
TC = PARAMS.control_interval


def _starts_at(x: float, y: float, thetas: np.ndarray) -> np.ndarray:
    return np.column_stack([np.full(thetas.size, x), np.full(thetas.size, y), thetas])


def test_quiet_corridor_takes_the_straight_line_time():
    corridor = ObstacleMap(np.zeros((1, 25), dtype=bool))
    result = solve_map(corridor, (20.0, 0.5), QUIET, bins=8)
    # from x = 0.5 heading +x: 2 a per step, inside R = 2 of x = 20 after ceil(17.5 / 2) steps
    assert result.values[0, 0, 0] == pytest.approx(9.0)
    assert math.isinf(result.values[0, 0, 4])  # heading away, and it can never turn
    out = run_episodes(MDPPolicy(result), corridor, _starts_at(0.5, 0.5, np.zeros(10)),
                       np.tile(result.target, (10, 1)), QUIET, np.random.default_rng(0))
    assert out["steps"].tolist() == [9] * 10


def test_corridor_values_match_the_continuous_simulator():
    corridor = ObstacleMap(np.zeros((1, 30), dtype=bool))
    result = solve_map(corridor, (29.0, 0.5), PARAMS, bins=16, resim_samples=256)
    n = 1000
    bins = np.random.default_rng(0).integers(0, 16, n)
    starts = _starts_at(1.5, 0.5, bins * (2 * np.pi / 16))
    out = run_episodes(MDPPolicy(result), corridor, starts, np.tile(result.target, (n, 1)),
                       PARAMS, np.random.default_rng(1), max_steps=2000)
    assert out["success"].all()
    predicted = float(np.mean(result.value_at(starts))) * TC
    simulated = float(np.mean(out["arrival_time"]))
    # the lattice restarts every step at cell and bin centres: measured ~10% optimistic here
    assert abs(predicted - simulated) < 0.2 * simulated


@pytest.fixture(scope="module")
def free_box() -> MDPResult:
    return solve_map(ObstacleMap.free_space(), (20.5, 20.5), PARAMS, bins=16, size=(41, 41))


def test_free_space_values_grow_with_distance(free_box: MDPResult):
    mean_v = free_box.values.mean(axis=2)
    for ray in (mean_v[20, 20:36], mean_v[20, 20:4:-1], mean_v[20:36, 20], mean_v[20:4:-1, 20]):
        assert ray[0] == 0.0
        assert np.all(np.diff(ray[2:]) > 0)  # beyond the target radius


def test_free_space_mdp_is_at_least_as_fast_as_the_rule(free_box: MDPResult):
    n, max_steps = 300, 1000
    rng = np.random.default_rng(3)
    angle = rng.uniform(0, 2 * np.pi, n)
    starts = np.column_stack([20.5 + 12 * np.cos(angle), 20.5 + 12 * np.sin(angle),
                              rng.uniform(0, 2 * np.pi, n)])
    goals = np.tile(free_box.target, (n, 1))
    times, errors = {}, {}
    for name, policy in [("mdp", MDPPolicy(free_box)), ("rule", make_policy("rule")),
                         ("always-on", make_policy("always-on")),
                         ("random", make_policy("random"))]:
        out = run_episodes(policy, ObstacleMap.free_space(), starts, goals, PARAMS,
                           np.random.default_rng(4), max_steps=max_steps)
        t = np.where(out["success"], out["arrival_time"], max_steps * TC)
        times[name] = censored_mean_time(out, max_steps, TC)
        errors[name] = float(np.std(t) / np.sqrt(n))
    assert times["mdp"] <= times["rule"] + 2 * math.hypot(errors["mdp"], errors["rule"]), times
    assert times["mdp"] < 0.5 * times["always-on"] and times["mdp"] < 0.5 * times["random"]


def _walled_map() -> ObstacleMap:
    return wall_map((20, 20), np.s_[0:15, 10])  # between start and target, open at the top


def test_cli_plans_around_a_wall_and_the_policy_reloads(tmp_path):
    map_file = tmp_path / "wall.txt"
    save_map(_walled_map(), map_file)
    out_file = tmp_path / "wall.npz"
    done = subprocess.run(
        [sys.executable, "-m", "colloidnav", "mdp", "--map", str(map_file), "--target",
         "15.5,5.5", "--out", str(out_file), "--bins", "8", "--quiet"],
        capture_output=True, text=True, check=True,
    )
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    assert summary["lattice"] == [20, 20] and summary["bins"] == 8
    result = MDPResult.load(out_file)
    assert result.policy.shape == (20, 20, 8) and result.policy.dtype == np.uint8
    assert np.isinf(result.values[0:15, 10]).all()  # obstacle cells
    assert np.allclose(result.values_tau, result.values * TC, equal_nan=True)

    policy = make_policy("mdp", path=str(out_file))
    n, max_steps = 100, 1500
    starts = _starts_at(4.5, 5.5, np.random.default_rng(5).uniform(0, 2 * np.pi, n))
    goals = np.tile(result.target, (n, 1))
    walled = _walled_map()
    mdp = run_episodes(policy, walled, starts, goals, PARAMS, np.random.default_rng(6),
                       max_steps=max_steps)
    rule = run_episodes(make_policy("rule"), walled, starts, goals, PARAMS,
                        np.random.default_rng(6), max_steps=max_steps)
    assert mdp["success"].mean() >= 0.95
    assert censored_mean_time(mdp, max_steps, TC) < censored_mean_time(rule, max_steps, TC)
    with pytest.raises(ValueError, match="planned for target"):
        policy({}, starts[:1], np.array([[1.0, 1.0]]))


def test_cli_reports_an_unreachable_target(tmp_path):
    map_file = tmp_path / "wall.txt"
    save_map(_walled_map(), map_file)
    done = subprocess.run(
        [sys.executable, "-m", "colloidnav", "mdp", "--map", str(map_file), "--target",
         "500,500", "--out", str(tmp_path / "x.npz"), "--quiet"],
        capture_output=True, text=True,
    )
    assert done.returncode == 2 and "no free cell" in done.stderr
