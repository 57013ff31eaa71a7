"""Replay storage: FIFO eviction, priorities by id, importance weights, HER relabelling."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from colloidnav.common.config import RETIRED_AT
from colloidnav.common.sim.reward import compute_reward
from colloidnav.common.sim.sensing import body_frame_goal_offset
from colloidnav.common.wire.protocol import make_chunk, unpack_images
from colloidnav.services.bench.replay import synthetic_chunk
from colloidnav.services.replay.buffer import PRIORITY_EPS, ReplayBuffer, SamplingConfig
from colloidnav.services.replay.id_index import IdIndex
from colloidnav.services.replay.rate_limiter import SampleToInsertRatio
from colloidnav.services.replay.snapshot import load_snapshot, save_snapshot


def episode_chunk(episode_id, steps, first_id, rng, width=30):
    """One episode's consecutive steps: a random walk with its world goal at (50, 50)."""
    n = len(steps)
    xy = np.cumsum(rng.normal(0, 1.0, (n + 1, 2)), axis=0) + 10
    theta = rng.uniform(-np.pi, np.pi, n + 1)
    pose = np.c_[xy, theta]
    return make_chunk(
        ids=np.arange(first_id, first_id + n),
        actor_id=1,
        episode_id=episode_id,
        step=steps,
        weights_version=3,
        image=rng.random((n, width, width)) < 0.3,
        next_image=rng.random((n, width, width)) < 0.3,
        pose=pose[:-1],
        next_pose=pose[1:],
        goal=np.tile([50.0, 50.0], (n, 1)),
        action=rng.integers(0, 2, n),
        reward=np.zeros(n),
        terminated=np.zeros(n, bool),
        truncated=np.zeros(n, bool),
        width=width,
    )


def test_fifo_eviction_keeps_the_newest():
    rng = np.random.default_rng(0)
    buffer = ReplayBuffer(100, sampling=SamplingConfig(prioritized=False, her_k=0), seed=0)
    for e in range(5):
        buffer.insert(episode_chunk(e, np.arange(30), 30 * e, rng))
    assert buffer.size == 100 and buffer.inserted == 150
    stored = set(buffer.data["id"].tolist())
    assert stored == set(range(50, 150))
    ids = buffer.sample(500)["ids"]
    assert set(ids.tolist()) <= stored


def test_default_capacity_fits_in_300_mb():
    buffer = ReplayBuffer(500_000)
    assert buffer.capacity == 500_000
    assert buffer.nbytes <= 300e6


def test_importance_weights_match_the_formula():
    rng = np.random.default_rng(1)
    cfg = SamplingConfig(prioritized=True, priority_exponent=0.7, importance_exponent=0.5, her_k=0)
    buffer = ReplayBuffer(64, sampling=cfg, seed=1)
    buffer.insert(episode_chunk(0, np.arange(40), 0, rng))
    td = rng.uniform(0, 3, 40)
    assert buffer.update_priorities(np.arange(40, dtype=np.uint64), td) == 40
    batch = buffer.sample(256)
    p = (td + PRIORITY_EPS) ** cfg.priority_exponent
    prob = p / p.sum()
    n = 40
    w = (n * prob) ** -cfg.importance_exponent
    expected = (w / w.max())[batch["ids"].astype(int)]
    np.testing.assert_allclose(batch["weights"], expected, rtol=1e-5)
    # Frequent (high-priority) transitions are drawn more often.
    counts = np.bincount(buffer.sample(20_000)["ids"].astype(int), minlength=n)
    assert np.corrcoef(counts, prob)[0, 1] > 0.95


def test_uniform_sampling_has_unit_weights():
    rng = np.random.default_rng(2)
    buffer = ReplayBuffer(64, sampling=SamplingConfig(prioritized=False, her_k=0), seed=2)
    buffer.insert(episode_chunk(0, np.arange(20), 0, rng))
    assert (buffer.sample(100)["weights"] == 1).all()


