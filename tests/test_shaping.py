"""Reward shaping: geodesic goal distances from the actor, the potential in the replay."""

import msgpack
import numpy as np
import pytest

from colloidnav.common.sim.geodesic import EpisodeDistances, GoalDistance
from colloidnav.common.sim.maps import ObstacleMap
from colloidnav.common.sim.shortest_path import shortest_path_length
from colloidnav.common.wire import protocol as p
from colloidnav.services.replay.buffer import ReplayBuffer, SamplingConfig

from conftest import wall_map


def walled_map() -> ObstacleMap:
    """60 x 40 a with a wall at x = 30 from y = 0 to 30: the way round is over its top."""
    return wall_map((40, 60), np.s_[0:30, 29:31], name="walled")


def test_geodesic_distance_goes_round_the_wall_like_the_exact_shortest_path():
    m = walled_map()
    solver = GoalDistance(m)
    goal = np.array([45.3, 10.6])
    field = solver.field(goal)
    distances = EpisodeDistances([m], 1)
    for start in ([15.2, 10.4], [10.7, 35.5], [40.1, 20.9], [25.5, 2.5]):
        distances.refresh(np.array([7]), np.array([0]), goal[None])
        got = distances.distances(np.array([0]), np.array([start]))[0]
        exact = shortest_path_length(m, np.array(start), goal)
        assert got == pytest.approx(exact, rel=0.06, abs=1.0)
    # behind the wall the straight line is far shorter than any real way
    assert field[10, 15] > 1.5 * np.hypot(45 - 15, 0)


def test_free_space_and_new_episodes():
    free = ObstacleMap.free_space()
    m = walled_map()
    distances = EpisodeDistances([free, m], 2)
    goals = np.array([[45.0, 10.0], [45.0, 10.0]])
    distances.refresh(np.array([1, 2]), np.array([0, 1]), goals)
    d = distances.distances(np.array([0, 1]), np.array([[15.0, 10.0], [15.0, 10.0]]))
    assert np.isnan(d[0])  # free space: the replay takes the straight line
    assert d[1] > 50
    # particle 1 starts a new episode with a goal on its own side of the wall
    distances.refresh(np.array([1, 3]), np.array([0, 1]), np.array([[0, 0], [15.0, 20.0]]))
    d = distances.distances(np.array([0, 1]), np.array([[15.0, 10.0], [15.0, 10.0]]))
    assert d[1] == pytest.approx(10.0, abs=1.0)  # within a cell


def chunk(pose, next_pose, goal, goal_distance, next_goal_distance, terminated=False):
    n = len(pose)
    return p.make_chunk(
        ids=np.arange(n),
        actor_id=1,
        episode_id=np.arange(n),  # one-step episodes: no n-step extension, no relabelling
        step=0,
        weights_version=0,
        image=np.zeros((n, 30, 30), bool),
        next_image=np.zeros((n, 30, 30), bool),
        pose=pose,
        next_pose=next_pose,
        goal=goal,
        action=1,
        reward=np.asarray(terminated, float),
        terminated=terminated,
        truncated=False,
        goal_distance=goal_distance,
        next_goal_distance=next_goal_distance,
    )


