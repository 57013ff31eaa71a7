"""The map-aware teacher, its labels on the wire, the large-margin loss, fresh training maps."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from colloidnav.common.baselines.teacher import (
    FREE_SPACE_CONE,
    FreeSpaceMDPCone,
    GeodesicPolicy,
    teacher_actions,
)
from colloidnav.common.learning.losses import LargeMarginLoss
from colloidnav.common.sim.envs import ColloidNavVectorEnv
from colloidnav.common.sim.geodesic import EpisodeDistances
from colloidnav.common.sim.mapgen import TEST_MAPS, check_training_maps, get_map, procedural_map
from colloidnav.common.sim.maps import ObstacleMap
from colloidnav.common.wire import protocol as p

CONES = (FreeSpaceMDPCone(),)


def teacher(m: ObstacleMap, pose: tuple[float, float, float], goal: tuple[float, float]) -> int:
    """The geodesic teacher's action through both of its paths (policy and actor fields):
    both must agree."""
    pose_a, goal_a = np.array([pose]), np.array([goal])
    fields = EpisodeDistances([m], 1)
    fields.refresh(np.array([0]), np.array([0]), goal_a)
    direction, distance = fields.descent(pose_a[:, :2], goal_a)
    actions = set()
    for cone in CONES:
        actions.add(int(GeodesicPolicy(m, cone)(None, pose_a, goal_a)[0]))
        actions.add(int(teacher_actions(cone, pose_a[:, 2], direction, distance)[0]))
    assert len(actions) == 1, actions
    return actions.pop()


def l_corridor() -> ObstacleMap:
    """A corridor 6 a wide from the left along y = 5-11 that turns up at x = 34-40."""
    grid = np.ones((60, 60), dtype=bool)
    grid[5:11, 2:40] = False  # rows are y
    grid[5:58, 34:40] = False
    return ObstacleMap(grid, name="corridor")


def test_teacher_follows_a_corridor_round_its_bend() -> None:
    m = l_corridor()
    goal = (37.0, 50.0)  # up the second leg: the straight line cuts through the wall
    # In the first leg, heading along the corridor (+x) is the way: ON.
    assert teacher(m, (10.0, 8.0, 0.0), goal) == 1
    # Heading up into the wall and a little back is not: OFF, although the goal lies within
    # 60 degrees of that heading, so the straight line says ON.
    straight = math.atan2(goal[1] - 8.0, goal[0] - 10.0)
    heading = math.radians(105.0)
    assert math.degrees(heading - straight) < 60
    assert teacher(m, (10.0, 8.0, heading), goal) == 0
    assert teacher(m, (10.0, 8.0, math.pi), goal) == 0  # back the way it came: OFF
    # Round the bend, heading up the second leg: ON.
    assert teacher(m, (37.0, 20.0, math.pi / 2), goal) == 1
    assert teacher(m, (37.0, 20.0, -math.pi / 2), goal) == 0


def u_trap() -> ObstacleMap:
    """A U open to the left (-x), its closed side at x = 40-42, y = 20-40; goal beyond it."""
    grid = np.zeros((60, 80), dtype=bool)
    grid[20:22, 24:42] = True  # lower arm
    grid[38:40, 24:42] = True  # upper arm
    grid[20:40, 40:42] = True  # closed end
    return ObstacleMap(grid, name="u")


def test_teacher_backs_out_of_a_u_trap_mouth() -> None:
    m = u_trap()
    goal = (60.0, 30.0)  # behind the closed end
    inside = (34.0, 30.0)
    # Heading at the goal, into the closed end: the straight line says ON, the teacher OFF.
    assert teacher(m, (*inside, 0.0), goal) == 0
    # Heading out of the mouth (-x) is ON: the way round starts there.
    assert teacher(m, (*inside, math.pi), goal) == 1
    # At the mouth, heading round the lower arm's tip (down and out) is ON.
    assert teacher(m, (26.0, 26.0, math.radians(-135)), goal) == 1
    # In the open, away from the trap, it goes straight for the goal.
    assert teacher(m, (50.0, 10.0, math.atan2(20.0, 10.0)), goal) == 1


def test_the_mdp_cone_labels_free_space_by_its_own_policy() -> None:
    free = get_map("FreeSpace")
    fields = EpisodeDistances([free], 3)
    goals = np.array([[0.0, 3.0], [0.0, 30.0], [0.0, 30.0]])
    fields.refresh(np.arange(3), np.zeros(3, dtype=int), goals)
    xy = np.zeros((3, 2))
    direction, distance = fields.descent(xy, goals)
    np.testing.assert_allclose(distance, [3.0, 30.0, 30.0])
    # the target straight ahead (+y) at 3 a and 30 a, seen 60 degrees off the heading
    heading = np.radians([90.0 - 60.0, 90.0 - 60.0, 90.0 - 80.0])
    mdp = teacher_actions(FreeSpaceMDPCone(), heading, direction, distance)
    # near the target the MDP's cone is narrow (OFF at 60 degrees), far from it wide (ON at
    # 60), and never as wide as 80 degrees
    assert mdp.tolist() == [0, 1, 0]


def test_free_space_cone_is_what_its_derivation_gives_from_an_mdp_policy() -> None:
    from colloidnav.common.baselines.teacher import free_space_cone

    # a policy that is ON within 45 degrees of the target direction everywhere: 16 bins of
    # 22.5 degrees, the two on each side of the target direction ON
    rows = cols = 41
    target = np.array([20.5, 20.5])
    ys, xs = np.mgrid[0:rows, 0:cols] + 0.5
    phi = np.arctan2(target[1] - ys, target[0] - xs)
    theta = (np.arange(16) + 0.5) * 2 * np.pi / 16
    alpha = np.abs((theta[None, None, :] - phi[:, :, None] + np.pi) % (2 * np.pi) - np.pi)
    policy = (alpha <= np.radians(45.0)).astype(np.uint8)
    got = dict(free_space_cone(policy, target, np.array([10.0, 15.0])))
    assert got[10.0] == pytest.approx(45.0, abs=4.0) and got[15.0] == pytest.approx(45, abs=4)
    widths = [angle for _, angle in FREE_SPACE_CONE]
    assert widths == sorted(widths) and 35 < widths[0] < 50 and 70 < widths[-1] < 85


def test_margin_loss_is_zero_once_q_ranks_the_teacher_first_by_the_margin() -> None:
    loss = LargeMarginLoss(margin=0.05)
    q = torch.tensor([[0.50, 0.56], [0.50, 0.56], [0.50, 0.52], [0.9, 0.1]])
    teacher_action = torch.tensor([1, 0, 1, p.NO_LABEL])
    out, labelled = loss(q, teacher_action)
    assert labelled.tolist() == [True, True, True, False]
    assert out[0] == 0.0  # teacher's action leads by 0.06 >= 0.05
    assert out[1] == pytest.approx(0.11, abs=1e-6)  # other action leads: 0.56 + 0.05 - 0.50
    assert out[2] == pytest.approx(0.03, abs=1e-6)  # leads, but by less than the margin
    assert out[3] == 0.0  # unlabelled


def test_margin_loss_moves_the_greedy_action_to_the_teachers() -> None:
    from colloidnav.common.config import LearnerConfig
    from colloidnav.common.learning.dqn import DoubleDQN

    rng = np.random.default_rng(0)
    n = 64
    batch = {
        "image": np.zeros((n, 30, 30), dtype=np.uint8),
        "goal_offset": rng.normal(0, 5, (n, 2)).astype(np.float32),
        "action": rng.integers(0, 2, n),
        "reward": np.zeros(n, dtype=np.float32),
        "next_image": np.zeros((n, 30, 30), dtype=np.uint8),
        "next_goal_offset": rng.normal(0, 5, (n, 2)).astype(np.float32),
        "terminated": np.zeros(n, dtype=np.float32),
    }
    # the teacher: ON when the goal lies ahead, OFF when behind
    batch["teacher_action"] = (batch["goal_offset"][:, 0] > 0).astype(np.int64)
    dqn = DoubleDQN(config=LearnerConfig(lr=1e-3, target_tau=0.0, acting_tau=0.0, bf16=False))
    for _ in range(150):
        out = dqn.update(batch)
    assert out["labelled"] == n
    assert out["teacher_agreement"] >= 0.95
    assert out["margin_loss"] < 0.02


def _chunk(**kw) -> p.TransitionChunk:
    n = 3
    fields = dict(
        ids=np.arange(n), actor_id=1, episode_id=np.zeros(n), step=np.arange(n),
        weights_version=0, image=np.zeros((n, 30, 30), np.uint8),
        next_image=np.zeros((n, 30, 30), np.uint8),
        pose=np.zeros((n, 3)), next_pose=np.zeros((n, 3)), goal=np.ones((n, 2)),
        action=np.array([0, 1, 1]), reward=np.zeros(n), terminated=np.zeros(n),
        truncated=np.zeros(n),
    )
    fields.update(kw)
    return p.make_chunk(**fields)


def test_a_labelled_chunk_round_trips_and_an_old_version_is_refused() -> None:
    chunk = _chunk(teacher_action=np.array([1, 0, p.NO_LABEL]))
    got = p.decode_message(p.encode(p.InsertRequest(7, chunk)))
    assert got.chunk.teacher_action.tolist() == [1, 0, p.NO_LABEL]
    old = p.msgpack.unpackb(p.encode(p.InsertRequest(7, chunk)), raw=False)
    old["v"] = 1
    with pytest.raises(p.ProtocolError) as err:
        p.decode_message(p.msgpack.packb(old, use_bin_type=True))
    assert err.value.reason == "bad_version"
    with pytest.raises(p.ProtocolError) as err:
        _chunk(teacher_action=np.array([0, 3, 1]))
    assert err.value.reason == "bad_value"


def test_replay_drops_the_label_of_a_relabelled_goal() -> None:
    from colloidnav.common.learning import SamplingConfig
    from colloidnav.services.replay.buffer import ReplayBuffer

    buffer = ReplayBuffer(64, sampling=SamplingConfig(her_k=4.0, prioritized=False), seed=0)
    chunk = _chunk(teacher_action=np.array([1, 1, 1]), episode_id=np.full(3, 9))
    buffer.insert(chunk)
    batch = buffer.sample(200)
    labels, relabelled = batch["teacher_action"], batch["relabelled"]
    assert relabelled.any() and (~relabelled).any()
    assert (labels[relabelled] == p.NO_LABEL).all()
    assert (labels[~relabelled] == 1).all()


def test_training_never_draws_a_named_test_map() -> None:
    for name in TEST_MAPS:
        with pytest.raises(ValueError, match="held-out"):
            check_training_maps(["FreeSpace", name])
        with pytest.raises(ValueError, match="held-out"):
            check_training_maps([f"/some/where/{name}.npy"])
    check_training_maps(["FreeSpace", "Procedural", "TrainA", "TrainB"])
    # The default training mix, run for many episodes, never holds a test map's grid.
    tests = {name: get_map(name).grid for name in TEST_MAPS}
    env = ColloidNavVectorEnv(16, ["FreeSpace", "Procedural", "TrainA", "TrainB"],
                              map_weights=[0.1, 0.7, 0.1, 0.1], distance_range=(2.0, 6.0),
                              max_episode_steps=20, episodes_per_map=2)
    env.reset(seed=3)
    seen: list[ObstacleMap] = []
    for _ in range(120):
        env.step(np.ones(16, dtype=np.int64))
        seen.extend(m for m in env.maps if all(m is not s for s in seen))
    fresh = [m for m in seen if m.name == "Procedural"]
    assert len(fresh) >= 10  # fresh maps every few episodes
    for m in seen:
        assert m.name not in TEST_MAPS
        for grid in tests.values():
            assert m.grid.shape != grid.shape or not np.array_equal(m.grid, grid)


def test_procedural_maps_mix_shapes_within_their_cover() -> None:
    covers = [procedural_map(s).cover for s in range(12)]
    assert min(covers) >= 0.10 and max(covers) <= 0.25
    assert len({procedural_map(s).grid.tobytes() for s in range(12)}) == 12
    assert np.array_equal(procedural_map(5).grid, procedural_map(5).grid)


def test_the_evaluated_network_reads_only_the_observation() -> None:
    from colloidnav.common.agent.network import build_network
    from colloidnav.common.agent.policy import QNetworkPolicy

    torch.manual_seed(0)
    policy = QNetworkPolicy(build_network("goal-overlay").eval(), "goal-overlay")
    rng = np.random.default_rng(1)
    obs = {"image": (rng.random((8, 30, 30)) < 0.2).astype(np.uint8),
           "goal_offset": rng.normal(0, 8, (8, 2)).astype(np.float32)}
    a = policy(obs, rng.normal(size=(8, 3)), rng.normal(size=(8, 2)))
    b = policy(obs, np.full((8, 3), 1e6), np.full((8, 2), -1e6))
    assert np.array_equal(a, b)  # world pose and goal make no difference
