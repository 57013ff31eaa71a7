"""Double-DQN learner: the TD target by hand, weights, determinism, checkpoints."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from colloidnav.common.agent.network import q_values
from colloidnav.common.agent.policy import load_policy
from colloidnav.common.config import LearnerConfig
from colloidnav.common.learning.dqn import DoubleDQN, resolve_device
from colloidnav.common.params import SENSOR_WIDTH
from colloidnav.common.wire.protocol import NO_LABEL
from colloidnav.services.learner.checkpoint import (
    latest_checkpoint,
    list_checkpoints,
    load_checkpoint,
    save_checkpoint,
)

from conftest import make_batch

torch.set_num_threads(1)
W = SENSOR_WIDTH


def fp32_learner(network: str = "paper", **changes: object) -> DoubleDQN:
    """Double DQN alone (no margin loss, hard target copies, acting on the online net)."""
    plain = dict(bf16=False, margin_weight=0.0, target_tau=0.0, acting_tau=0.0, lr=2.5e-4)
    return DoubleDQN(config=LearnerConfig(network=network, **{**plain, **changes}))


def set_constant_q(net: torch.nn.Module, q_off: float, q_on: float) -> None:
    """Make a network output the same (Q(OFF), Q(ON)) for every observation."""
    last = net.head[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor([q_off, q_on]))


def test_double_dqn_target_online_picks_target_evaluates() -> None:
    learner = fp32_learner(gamma=0.9)
    set_constant_q(learner.online, 0.0, 1.0)  # online prefers ON
    set_constant_q(learner.target_net, 5.0, 2.0)  # target would prefer OFF (plain DQN: 5)
    batch = make_batch(16)
    out = learner.update(batch)

    bootstrap = 0.9**batch.n_steps * (1.0 - batch.terminated) * 2.0  # Q_target(s', ON)
    td_target = batch.reward + bootstrap
    q_taken = batch.action.astype(np.float64)  # Q_online(s, a) = [0, 1][a]
    np.testing.assert_allclose(out["td_errors"], np.abs(q_taken - td_target), rtol=1e-5)
    expected_loss = np.mean(batch.weights * (q_taken - td_target) ** 2)
    assert out["loss"] == pytest.approx(expected_loss, rel=1e-5)
    assert out["mean_q"] == pytest.approx(q_taken.mean(), rel=1e-5)


def test_the_default_learner_is_the_one_training_runs() -> None:
    from colloidnav.common.config import Config
    from colloidnav.common.learning import build_learner
    from colloidnav.common.learning.losses import LargeMarginLoss
    from colloidnav.common.learning.targets import DoubleDQNTarget

    default, trained = DoubleDQN(), build_learner(Config())
    assert default.config == trained.config == Config().learner
    assert default.sensor_width == trained.sensor_width == Config().env.sensor_width
    for learner in (default, trained):
        assert type(learner.td_target) is DoubleDQNTarget
        assert type(learner.margin_loss) is LargeMarginLoss
        assert learner.acting is not learner.online  # acting_tau = 0.001
    for a, b in zip(default.online.state_dict().values(), trained.online.state_dict().values(),
                    strict=True):
        assert torch.equal(a, b)


def test_the_default_update_is_double_dqn_plus_the_large_margin_loss() -> None:
    """A golden check of the training update, written out in numpy from the networks' Q."""
    learner = DoubleDQN()
    cfg = learner.config
    batch = make_batch(64, seed=11)
    rng = np.random.default_rng(12)
    batch.terminated = (rng.random(64) < 0.3).astype(np.float32)
    teacher = np.where(rng.random(64) < 0.5, rng.integers(0, 2, 64), NO_LABEL)
    q_now = q_values(learner.online, batch.image, batch.goal_offset)
    q_next_online = q_values(learner.online, batch.next_image, batch.next_goal_offset)
    q_next = q_values(learner.target_net, batch.next_image, batch.next_goal_offset)
    out = learner.update({**vars(batch), "teacher_action": teacher})

    rows = np.arange(64)
    y = batch.reward + cfg.gamma**batch.n_steps * (1 - batch.terminated) * q_next[
        rows, q_next_online.argmax(1)]
    q = q_now[rows, batch.action]
    labelled = teacher != NO_LABEL
    a_t = np.where(labelled, teacher, 0)
    margins = np.where(np.arange(2)[None] == a_t[:, None], 0.0, cfg.margin)
    j_e = np.where(labelled, (q_now + margins).max(1) - q_now[rows, a_t], 0.0)
    margin_loss = (batch.weights * j_e).sum() / labelled.sum()
    loss = np.mean(batch.weights * (q - y) ** 2) + cfg.margin_weight * margin_loss
    np.testing.assert_allclose(out["td_errors"], np.abs(q - y) + j_e, rtol=1e-4, atol=1e-6)
    assert out["loss"] == pytest.approx(loss, rel=1e-4)
    assert out["margin_loss"] == pytest.approx(margin_loss, rel=1e-4)
    assert out["labelled"] == labelled.sum()
    assert out["teacher_agreement"] == pytest.approx(
        np.mean(q_now.argmax(1)[labelled] == teacher[labelled]))