def test_priority_updates_for_evicted_ids_are_ignored():
    rng = np.random.default_rng(3)
    buffer = ReplayBuffer(50, sampling=SamplingConfig(priority_exponent=1.0, her_k=0), seed=3)
    buffer.insert(episode_chunk(0, np.arange(50), 0, rng))
    buffer.insert(episode_chunk(1, np.arange(20), 1000, rng))  # evicts ids 0..19
    before = buffer.tree.leaf_values()
    applied = buffer.update_priorities(np.arange(20, dtype=np.uint64), np.full(20, 500.0))
    assert applied == 0
    np.testing.assert_array_equal(buffer.tree.leaf_values(), before)
    # A mix: only the still-stored ids change, in their own slots.
    ids = np.array([5, 25, 1003], dtype=np.uint64)
    assert buffer.update_priorities(ids, np.array([9.0, 7.0, 4.0])) == 2
    slots = buffer.slots_of(ids)
    assert slots[0] == -1
    np.testing.assert_allclose(buffer.tree.get(slots[1:]), np.array([7.0, 4.0]) + PRIORITY_EPS)


def test_hindsight_relabels_match_the_environment_reward():
    rng = np.random.default_rng(4)
    sampling = SamplingConfig(prioritized=False, her_k=1e9, n_step=1)
    buffer = ReplayBuffer(400, sampling=sampling, seed=4)
    # Two interleaved episodes arriving in chunks, as from one actor with two particles.
    for k in range(4):
        buffer.insert(episode_chunk(7, np.arange(10 * k, 10 * k + 10), 100 * k, rng))
        buffer.insert(episode_chunk(8, np.arange(10 * k, 10 * k + 10), 100 * k + 50, rng))
    d = buffer.data
    slot_of_id = {int(i): s for s, i in enumerate(d["id"][: buffer.size])}
    batch = buffer.sample(2000)
    assert batch["relabelled"].mean() > 0.99
    hits = 0
    for row in np.flatnonzero(batch["relabelled"]):
        s = slot_of_id[int(batch["ids"][row])]
        goal = batch["goal"][row]
        # The goal is the achieved next position of the same episode at this or a later step.
        same = np.flatnonzero(d["episode_id"][: buffer.size] == d["episode_id"][s])
        later = same[d["step"][same] >= d["step"][s]]
        assert any(np.array_equal(goal, d["next_pose"][j, :2]) for j in later)
        reward = compute_reward(d["next_pose"][s, :2], goal)
        assert batch["reward"][row] == reward
        assert batch["terminated"][row] == bool(reward)
        hits += int(reward)
        x, y, th = d["pose"][s]
        nx, ny, nth = d["next_pose"][s]
        np.testing.assert_array_equal(
            batch["goal_offset"][row], body_frame_goal_offset(x, y, th, *goal, radius=30.0)
        )
        np.testing.assert_array_equal(
            batch["next_goal_offset"][row], body_frame_goal_offset(nx, ny, nth, *goal, radius=30.0)
        )
    assert hits > 0  # relabelled goals do pay rewards the original far goal never did


def test_hindsight_ratio():
    rng = np.random.default_rng(5)
    buffer = ReplayBuffer(400, sampling=SamplingConfig(prioritized=False, her_k=4), seed=5)
    buffer.insert(episode_chunk(1, np.arange(100), 0, rng))
    buffer.insert(episode_chunk(2, np.arange(100), 1000, rng))
    batch = buffer.sample(8000)
    assert batch["relabelled"].mean() == pytest.approx(0.8, abs=0.03)
    # Not relabelled: the stored goal, and no reward (the walk never reaches it).
    keep = ~batch["relabelled"]
    np.testing.assert_array_equal(batch["goal"][keep], np.tile([50.0, 50.0], (keep.sum(), 1)))
    assert (batch["reward"][keep] == 0).all()


