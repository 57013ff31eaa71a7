"""The learner's guards against non-finite input and damaged files (unit level).

- the learner skips and counts non-finite updates, and never publishes or checkpoints
  non-finite weights;
- a damaged newest checkpoint falls back to the previous one (set aside as .bad, counted),
  a full disk is counted and leaves no temporary file, and the learner goes on.
"""

from __future__ import annotations

import errno
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from prometheus_client import CollectorRegistry

from colloidnav.common.cliutil import free_port
from colloidnav.common.config import Config, LearnerConfig
from colloidnav.common.learning.dqn import DoubleDQN
from colloidnav.common.params import SENSOR_WIDTH
from colloidnav.services.learner import checkpoint as ckpt_mod
from colloidnav.services.learner.checkpoint import (
    list_checkpoints,
    load_checkpoint,
    save_checkpoint,
)
from colloidnav.services.learner.main import Learner, LearnerMetrics

torch.set_num_threads(1)
W = SENSOR_WIDTH


def fp32(**changes) -> DoubleDQN:
    return DoubleDQN(config=LearnerConfig(bf16=False, **changes))


class Batch(SimpleNamespace):
    """Stands in for the replay client's SampleBatch."""

    def __len__(self) -> int:
        return len(self.ids)


def make_batch(n: int = 16, seed: int = 0) -> Batch:
    rng = np.random.default_rng(seed)

    def images() -> np.ndarray:
        return (rng.random((n, W, W)) < 0.2).astype(np.uint8)

    return Batch(
        ids=np.arange(n, dtype=np.uint64), image=images(),
        goal_offset=rng.uniform(-W, W, (n, 2)).astype(np.float32),
        action=rng.integers(0, 2, n).astype(np.int64),
        reward=rng.normal(size=n).astype(np.float32), next_image=images(),
        next_goal_offset=rng.uniform(-W, W, (n, 2)).astype(np.float32),
        terminated=np.zeros(n, np.float32), n_steps=np.ones(n, np.int64),
        weights=np.ones(n, np.float32),
    )


def _state(dqn: DoubleDQN) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in dqn.online.state_dict().items()}


def _assert_unchanged(before: dict, dqn: DoubleDQN) -> None:
    for name, value in dqn.online.state_dict().items():
        assert torch.equal(before[name], value), name


@pytest.mark.parametrize("network", ["strided", "paper"])
@pytest.mark.parametrize("field", ["reward", "goal_offset", "next_goal_offset", "weights"])
def test_an_update_on_a_non_finite_batch_is_skipped_and_changes_nothing(network, field) -> None:
    dqn = fp32(network=network)
    dqn.update(make_batch(seed=1))
    before, updates = _state(dqn), dqn.updates
    batch = make_batch(seed=2)
    getattr(batch, field).flat[3] = np.nan
    out = dqn.update(batch)
    assert out["skipped"] == "batch" and "td_errors" not in out
    assert dqn.updates == updates
    _assert_unchanged(before, dqn)  # BatchNorm statistics included
    assert "skipped" not in dqn.update(make_batch(seed=3))


def test_an_update_with_an_infinite_loss_is_skipped() -> None:
    dqn = fp32(network="strided")
    before = _state(dqn)
    batch = make_batch()
    batch.reward[:] = 3e38  # finite, but its squared error overflows
    out = dqn.update(batch)
    assert out["skipped"] == "loss" and dqn.updates == 0
    _assert_unchanged(before, dqn)


def test_an_update_with_a_non_finite_gradient_is_skipped() -> None:
    dqn = fp32(network="strided")
    param = next(dqn.online.parameters())
    handle = param.register_hook(lambda g: g * float("nan"))
    before = _state(dqn)
    out = dqn.update(make_batch())
    handle.remove()
    assert out["skipped"] == "gradient" and dqn.updates == 0
    assert np.isfinite(out["loss"])
    assert "skipped" not in dqn.update(make_batch())
    assert dqn.weights_finite() and not torch.equal(before[next(iter(before))], param)


def _learner(tmp_path: Path, resume: bool = False, **learner_changes) -> Learner:
    config = Config()
    config.learner.network = "strided"
    config.learner.bf16 = False
    for k, v in learner_changes.items():
        setattr(config.learner, k, v)
    registry = CollectorRegistry()
    learner = Learner(
        config=config, replay=f"tcp://127.0.0.1:{free_port()}",
        bind=f"tcp://127.0.0.1:{free_port()}", metrics=LearnerMetrics(registry),
        checkpoint_dir=tmp_path, resume=resume,
    )
    REGISTRIES[id(learner)] = registry
    return learner


REGISTRIES: dict[int, CollectorRegistry] = {}


def _value(learner: Learner, name: str, labels: dict) -> float:
    return REGISTRIES[id(learner)].get_sample_value(name, labels) or 0.0


def _poison(dqn: DoubleDQN) -> None:
    with torch.no_grad():
        next(dqn.online.parameters()).view(-1)[0] = float("nan")


def test_the_learner_counts_skipped_updates_and_sends_no_priorities(tmp_path) -> None:
    learner = _learner(tmp_path)
    sent: list = []
    learner.sampler.update_priorities = lambda ids, prios: sent.append(prios)
    try:
        batch = make_batch()
        batch.reward[0] = np.inf
        learner.learn(batch)
        learner.learn(make_batch())
    finally:
        learner.close()
    assert _value(learner, "colloidnav_learner_skipped_updates_total", {"reason": "batch"}) == 1
    assert learner.dqn.updates == 1 and len(sent) == 1 and np.isfinite(sent[0]).all()


