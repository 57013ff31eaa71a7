import numpy as np

from services.actor.nstep import NStepAccumulator


def step(t, reward=0.0, terminated=False, truncated=False):
    """One step of a single particle; `image` and `next_image` carry the time index."""
    return {
        "image": np.array([t]),
        "next_image": np.array([t + 1]),
        "pose": np.array([[t, 0.0, 0.0]]),
        "next_pose": np.array([[t + 1, 0.0, 0.0]]),
        "reward": np.array([reward], dtype=np.float32),
        "terminated": np.array([terminated]),
        "truncated": np.array([truncated]),
        "n_steps": np.array([1], dtype=np.uint8),
        "goal_distance": np.array([100.0 - t], dtype=np.float32),
        "next_goal_distance": np.array([99.0 - t], dtype=np.float32),
    }


def test_full_windows_span_n_steps_and_discount_rewards():
    acc = NStepAccumulator(3, 0.5, 1)
    assert acc.add(step(0)) is None and acc.add(step(1)) is None
    out = acc.add(step(2, reward=1.0))
    assert out["image"][0] == 0 and out["next_image"][0] == 3 and out["n_steps"][0] == 3
    assert out["reward"][0] == 0.25  # gamma^2 * r_2
    # the shaping distances span the window too: from s_0 to s_3
    assert out["goal_distance"][0] == 100.0 and out["next_goal_distance"][0] == 97.0


def test_episode_end_flushes_shorter_windows_to_the_final_state():
    acc = NStepAccumulator(3, 0.5, 1)
    acc.add(step(0))
    acc.add(step(1))
    out = acc.add(step(2, reward=1.0, terminated=True))
    np.testing.assert_array_equal(out["image"], [0, 1, 2])
    np.testing.assert_array_equal(out["next_image"], [3, 3, 3])
    np.testing.assert_array_equal(out["n_steps"], [3, 2, 1])
    np.testing.assert_allclose(out["reward"], [0.25, 0.5, 1.0])
    assert out["terminated"].all()
    assert acc.add(step(10)) is None  # the next episode starts with an empty window