def test_terminal_transitions_do_not_bootstrap_but_truncated_ones_do() -> None:
    learner = fp32_learner()
    set_constant_q(learner.online, 0.0, 0.0)
    set_constant_q(learner.target_net, 3.0, 3.0)
    batch = make_batch(4)
    batch.terminated[:] = [1, 0, 1, 0]
    batch.n_steps[:] = 1
    out = learner.update(batch)
    expected = np.abs(batch.reward + 0.99 * 3.0 * np.array([0, 1, 0, 1]))
    np.testing.assert_allclose(out["td_errors"], expected, rtol=1e-5)


def test_importance_weights_scale_the_loss() -> None:
    batch = make_batch(16)
    base = fp32_learner().update(batch)["loss"]
    batch.weights = batch.weights * 3.0
    assert fp32_learner().update(batch)["loss"] == pytest.approx(3 * base, rel=1e-5)
    batch.weights[:] = 0.0
    assert fp32_learner().update(batch)["loss"] == 0.0


def test_batch_may_be_a_dict_without_optional_fields() -> None:
    batch = make_batch(8)
    as_dict = {k: v for k, v in vars(batch).items() if k not in ("ids", "n_steps", "weights")}
    batch.n_steps[:] = 1
    batch.weights[:] = 1.0
    assert fp32_learner().update(as_dict)["loss"] == fp32_learner().update(batch)["loss"]


@pytest.mark.parametrize("network", ["paper", "strided"])
def test_same_seed_and_batches_give_bit_identical_losses(network: str) -> None:
    runs = []
    for _ in range(2):
        learner = fp32_learner(network, seed=7)
        runs.append([learner.update(make_batch(16, seed=s))["loss"] for s in range(3)])
    assert runs[0] == runs[1]
    other_seed = fp32_learner(network, seed=8).update(make_batch(16, seed=0))["loss"]
    assert other_seed != runs[0][0]


def test_hard_target_update_every_n_updates() -> None:
    learner = fp32_learner("strided", target_update_period=3)
    image, goal = make_batch(4).image, make_batch(4).goal_offset
    initial = q_values(learner.target_net, image, goal)
    for _ in range(2):
        learner.update(make_batch(16))
    np.testing.assert_array_equal(q_values(learner.target_net, image, goal), initial)
    learner.update(make_batch(16))
    np.testing.assert_array_equal(
        q_values(learner.target_net, image, goal), q_values(learner.online, image, goal)
    )


def test_polyak_target_moves_part_of_the_way() -> None:
    learner = fp32_learner("strided", target_tau=0.5)
    before = learner.target_net.head[-1].bias.clone()
    learner.update(make_batch(16))
    after, online = learner.target_net.head[-1].bias, learner.online.head[-1].bias
    torch.testing.assert_close(after, 0.5 * before + 0.5 * online)


def test_acting_weights_are_a_moving_average_of_the_online_net(tmp_path) -> None:
    learner = fp32_learner("strided", acting_tau=0.25)
    before = learner.acting.head[-1].bias.clone()
    learner.update(make_batch(16))
    after, online = learner.acting.head[-1].bias, learner.online.head[-1].bias
    torch.testing.assert_close(after, 0.75 * before + 0.25 * online)
    assert not torch.equal(after, online)
    # A checkpoint keeps the average, and the policy loaded from it acts on the average.
    path = save_checkpoint(tmp_path, learner=learner, counters={}, config={})
    resumed = fp32_learner("strided", acting_tau=0.25, seed=7)
    load_checkpoint(path, learner=resumed)
    torch.testing.assert_close(resumed.acting.head[-1].bias, after)
    batch = make_batch(8, seed=3)
    policy = load_policy(path)
    policy.net.bf16 = False  # as the fp32 learner's nets
    np.testing.assert_allclose(
        policy.q({"image": batch.image, "goal_offset": batch.goal_offset}),
        q_values(learner.acting, batch.image, batch.goal_offset), rtol=1e-5, atol=1e-6,
    )


