import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from colloidnav import ENV_IDS as ALL_ENV_IDS
from colloidnav.common.params import SENSOR_WIDTH, TARGET_RADIUS
from colloidnav.common.sim.envs import ColloidNavEnv, ColloidNavVectorEnv, compute_reward
from colloidnav.common.sim.maps import ObstacleMap, save_map

ENV_IDS = [env_id for env_id in ALL_ENV_IDS if env_id != "ColloidNav/Custom-v0"]


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_gymnasium_env_checker_passes(env_id):
    env = gym.make(env_id).unwrapped
    check_env(env, skip_render_check=True)
    assert hasattr(env.map, "blocked")


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_stable_baselines3_env_checker_passes(env_id):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    sb3_check_env(gym.make(env_id, channel_first=True).unwrapped, warn=False)


def test_custom_env_loads_map_file(tmp_path):
    grid = np.zeros((40, 40), dtype=bool)
    grid[10:30, 20] = True
    path = tmp_path / "wall.txt"
    save_map(ObstacleMap(grid, name="wall"), path)
    env = gym.make("ColloidNav/Custom-v0", map_path=str(path))
    check_env(env.unwrapped, skip_render_check=True)
    assert env.unwrapped.map.grid[15, 20]
    with pytest.raises(ValueError, match="map_path"):
        gym.make("ColloidNav/Custom-v0")


def test_observation_shapes_and_info_keys():
    env = ColloidNavEnv("TrainA")
    obs, info = env.reset(seed=3)
    assert obs["image"].shape == (SENSOR_WIDTH, SENSOR_WIDTH) and obs["image"].dtype == np.uint8
    assert obs["goal_offset"].shape == (2,) and obs["goal_offset"].dtype == np.float32
    for key in ("position", "orientation", "goal", "collided", "distance"):
        assert key in info
    assert not env.map.blocked(info["position"][None])[0]
    assert 20.0 <= info["distance"] <= 40.0


def test_reset_options_set_task_exactly_and_reward_on_arrival():
    env = ColloidNavEnv("FreeSpace")
    obs, info = env.reset(seed=0, options={"start": (10.0, 10.0, 0.0), "goal": (13.0, 10.0)})
    np.testing.assert_allclose(info["position"], [10.0, 10.0])
    np.testing.assert_allclose(obs["goal_offset"], [3.0, 0.0], atol=1e-6)
    # Driving ON towards a goal 3 a ahead reaches it (vmax * tc = 2 a per step) quickly.
    for _ in range(50):
        obs, reward, terminated, _truncated, info = env.step(1)
        if terminated:
            break
    assert terminated and reward == 1.0 and info["distance"] < TARGET_RADIUS
    assert compute_reward(info["position"][None], info["goal"][None], None)[0] == 1


def test_time_limit_truncates():
    env = ColloidNavEnv("FreeSpace", max_episode_steps=5)
    env.reset(seed=1, options={"start": (0.0, 0.0, 0.0), "goal": (500.0, 0.0)})
    flags = [env.step(0)[3] for _ in range(5)]
    assert flags == [False] * 4 + [True]


def test_same_seed_same_trajectory():
    def rollout(seed):
        env = ColloidNavEnv("TrainB")
        env.reset(seed=seed)
        return np.array([env.step(i % 2)[4]["position"] for i in range(30)])

    np.testing.assert_array_equal(rollout(5), rollout(5))
    assert not np.array_equal(rollout(5), rollout(6))


def test_start_inside_obstacle_is_rejected():
    env = ColloidNavEnv("TrainA")
    row, col = np.argwhere(env.map.grid)[0]
    with pytest.raises(ValueError, match="obstacle"):
        env.reset(options={"start": (col + 0.5, row + 0.5, 0.0), "goal": (1.0, 1.0)})


def test_vector_env_autoresets_and_reports_final_observation():
    env = ColloidNavVectorEnv(16, ["FreeSpace", "TrainA"], max_episode_steps=20)
    obs, _ = env.reset(seed=0)
    assert obs["image"].shape == (16, SENSOR_WIDTH, SENSOR_WIDTH)
    first_ids = env.episode_ids.copy()
    ended = np.zeros(16, dtype=bool)
    for _ in range(20):
        obs, reward, terminated, truncated, info = env.step(np.ones(16, dtype=np.int64))
        done = terminated | truncated
        if done.any():
            assert info["_final_obs"][done].all()
            assert info["final_obs"]["image"].shape == obs["image"].shape
            # The final state is the one reached; the new episode starts elsewhere.
            np.testing.assert_array_equal(reward[terminated], 1.0)
        ended |= done
    assert ended.all()  # every particle hit the 20-step limit or its goal
    assert (env.episode_ids != first_ids).all()
    assert (env.steps < 20).all()


def test_vector_env_rejects_bad_actions():
    env = ColloidNavVectorEnv(4)
    env.reset(seed=0)
    with pytest.raises(ValueError):
        env.step(np.array([0, 1, 2, 0]))


def test_make_vec_uses_native_vector_env():
    env = gym.make_vec("ColloidNav/Moon-v0", num_envs=8, vectorization_mode="vector_entry_point")
    assert isinstance(env.unwrapped if hasattr(env, "unwrapped") else env, ColloidNavVectorEnv)
    obs, _ = env.reset(seed=2)
    assert obs["goal_offset"].shape == (8, 2)


def test_the_evaluators_tasks_of_seed_5_are_those_the_results_were_measured_on():
    """Every plateau result in docs/experiments.md scores the same 300 tasks per map: a
    change to the task sampler's random stream would make new results incomparable."""
    from colloidnav.common.sim.envs import resolve_map
    from colloidnav.common.sim.tasks import sample_tasks

    starts, goals = sample_tasks(resolve_map("Rectangles"), 300, np.random.default_rng(5),
                                 (20.0, 40.0))
    np.testing.assert_allclose(starts[[0, 299]], [[8.045773, 77.300207, 5.057983],
                                                  [59.774198, 47.114352, 1.236624]], atol=1e-6)
    np.testing.assert_allclose(goals[[0, 299]], [[30.55863, 64.707441], [28.110085, 41.238098]],
                               atol=1e-6)


def test_an_unknown_reset_option_is_refused_naming_the_known_ones():
    env = ColloidNavEnv("Rectangles")
    with pytest.raises(ValueError, match=r"unknown reset option 'target'.*goal"):
        env.reset(seed=0, options={"target": (1, 2)})
    vec = ColloidNavVectorEnv(2, ["Rectangles"])
    with pytest.raises(ValueError, match=r"unknown reset option 'target'.*map_index"):
        vec.reset(seed=0, options={"target": (1, 2)})
    env.reset(seed=0, options={"goal": (60.0, 60.0)})  # the known ones still work