def test_replay_adds_the_potential_difference_with_geodesic_or_straight_distances():
    k, scale, gamma = 0.8, 25.0, 0.9
    sampling = SamplingConfig(
        prioritized=False, her_k=0, n_step=1, gamma=gamma, shaping=k, shaping_scale=scale
    )
    buffer = ReplayBuffer(10, sampling=sampling, seed=0)
    pose = np.array([[10.0, 0, 0], [10.0, 0, 0], [10.0, 0, 0]])
    next_pose = np.array([[12.0, 0, 0], [12.0, 0, 0], [49.0, 0, 0]])
    target = np.tile([50.0, 0.0], (3, 1))
    buffer.insert(chunk(pose, next_pose, target, [70.0, np.nan, 70.0], [66.0, np.nan, 1.0],
                        terminated=[False, False, True]))
    batch = buffer.sample(60)
    phi = lambda d: k * np.exp(-d / scale)  # noqa: E731
    expected = {
        0: gamma * phi(66.0) - phi(70.0),  # the actor's geodesic distances
        1: gamma * phi(38.0) - phi(40.0),  # none sent: straight line to the target
        2: 1.0 - phi(70.0),  # arrival: the potential of the goal is 0
    }
    for i, reward in zip(batch["ids"], batch["reward"], strict=True):
        assert reward == pytest.approx(expected[int(i)], rel=1e-5)
    assert expected[0] > 0  # getting closer along the way round pays now


def test_shaping_off_leaves_the_paper_reward():
    buffer = ReplayBuffer(10, sampling=SamplingConfig(prioritized=False, her_k=0), seed=0)
    pose = np.array([[10.0, 0, 0]])
    buffer.insert(chunk(pose, pose + np.array([2.0, 0, 0]), np.array([[50.0, 0]]), 70.0, 66.0))
    assert (buffer.sample(8)["reward"] == 0).all()


def test_goal_distances_may_be_absent_on_the_wire_but_not_negative():
    c = chunk(np.zeros((2, 3)), np.ones((2, 3)), np.ones((2, 2)), 5.0, 4.0)
    body = msgpack.unpackb(p.encode(p.InsertRequest(1, c)))
    for name in p.OPTIONAL_FIELDS:
        del body["chunk"]["fields"][name]
    old = p.decode_message(msgpack.packb(body), width=30).chunk
    assert np.isnan(old.goal_distance).all() and np.isnan(old.next_goal_distance).all()
    with pytest.raises(p.ProtocolError) as err:
        chunk(np.zeros((2, 3)), np.ones((2, 3)), np.ones((2, 2)), -1.0, 4.0)
    assert err.value.reason == "bad_value"


@pytest.mark.parametrize("shaping", [0.0, 0.8])
def test_an_actor_sends_geodesic_distances_only_when_the_replay_shapes(shaping):
    """Short episodes (7 steps), so that resets fall inside the run: every row's distances
    are those of its own pose, next pose and target, across episode ends."""
    from prometheus_client import CollectorRegistry

    from colloidnav.common.config import load_config
    from colloidnav.common.sim.envs import resolve_map
    from colloidnav.services.actor.main import Actor, ActorMetrics

    config = load_config(
        sets=[f"replay.shaping={shaping}", "actor.num_envs=4", 'actor.maps=["TrainA"]',
              "actor.map_weights=[1.0]", "env.max_episode_steps=7"]
    )
    actor = Actor(config=config, actor_id=0, replay="tcp://127.0.0.1:9",
                  learner="tcp://127.0.0.1:9", metrics=ActorMetrics(0, CollectorRegistry()),
                  seed=0)
    try:
        for _ in range(40):
            actor.step()
        t = actor.buffer.take()
    finally:
        actor.replay.close()
        actor.weights.close()
    if shaping == 0:
        assert np.isnan(t["goal_distance"]).all() and np.isnan(t["next_goal_distance"]).all()
        return
    assert (t["terminated"] | t["truncated"]).sum() >= 16  # resets happened
    fresh = EpisodeDistances([resolve_map("TrainA")], 1)
    for i in range(len(t["action"])):
        fresh.refresh(np.array([i]), np.array([0]), t["goal"][i : i + 1])
        here, there = (fresh.distances(np.array([0]), t[k][i : i + 1, :2])[0]
                       for k in ("pose", "next_pose"))
        assert t["goal_distance"][i] == pytest.approx(here, abs=1e-4)
        assert t["next_goal_distance"][i] == pytest.approx(there, abs=1e-4)
        assert here >= np.hypot(*(t["pose"][i, :2] - t["goal"][i])) - 1.0


