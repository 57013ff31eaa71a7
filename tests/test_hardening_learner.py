"""The learner's guards against batches out of range, runaway priorities and lost weights.

- a batch whose action, teacher action or step count is out of range is skipped and counted
  (reason "range") instead of failing inside the update;
- the priorities sent back are finite and within [MIN_PRIORITY, MAX_PRIORITY];
- weights gone non-finite roll back to the copy kept of the last published state, with or
  without a checkpoint folder (the newer of it and the newest good checkpoint);
- a checkpoint whose optimiser state holds NaN or inf is set aside like a damaged one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from prometheus_client import CollectorRegistry

from colloidnav.common.cliutil import free_port
from colloidnav.common.config import Config, LearnerConfig
from colloidnav.common.learning.dqn import DoubleDQN
from colloidnav.common.wire import messages
from colloidnav.common.wire.protocol import NO_LABEL
from colloidnav.services.learner import checkpoint as ckpt_mod
from colloidnav.services.learner.checkpoint import (
    CheckpointError,
    list_checkpoints,
    load_checkpoint,
    save_checkpoint,
)
from colloidnav.services.learner.main import Learner, LearnerMetrics

from conftest import make_batch

torch.set_num_threads(1)


def fp32(**changes) -> DoubleDQN:
    return DoubleDQN(config=LearnerConfig(network="strided", bf16=False, **changes))


def online_state(dqn: DoubleDQN) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in dqn.online.state_dict().items()}


def assert_same(before: dict[str, torch.Tensor], dqn: DoubleDQN) -> None:
    for name, value in dqn.online.state_dict().items():
        assert torch.equal(before[name], value), name


def poison(dqn: DoubleDQN) -> None:
    with torch.no_grad():
        next(dqn.online.parameters()).view(-1)[0] = float("nan")


# ---------------------------------------------------------------- range checks


@pytest.mark.parametrize(("field", "value"), [
    ("action", 2), ("action", 255), ("action", -1),
    ("teacher_action", 3), ("teacher_action", -1),
    ("n_steps", 0), ("n_steps", 4),  # the default replay.n_step is 3
])
def test_a_batch_out_of_range_is_skipped_and_changes_nothing(field, value) -> None:
    dqn = fp32()
    dqn.update(make_batch(seed=1))
    before, updates = online_state(dqn), dqn.updates
    batch = make_batch(seed=2)
    batch.teacher_action = np.full(len(batch), NO_LABEL, np.int64)
    getattr(batch, field)[5] = value
    out = dqn.update(batch)
    assert out["skipped"] == "range" and "td_errors" not in out
    assert dqn.updates == updates
    assert_same(before, dqn)  # BatchNorm statistics included
    assert "skipped" not in dqn.update(make_batch(seed=3))


def test_values_at_the_ends_of_the_ranges_pass() -> None:
    dqn = fp32()
    batch = make_batch(seed=4)
    batch.action[:2] = [0, 1]
    batch.teacher_action = np.array([0, 1] + [NO_LABEL] * (len(batch) - 2), np.int64)
    batch.n_steps[:2] = [1, dqn.max_n_steps]
    assert "skipped" not in dqn.update(batch)
    assert DoubleDQN(config=LearnerConfig(network="strided"), max_n_steps=5).max_n_steps == 5


def test_the_learner_takes_its_step_cap_from_the_replay_config() -> None:
    learner = _learner(None, replay_n_step=5)
    learner.close()
    assert learner.dqn.max_n_steps == 5


# ---------------------------------------------------------------- the service


REGISTRIES: dict[int, CollectorRegistry] = {}


def _learner(checkpoint_dir: Path | None, replay_n_step: int | None = None,
             **learner_changes) -> Learner:
    config = Config()
    config.learner.network = "strided"
    config.learner.bf16 = False
    if replay_n_step is not None:
        config.replay.n_step = replay_n_step
    for key, value in learner_changes.items():
        setattr(config.learner, key, value)
    registry = CollectorRegistry()
    learner = Learner(config=config, replay=f"tcp://127.0.0.1:{free_port()}",
                      bind=f"tcp://127.0.0.1:{free_port()}", metrics=LearnerMetrics(registry),
                      checkpoint_dir=checkpoint_dir)
    REGISTRIES[id(learner)] = registry
    return learner


def _value(learner: Learner, name: str, labels: dict) -> float:
    return REGISTRIES[id(learner)].get_sample_value(name, labels) or 0.0


def test_the_learner_counts_a_batch_out_of_range_and_sends_no_priorities() -> None:
    learner = _learner(None)
    sent: list = []
    learner.sampler.update_priorities = lambda ids, prios: sent.append(prios)
    try:
        batch = make_batch()
        batch.action[0] = 7  # would index past the two Q-values
        learner.learn(batch)
        learner.learn(make_batch(seed=1))
    finally:
        learner.close()
    skipped = "colloidnav_learner_skipped_updates_total"
    assert _value(learner, skipped, {"reason": "range"}) == 1
    assert _value(learner, skipped, {"reason": "batch"}) == 0
    assert learner.dqn.updates == 1 and len(sent) == 1


def test_the_priorities_sent_back_are_finite_and_bounded() -> None:
    learner = _learner(None)
    sent: list = []
    learner.sampler.update_priorities = lambda ids, prios: sent.append(np.asarray(prios))
    update = learner.dqn.update

    def runaway(batch):
        out = update(batch)
        out["td_errors"][:4] = [np.nan, np.inf, 1e9, 0.0]
        return out

    learner.dqn.update = runaway  # type: ignore[method-assign]
    try:
        learner.learn(make_batch())
    finally:
        learner.close()
    (prios,) = sent
    assert np.isfinite(prios).all()
    assert prios.min() >= messages.MIN_PRIORITY and prios.max() <= messages.MAX_PRIORITY
    assert prios[2] == messages.MAX_PRIORITY and prios[3] == messages.MIN_PRIORITY


def test_a_run_without_checkpoints_rolls_back_to_the_last_published_weights() -> None:
    learner = _learner(None)
    published: list = []
    learner.publisher.publish = lambda version, arch, tensors, meta: published.append(version)
    try:
        learner.learn(make_batch())
        learner.publish()
        good = online_state(learner.dqn)
        for seed in range(3):
            learner.learn(make_batch(seed=seed + 4))
        for _ in range(2):  # the kept copy serves more than once
            poison(learner.dqn)
            learner.publish()
            assert published == [1]  # withheld
            assert learner.dqn.weights_finite() and learner.dqn.updates == 1
            assert_same(good, learner.dqn)
        learner.learn(make_batch(seed=9))  # and learning goes on from there
        assert learner.dqn.weights_finite() and learner.dqn.updates == 2
        learner.publish()
        assert published == [1, 2]
    finally:
        learner.close()
    assert _value(learner, "colloidnav_learner_withheld_weights_total", {"at": "publish"}) == 2


def test_the_newer_of_the_checkpoint_and_the_published_copy_is_restored(tmp_path) -> None:
    learner = _learner(tmp_path, publish_period=2)
    learner.publisher.publish = lambda version, arch, tensors, meta: None
    try:
        learner.learn(make_batch())
        assert learner.checkpoint() is not None  # updates=1 on disk
        learner.learn(make_batch(seed=1))  # updates=2: published, kept in memory
        good = online_state(learner.dqn)
        learner.learn(make_batch(seed=2))
        poison(learner.dqn)
        learner.publish()
        assert learner.dqn.updates == 2
        assert_same(good, learner.dqn)
    finally:
        learner.close()


# ---------------------------------------------------------------- checkpoints


def _poison_optimizer(dqn: DoubleDQN) -> None:
    state = next(iter(dqn.optimizer.state.values()))
    state["exp_avg"].view(-1)[0] = float("inf")


def test_a_checkpoint_with_a_non_finite_optimizer_state_is_damaged(tmp_path) -> None:
    dqn = fp32()
    paths = []
    for seed in range(3):
        dqn.update(make_batch(seed=seed))
        if seed == 2:
            _poison_optimizer(dqn)
        paths.append(save_checkpoint(tmp_path, learner=dqn,
                                     counters={"weights_version": seed + 1}))
    with pytest.raises(CheckpointError, match="optimizer"):
        load_checkpoint(paths[-1])

    config = Config()
    config.learner.network, config.learner.bf16 = "strided", False
    registry = CollectorRegistry()
    learner = Learner(config=config, replay=f"tcp://127.0.0.1:{free_port()}",
                      bind=f"tcp://127.0.0.1:{free_port()}", metrics=LearnerMetrics(registry),
                      checkpoint_dir=tmp_path, resume=True)
    learner.close()
    assert learner.dqn.updates == 2
    assert list_checkpoints(tmp_path) == paths[:2]
    assert (tmp_path / (paths[-1].name + ckpt_mod.BAD_SUFFIX)).exists()
    errors = registry.get_sample_value("colloidnav_learner_checkpoint_errors_total",
                                       {"op": "restore"})
    assert errors == 1