def test_without_acting_tau_the_online_net_is_published() -> None:
    learner = fp32_learner("strided", acting_tau=0.0)
    assert learner.acting is learner.online


@pytest.mark.parametrize("bf16", [False, True])
def test_fast_network_learns_a_target_dependent_bandit(bf16: bool) -> None:
    """Reward 1 for ON when the goal is ahead, for OFF when behind: Q must use the goal."""
    learner = fp32_learner("strided", bf16=bf16, lr=1e-3)
    rng = np.random.default_rng(0)
    losses = []
    for step in range(250):
        batch = make_batch(64, seed=step)
        ahead = batch.goal_offset[:, 0] > 0
        batch.reward = (batch.action == ahead).astype(np.float32)
        batch.terminated[:] = 1.0
        batch.weights[:] = 1.0
        losses.append(learner.update(batch)["loss"])
    assert np.isfinite(losses).all()
    assert np.mean(losses[-20:]) < 0.5 * np.mean(losses[:20])
    test = make_batch(200, seed=rng.integers(10**6) + 1000)
    q = q_values(learner.online, test.image, test.goal_offset)
    accuracy = np.mean(q.argmax(axis=1) == (test.goal_offset[:, 0] > 0))
    assert accuracy > 0.9


def test_checkpoint_round_trip_resumes_exactly(tmp_path) -> None:
    config = dict(target_update_period=4, seed=3)
    uninterrupted = fp32_learner(**config)
    for s in range(3):
        uninterrupted.update(make_batch(16, seed=s))
    path = save_checkpoint(
        tmp_path, learner=uninterrupted, counters={"weights_version": 5, "env_steps": 1234},
        config={"learner": {"lr": 2.5e-4}},
    )

    resumed = fp32_learner(target_update_period=4, seed=99)  # different init, then loaded
    ckpt = load_checkpoint(path, learner=resumed)
    assert ckpt.counters == {"updates": 3, "weights_version": 5, "env_steps": 1234}
    assert ckpt.config == {"learner": {"lr": 2.5e-4}}
    assert resumed.updates == 3
    batch = make_batch(8, seed=50)
    for net in ("online", "target_net"):
        np.testing.assert_array_equal(
            q_values(getattr(resumed, net), batch.image, batch.goal_offset),
            q_values(getattr(uninterrupted, net), batch.image, batch.goal_offset),
        )
    # Updates 4 (target copy) and 5 match loss for loss: optimiser moments and counters too.
    for s in (10, 11):
        batch = make_batch(16, seed=s)
        assert resumed.update(batch)["loss"] == uninterrupted.update(batch)["loss"]


def test_checkpoints_keep_the_newest_k_and_leave_no_temp_files(tmp_path) -> None:
    learner = fp32_learner("strided")
    assert latest_checkpoint(tmp_path) is None
    for s in range(5):
        learner.update(make_batch(8, seed=s))
        save_checkpoint(tmp_path, learner=learner, keep=3)
    names = [p.name for p in list_checkpoints(tmp_path)]
    assert names == ["ckpt-0000000003.pt", "ckpt-0000000004.pt", "ckpt-0000000005.pt"]
    assert latest_checkpoint(tmp_path).name == "ckpt-0000000005.pt"
    assert sorted(p.name for p in tmp_path.iterdir()) == names


def test_loading_a_checkpoint_of_another_network_fails(tmp_path) -> None:
    path = save_checkpoint(tmp_path, learner=fp32_learner("strided"))
    with pytest.raises(ValueError, match="network"):
        load_checkpoint(path, learner=fp32_learner("paper"))


def test_cuda_requested_but_unavailable_is_a_clear_error() -> None:
    if torch.cuda.is_available():
        assert resolve_device("cuda").type == "cuda"
    else:
        with pytest.raises(RuntimeError, match="CUDA is not available"):
            resolve_device("cuda")
    assert resolve_device("cpu").type == "cpu"


def test_bad_config_values_are_rejected() -> None:
    for bad in (dict(network="fast-ray-hl"), dict(target_tau=1.5), dict(acting_tau=-1),
                dict(target_update_period=0), dict(margin=-1.0)):
        with pytest.raises(ValueError):
            DoubleDQN(config=LearnerConfig(**bad))
    with pytest.raises(TypeError):
        DoubleDQN(LearnerConfig())  # keyword-only