@pytest.mark.parametrize("her_k", [0.0, 1e9])
def test_n_step_returns_at_sample_time_follow_the_episode_to_its_goal(her_k):
    """Own and relabelled goals: up to n steps along the stored episode, stopping on arrival
    (reward gamma^(k-1), terminal) or at the episode's end; next state from the last step."""
    rng = np.random.default_rng(8)
    n, gamma = 4, 0.9
    sampling = SamplingConfig(prioritized=False, her_k=her_k, n_step=n, gamma=gamma)
    buffer = ReplayBuffer(400, sampling=sampling, seed=8)
    for k in range(3):
        buffer.insert(episode_chunk(5, np.arange(12 * k, 12 * k + 12), 100 * k, rng))
        buffer.insert(episode_chunk(6, np.arange(12 * k, 12 * k + 12), 100 * k + 50, rng))
    d = buffer.data
    by_step = {(int(d["episode_id"][j]), int(d["step"][j])): j for j in range(buffer.size)}
    slot_of_id = {int(i): j for j, i in enumerate(d["id"][: buffer.size])}
    batch = buffer.sample(3000)
    lengths = set()
    for row in range(3000):
        s = slot_of_id[int(batch["ids"][row])]
        goal = batch["goal"][row]
        episode, step = int(d["episode_id"][s]), int(d["step"][s])
        for k in range(n):
            last = by_step[(episode, step + k)]
            arrived = bool(compute_reward(d["next_pose"][last, :2], goal))
            if arrived or (episode, step + k + 1) not in by_step:
                break
        assert batch["n_steps"][row] == k + 1
        assert batch["terminated"][row] == arrived
        assert batch["reward"][row] == pytest.approx(gamma**k if arrived else 0.0)
        np.testing.assert_array_equal(batch["next_image"][row], d["next_image"][last])
        nx, ny, nth = d["next_pose"][last]
        np.testing.assert_array_equal(
            batch["next_goal_offset"][row], body_frame_goal_offset(nx, ny, nth, *goal, radius=30.0)
        )
        lengths.add(k + 1)
    assert lengths == set(range(1, n + 1))


def test_hindsight_survives_eviction_of_an_episode_start():
    rng = np.random.default_rng(6)
    buffer = ReplayBuffer(64, sampling=SamplingConfig(prioritized=False, her_k=1e9), seed=6)
    for k in range(10):  # a long episode: its first steps leave the buffer
        buffer.insert(episode_chunk(3, np.arange(20 * k, 20 * k + 20), 20 * k, rng))
    batch = buffer.sample(1000)
    assert batch["relabelled"].all()
    live_goals = {tuple(g) for g in buffer.data["next_pose"][:, :2]}
    assert all(tuple(g) in live_goals for g in batch["goal"])


def test_snapshot_round_trip_restores_order_priorities_and_counters(tmp_path):
    rng = np.random.default_rng(7)
    cfg = SamplingConfig(priority_exponent=1.0, her_k=4)
    buffer, limiter = ReplayBuffer(80, sampling=cfg), SampleToInsertRatio(2.0, 10, 50.0)
    for e in range(4):
        buffer.insert(episode_chunk(e, np.arange(30), 100 * e, rng))
        limiter.inserted(30)
    limiter.sampled(64)
    buffer.update_priorities(np.array([310, 320], dtype=np.uint64), np.array([5.0, 6.0]))
    save_snapshot(tmp_path, buffer, limiter)
    restored, lim2 = ReplayBuffer(80, sampling=cfg), SampleToInsertRatio(2.0, 10, 50.0)
    assert load_snapshot(tmp_path, restored, lim2) == 80
    assert set(restored.data["id"].tolist()) == set(buffer.data["id"].tolist())
    assert (lim2.inserts, lim2.samples) == (120, 64)
    assert restored.inserted == 120
    np.testing.assert_allclose(
        restored.tree.get(restored.slots_of(np.array([310, 320]))),
        [5.0 + PRIORITY_EPS, 6.0 + PRIORITY_EPS],
    )
    # New inserts evict the oldest restored transitions first.
    restored.insert(episode_chunk(9, np.arange(10), 5000, rng))
    oldest = sorted(buffer.data["id"].tolist())[:10]
    assert not set(oldest) & set(restored.data["id"].tolist())
    assert restored.sample(200)["relabelled"].any()