def test_sample_time_n_step_and_hindsight_shape_with_the_right_states_and_goals():
    """n-step samples take Phi of their last next state; relabelled goals the straight line."""
    k, scale, gamma = 0.8, 25.0, 0.9
    sampling = SamplingConfig(
        prioritized=False, her_k=1.0, n_step=3, gamma=gamma, shaping=k, shaping_scale=scale
    )
    buffer = ReplayBuffer(50, sampling=sampling, seed=1)
    n = 6  # one episode walking along x towards a far target; geodesic = 2 x straight
    pose = np.c_[np.arange(n) * 1.5, np.zeros(n), np.zeros(n)]
    target = np.tile([100.0, 0.0], (n, 1))
    straight = 100.0 - pose[:, 0]
    buffer.insert(p.make_chunk(
        ids=np.arange(n), actor_id=1, episode_id=9, step=np.arange(n), weights_version=0,
        image=np.zeros((n, 30, 30), bool), next_image=np.zeros((n, 30, 30), bool),
        pose=pose, next_pose=pose + np.array([1.5, 0, 0]), goal=target, action=1, reward=0.0,
        terminated=False, truncated=False,
        goal_distance=2 * straight, next_goal_distance=2 * (straight - 1.5),
    ))
    phi = lambda d: k * np.exp(-d / scale)  # noqa: E731
    batch = buffer.sample(400)
    seen = set()
    for i, reward, relabelled, goal, steps, term in zip(
        batch["ids"], batch["reward"], batch["relabelled"], batch["goal"], batch["n_steps"],
        batch["terminated"], strict=True,
    ):
        i, steps = int(i), int(steps)
        last = i + steps - 1
        if relabelled:
            d0 = np.hypot(*(pose[i, :2] - goal))
            d1 = np.hypot(*(pose[last, :2] + [1.5, 0] - goal))
            expected = gamma ** (steps - 1) if term else gamma**steps * phi(d1)
            expected += -phi(d0)
        else:
            assert not term
            expected = gamma**steps * phi(2 * (straight[last] - 1.5)) - phi(2 * straight[i])
        assert reward == pytest.approx(expected, rel=1e-4, abs=1e-6)
        seen.add((bool(relabelled), steps))
    assert {(False, 3), (True, 1)} <= seen


def test_infinite_distances_are_refused():
    with pytest.raises(p.ProtocolError) as err:
        chunk(np.zeros((2, 3)), np.ones((2, 3)), np.ones((2, 2)), np.inf, 4.0)
    assert err.value.reason == "bad_value"


def test_a_buffer_restored_from_a_snapshot_without_distances_reads_them_as_unknown():
    buffer = ReplayBuffer(10, sampling=SamplingConfig(prioritized=False, her_k=0), seed=0)
    pose = np.array([[10.0, 0, 0]])
    buffer.insert(chunk(pose, pose + np.array([2.0, 0, 0]), np.array([[50.0, 0]]), 70.0, 66.0))
    state = {k: v for k, v in buffer.state().items() if k not in p.OPTIONAL_FIELDS}
    restored = ReplayBuffer(10, sampling=SamplingConfig(prioritized=False, her_k=0), seed=0)
    restored.restore(state)
    assert restored.size == 1 and np.isnan(restored.data["goal_distance"][0])


def test_a_snapshot_without_a_required_field_is_refused():
    buffer = ReplayBuffer(10, sampling=SamplingConfig(prioritized=False, her_k=0), seed=0)
    pose = np.array([[10.0, 0, 0]])
    buffer.insert(chunk(pose, pose + np.array([2.0, 0, 0]), np.array([[50.0, 0]]), 70.0, 66.0))
    state = {k: v for k, v in buffer.state().items() if k != "terminated"}
    with pytest.raises(ValueError, match="terminated"):
        ReplayBuffer(10, seed=0).restore(state)
