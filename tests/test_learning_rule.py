"""The learning rule (`colloidnav.common.learning`) on hand-made arrays, without a socket:
the n-step return and hindsight goals the replay builds, then one update of the learner."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import torch

from colloidnav.common.agent.network import q_values
from colloidnav.common.config import Config
from colloidnav.common.learning import build_learner
from colloidnav.common.learning.returns import hindsight_goals, n_step_return
from colloidnav.common.wire.protocol import NO_LABEL
from colloidnav.services.replay.hindsight import EpisodeIndex

GAMMA = 0.99


def one_episode() -> tuple[dict[str, np.ndarray], EpisodeIndex]:
    """Four steps of 3 a along +x from (0, 0) towards a goal at (9, 0), reached on the
    third (the target radius is 2 a)."""
    n = 4
    x = 3.0 * np.arange(n + 1)
    rows = {
        "episode_id": np.full(n, 7, dtype=np.uint64),
        "step": np.arange(n, dtype=np.uint32),
        "next_pose": np.c_[x[1:], np.zeros(n), np.zeros(n)],
        "reward": np.array([0, 0, 1, 0], dtype=np.float32),
        "terminated": np.array([0, 0, 1, 0], dtype=bool),
    }
    episodes = EpisodeIndex(n)
    episodes.add(rows["episode_id"], np.arange(n))
    return rows, episodes


def test_the_n_step_return_follows_the_episode_to_its_goal() -> None:
    rows, episodes = one_episode()
    slots, goal = np.array([0, 1, 3]), np.tile([9.0, 0.0], (3, 1))
    ret = n_step_return(rows, episodes, slots, goal, np.zeros(3, bool), n_step=3, gamma=GAMMA)
    # slot 0 reaches the goal at its third step: R = gamma^2, no bootstrap, s_n = slot 2's
    assert ret.last.tolist() == [2, 2, 3] and ret.n_steps.tolist() == [3, 2, 1]
    np.testing.assert_allclose(ret.reward, [GAMMA**2, GAMMA, 0.0], rtol=1e-6)
    assert ret.terminated.tolist() == [True, True, False]  # slot 3: its episode ends unreached


def test_a_hindsight_goal_is_a_later_position_and_its_return_is_recomputed() -> None:
    rows, episodes = one_episode()
    slots, goal = np.array([0]), np.array([[50.0, 50.0]])
    relabelled = hindsight_goals(rows, episodes, slots, goal, 1e9, np.random.default_rng(0))
    assert relabelled.tolist() == [True]
    assert goal[0].tolist() in rows["next_pose"][:, :2].tolist()  # one the episode reached
    ret = n_step_return(rows, episodes, slots, goal, relabelled, n_step=3, gamma=GAMMA)
    k = int(goal[0, 0]) // 3  # reached at step k
    assert ret.terminated[0] == (k <= 3) and ret.n_steps[0] == min(k, 3)
    np.testing.assert_allclose(ret.reward[0], GAMMA ** (k - 1) if k <= 3 else 0.0, rtol=1e-6)


def test_one_full_update_from_hand_made_arrays_is_the_rule_written_out() -> None:
    rows, episodes = one_episode()
    slots, goal = np.array([0, 1, 3]), np.tile([9.0, 0.0], (3, 1))
    ret = n_step_return(rows, episodes, slots, goal, np.zeros(3, bool), n_step=3, gamma=GAMMA)
    rng = np.random.default_rng(1)
    image = (rng.random((3, 30, 30)) < 0.2).astype(np.uint8)
    next_image = (rng.random((3, 30, 30)) < 0.2).astype(np.uint8)
    goal_offset = rng.uniform(-20, 20, (3, 2)).astype(np.float32)
    next_goal_offset = rng.uniform(-20, 20, (3, 2)).astype(np.float32)
    batch = {
        "image": image, "goal_offset": goal_offset, "action": np.array([1, 0, 1]),
        "reward": ret.reward, "next_image": next_image, "next_goal_offset": next_goal_offset,
        "terminated": ret.terminated.astype(np.float32), "n_steps": ret.n_steps,
        "weights": np.array([1.0, 0.5, 0.25], dtype=np.float32),
        "teacher_action": np.array([1, NO_LABEL, 0]),
    }
    config = Config()
    learner = build_learner(config)
    online, target = learner.online, learner.target_net
    q_s = q_values(online, image, goal_offset)  # before the step
    best_next = q_values(online, next_image, next_goal_offset).argmax(1)
    q_next = q_values(target, next_image, next_goal_offset)[np.arange(3), best_next]
    y = ret.reward + GAMMA ** ret.n_steps * (1 - ret.terminated) * q_next
    q_taken = q_s[np.arange(3), batch["action"]]
    # the large-margin loss on the labelled rows: max_a [Q(s, a) + m 1(a != a_E)] - Q(s, a_E)
    m = config.learner.margin
    j_e = np.array([max(q_s[i, a] + m * (a != expert) for a in (0, 1)) - q_s[i, expert]
                    for i, expert in ((0, 1), (2, 0))])
    weights = batch["weights"]
    loss = np.mean(weights * (q_taken - y) ** 2) + (weights[[0, 2]] * j_e).sum() / 2
    before = [p.detach().clone() for p in online.parameters()]
    out = learner.update(batch)
    assert abs(out["loss"] - loss) < 1e-5
    priorities = np.abs(q_taken - y) + np.array([j_e[0], 0.0, j_e[1]])
    np.testing.assert_allclose(out["td_errors"], priorities, rtol=1e-4, atol=1e-6)
    assert out["labelled"] == 2
    assert any(not torch.equal(a, b) for a, b in zip(before, online.parameters(), strict=True))


def test_the_learning_package_imports_neither_zmq_nor_the_services() -> None:
    code = ("import sys; import colloidnav.common.learning.dqn, colloidnav.common.learning.returns;"
            " print(sorted(m for m in sys.modules if m == 'zmq' or m.startswith('zmq.')"
            " or m.startswith('colloidnav.services')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