def test_a_snapshot_of_two_plane_images_is_refused_naming_the_commit(tmp_path):
    """A snapshot of an obstacle-memory run (two bit planes) cannot be read as one plane."""
    buffer, limiter = ReplayBuffer(50), SampleToInsertRatio(2.0, 10, 50.0)
    buffer.insert(synthetic_chunk(np.random.default_rng(3), 40))
    save_snapshot(tmp_path, buffer, limiter)
    restored = ReplayBuffer(50)
    assert load_snapshot(tmp_path, restored, SampleToInsertRatio(2.0, 10, 50.0)) == 40
    stored = unpack_images(restored.data["image"][:40], 30)  # arrival order
    np.testing.assert_array_equal(stored, synthetic_chunk(np.random.default_rng(3), 40).images())
    real_state = buffer.state

    def two_planes() -> dict:
        state = real_state()
        state["meta"][2] = 2
        return state

    buffer.state = two_planes  # type: ignore[method-assign]
    save_snapshot(tmp_path, buffer, limiter)
    with pytest.raises(ValueError, match=RETIRED_AT):
        load_snapshot(tmp_path, ReplayBuffer(50), SampleToInsertRatio(2.0, 10, 50.0))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.booleans(), st.integers(0, 40), st.integers(0, 9)), max_size=300))
def test_id_index_matches_a_dict(ops):
    index, reference = IdIndex(8), {}
    for is_insert, key, slot in ops:
        ids, slots = np.array([key], dtype=np.uint64), np.array([slot])
        if is_insert:
            if key not in reference and len(reference) == 8:  # as the buffer: 8 live at most
                oldest = next(iter(reference))
                index.remove(np.array([oldest], dtype=np.uint64), np.array([reference[oldest]]))
                del reference[oldest]
            if index.filled_after(1) > index.max_filled:
                index.rebuild(
                    np.array(list(reference), dtype=np.uint64),
                    np.array(list(reference.values()), dtype=np.int64),
                )
            index.insert(ids, slots)
            reference[key] = slot
        else:
            index.remove(ids, slots)
            if reference.get(key) == slot:
                del reference[key]
    probe = np.arange(41, dtype=np.uint64)
    expected = [reference.get(k, -1) for k in range(41)]
    assert index.lookup(probe).tolist() == expected


def test_a_full_id_index_raises_instead_of_probing_forever():
    index = IdIndex(8)  # 16 cells
    index.insert(np.arange(16, dtype=np.uint64), np.arange(16))  # every cell taken
    assert index.lookup(np.arange(17, dtype=np.uint64)).tolist() == [*range(16), -1]
    index.insert(np.array([3], dtype=np.uint64), np.array([99]))  # a known id still moves
    with pytest.raises(ValueError, match="rebuild it first"):
        index.insert(np.array([16], dtype=np.uint64), np.array([0]))
    index.remove(np.array([5], dtype=np.uint64), np.array([5]))
    index.insert(np.array([16], dtype=np.uint64), np.array([0]))  # into the tombstone
    assert index.lookup(np.array([3, 5, 16, 40], dtype=np.uint64)).tolist() == [99, -1, 0, -1]


def test_ids_stay_addressable_through_many_wraps():
    rng = np.random.default_rng(8)
    buffer = ReplayBuffer(50, sampling=SamplingConfig(her_k=0), seed=8)
    for k in range(100):  # 2000 inserts through 50 slots: many tombstone rebuilds
        buffer.insert(episode_chunk(k, np.arange(20), 20 * k, rng))
    live = buffer.data["id"].astype(np.int64)
    slots = buffer.slots_of(np.arange(2000, dtype=np.uint64))
    assert (slots[live] == np.arange(50)).all()
    assert (np.delete(slots, live) == -1).all()


def test_bad_n_step_settings_are_rejected():
    with pytest.raises(ValueError, match="n_step"):
        SamplingConfig(n_step=0)
    with pytest.raises(ValueError, match="gamma"):
        SamplingConfig(n_step=3, gamma=1.5)


def test_the_run_config_sets_the_sampling():
    from colloidnav.common.config import Config

    config = Config()
    config.replay.n_step, config.replay.her_k, config.learner.gamma = 5, 0.0, 0.9
    sampling = SamplingConfig.from_config(config)
    assert (sampling.n_step, sampling.her_k, sampling.gamma) == (5, 0.0, 0.9)