def test_non_finite_weights_are_never_published_or_checkpointed(tmp_path) -> None:
    learner = _learner(tmp_path)
    published: list = []
    learner.publisher.publish = lambda version, arch, tensors, meta: published.append(version)
    try:
        learner.learn(make_batch())
        good = learner.checkpoint()
        learner.publish()
        assert good is not None and published == [1]
        good_state = _state(learner.dqn)
        for _ in range(3):
            learner.learn(make_batch(seed=4))
        _poison(learner.dqn)
        learner.publish()
        assert published == [1]  # withheld; the actors keep version 1
        # ... and the learner went back to its newest good checkpoint
        assert learner.dqn.weights_finite() and learner.dqn.updates == 1
        _assert_unchanged(good_state, learner.dqn)
        _poison(learner.dqn)
        assert learner.checkpoint() is None
        assert list_checkpoints(tmp_path) == [good]
        assert learner.dqn.weights_finite()
        learner.publish()
        assert published == [1, 2]
    finally:
        learner.close()
    for at in ("publish", "checkpoint"):
        assert _value(learner, "colloidnav_learner_withheld_weights_total", {"at": at}) == 1


def test_a_full_disk_fails_a_checkpoint_without_a_partial_file_and_the_learner_goes_on(
    tmp_path, monkeypatch
) -> None:
    learner = _learner(tmp_path)
    real_save = torch.save

    def full_disk(obj, f, *args, **kwargs):
        f.write(b"partial bytes")
        raise OSError(errno.ENOSPC, "No space left on device")

    try:
        learner.learn(make_batch())
        monkeypatch.setattr(ckpt_mod.torch, "save", full_disk)
        assert learner.checkpoint() is None
        assert list(tmp_path.iterdir()) == []  # no .tmp left behind
        monkeypatch.setattr(ckpt_mod.torch, "save", real_save)
        learner.learn(make_batch(seed=1))
        path = learner.checkpoint()  # the next interval's try works
        assert path is not None and load_checkpoint(path).counters["updates"] == 2
    finally:
        learner.close()
    assert _value(learner, "colloidnav_learner_checkpoint_errors_total", {"op": "write"}) == 1


def test_a_full_disk_does_not_stop_publishing(tmp_path, monkeypatch) -> None:
    learner = _learner(tmp_path)
    published: list = []
    learner.publisher.publish = lambda version, arch, tensors, meta: published.append(version)

    def full_disk(self, *args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    try:
        monkeypatch.setattr(Path, "write_text", full_disk)
        learner.publish()
    finally:
        learner.close()
    assert published == [1]
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


# ---------------------------------------------------------------- checkpoint recovery


def _three_checkpoints(tmp_path: Path) -> list[Path]:
    dqn = fp32(network="strided")
    paths = []
    for s in range(3):
        dqn.update(make_batch(seed=s))
        paths.append(save_checkpoint(tmp_path, learner=dqn, counters={"weights_version": s + 1}))
    return paths


@pytest.mark.parametrize("damage", ["truncate", "empty", "garbage", "nan"])
def test_resume_falls_back_past_a_damaged_newest_checkpoint(tmp_path, damage) -> None:
    paths = _three_checkpoints(tmp_path)
    newest = paths[-1]
    if damage == "truncate":
        newest.write_bytes(newest.read_bytes()[: newest.stat().st_size // 2])
    elif damage == "empty":
        newest.write_bytes(b"")
    elif damage == "garbage":
        newest.write_bytes(b"not a checkpoint" * 100)
    else:  # a learner gone NaN that checkpointed (before these guards)
        dqn = fp32(network="strided")
        dqn.load_state_dict(load_checkpoint(newest).learner)
        _poison(dqn)
        save_checkpoint(tmp_path, learner=dqn, counters={"weights_version": 3})
    learner = _learner(tmp_path, resume=True)
    learner.close()
    assert learner.dqn.updates == 2 and learner.weights_version >= 2
    assert list_checkpoints(tmp_path) == paths[:2]
    assert (tmp_path / (newest.name + ckpt_mod.BAD_SUFFIX)).exists()
    assert _value(learner, "colloidnav_learner_checkpoint_errors_total", {"op": "restore"}) == 1


def test_resume_with_every_checkpoint_damaged_starts_fresh(tmp_path) -> None:
    for path in _three_checkpoints(tmp_path):
        path.write_bytes(b"\0" * 10)
    learner = _learner(tmp_path, resume=True)
    learner.close()
    assert learner.dqn.updates == 0 and list_checkpoints(tmp_path) == []
    assert _value(learner, "colloidnav_learner_checkpoint_errors_total", {"op": "restore"}) == 3


def test_a_checkpoint_of_another_network_is_still_a_clear_error(tmp_path) -> None:
    _three_checkpoints(tmp_path)  # "strided"
    config = Config()
    config.learner.network = "paper"
    with pytest.raises(ValueError, match="network"):
        Learner(config=config, replay=f"tcp://127.0.0.1:{free_port()}",
                bind=f"tcp://127.0.0.1:{free_port()}",
                metrics=LearnerMetrics(CollectorRegistry()), checkpoint_dir=tmp_path,
                resume=True)
    assert len(list_checkpoints(tmp_path)) == 3  # nothing set aside
