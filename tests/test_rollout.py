"""One observation and stepping path: the environments, run_episodes and the report all go
through common.sim.rollout, so what an agent sees in training is what it sees when scored."""

import numpy as np
import pytest

from colloidnav.common.baselines.policies import AlwaysOnPolicy, observe, run_episodes
from colloidnav.common.params import PROXY_RADIUS, PhysicsParams
from colloidnav.common.sim.envs import ColloidNavEnv, ColloidNavVectorEnv
from colloidnav.common.sim.mapgen import get_map
from colloidnav.common.sim.rollout import advance, goal_offset
from colloidnav.common.sim.rollout import observe as rollout_observe


class _Seeing:
    """Always ON, and keeps what it was shown."""

    needs_image = True
    sensor_width = 30

    def __init__(self) -> None:
        self.seen: list[dict[str, np.ndarray]] = []

    def __call__(self, observation, pose, goal) -> np.ndarray:
        self.seen.append({k: v.copy() for k, v in observation.items()})
        return np.ones(len(pose), dtype=np.int64)


def test_the_vector_env_shows_each_particle_what_rollout_observe_gives() -> None:
    env = ColloidNavVectorEnv(12, ["FreeSpace", "TrainA", "Moon"], proxy="straight")
    obs, _ = env.reset(seed=4)
    for _ in range(3):
        obs, *_ = env.step(np.ones(12, dtype=np.int64))
    for i in range(12):
        one = rollout_observe(env.maps[env.map_index[i]], env.pose[i : i + 1],
                              env.goal[i : i + 1], env.sensor_width)
        np.testing.assert_array_equal(obs["image"][i], one["image"][0])
        np.testing.assert_array_equal(obs["goal_offset"][i], one["goal_offset"][0])


@pytest.mark.parametrize("proxy", ["straight", "seen"])
def test_run_episodes_steps_and_observes_as_the_vector_env(proxy: str) -> None:
    moon = get_map("Moon")
    env = ColloidNavVectorEnv(6, moon, max_episode_steps=1000, proxy=proxy)
    starts = np.column_stack([moon.sample_free(np.random.default_rng(1), 6), np.arange(6.0)])
    goals = starts[:, :2] + 500.0  # off the map: never reached
    env.reset(seed=0, options={"start": starts, "goal": goals})
    env._rng = np.random.default_rng(7)  # the generator run_episodes is given
    images, offsets = [], []
    for _ in range(20):
        obs, *_ = env.step(np.ones(6, dtype=np.int64))
        images.append(obs["image"])
        offsets.append(obs["goal_offset"])
    policy = _Seeing()
    policy.proxy = proxy
    out = run_episodes(policy, moon, starts, goals, PhysicsParams(), np.random.default_rng(7),
                       max_steps=21, record=True)
    np.testing.assert_array_equal(out["trajectories"][20], env.pose)
    for t in range(20):  # the policy's observation at step t + 1 is the env's after step t
        np.testing.assert_array_equal(policy.seen[t + 1]["image"], images[t])
        np.testing.assert_array_equal(policy.seen[t + 1]["goal_offset"], offsets[t])


def test_the_single_env_matches_the_shared_step() -> None:
    env = ColloidNavEnv("Reentrant", proxy="straight")
    obs, info = env.reset(seed=2)
    pose = np.array([[*info["position"], info["orientation"]]])
    goal = info["goal"][None]
    rng = np.random.default_rng(5)
    env.np_random = np.random.default_rng(5)
    for _ in range(10):
        obs, *_, info = env.step(1)
        pose, _ = advance(env.map, pose, np.ones(1, dtype=np.int64), env.params, rng)
    np.testing.assert_array_equal(info["position"], pose[0, :2])
    np.testing.assert_array_equal(obs["goal_offset"], goal_offset(pose, goal)[0])


def test_goal_offsets_are_clipped_to_the_proxy_radius_and_reference_policies_get_no_image():
    pose = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, np.pi / 2]])
    goal = np.array([[100.0, 0.0], [3.0, 0.0]])
    np.testing.assert_allclose(goal_offset(pose, goal), [[PROXY_RADIUS, 0.0], [0.0, -3.0]],
                               atol=1e-5)
    obs = observe(AlwaysOnPolicy(), get_map("FreeSpace"), pose, goal)
    assert set(obs) == {"goal_offset"}
    assert set(observe(_Seeing(), get_map("FreeSpace"), pose, goal)) == {"goal_offset", "image"}
    before = pose.copy()
    advance(get_map("FreeSpace"), pose, np.ones(2, dtype=np.int64), PhysicsParams(),
            np.random.default_rng(0))
    np.testing.assert_array_equal(pose, before)  # advance returns new poses
