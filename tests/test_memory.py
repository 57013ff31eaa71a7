"""The obstacle memory: obstacles seen earlier in the episode, drawn at half resolution over
twice the view (common.sim.memory), in the env, the evaluated policy and the network."""

from __future__ import annotations

import numpy as np
import torch

from colloidnav.common.agent.network import build_network
from colloidnav.common.agent.policy import QNetworkPolicy
from colloidnav.common.baselines.policies import run_episodes
from colloidnav.common.params import SENSOR_WIDTH as W
from colloidnav.common.params import PhysicsParams
from colloidnav.common.sim.envs import ColloidNavVectorEnv
from colloidnav.common.sim.maps import ObstacleMap
from colloidnav.common.sim.memory import (
    CANVAS,
    MEMORY_SCALE,
    MEMORY_VALUE,
    ObstacleMemory,
    reads_memory,
)
from colloidnav.common.sim.sensing import render_images

CENTRE = (W - 1) / 2


def wall_map() -> ObstacleMap:
    """100 x 60 a, one wall: the column x in [60, 62) for y in [10, 50)."""
    grid = np.zeros((60, 100), dtype=bool)
    grid[10:50, 60:62] = True
    return ObstacleMap(grid, name="wall")


def look(memory: ObstacleMemory, m: ObstacleMap, pose: np.ndarray) -> np.ndarray:
    image = render_images(m, pose[:, 0], pose[:, 1], pose[:, 2], W)
    memory.draw(image, pose)
    return image


def test_a_wall_seen_once_stays_in_memory_after_it_leaves_the_view() -> None:
    m, memory = wall_map(), ObstacleMemory(1)
    near = np.array([[50.0, 30.0, 0.0]])  # the wall 10 a ahead: in view
    image = look(memory, m, near)
    assert (image & 1).any() and (image & MEMORY_VALUE).any()
    far = np.array([[35.0, 30.0, 0.0]])  # 25 a before it: out of view, within the memory's
    image = look(memory, m, far)
    assert not (image & 1).any()
    rows, cols = np.nonzero(image[0] & MEMORY_VALUE)
    forward = MEMORY_SCALE * (cols - CENTRE)
    left = MEMORY_SCALE * (rows - CENTRE)
    assert forward.min() >= 22 and forward.max() <= 29  # at x = 60-62, drawn 2 a per pixel
    assert left.min() <= -14 and left.max() >= 14  # the part of the wall seen from 10 a
    # turned around, the wall lies behind
    image = look(memory, m, far + np.array([[0.0, 0.0, np.pi]]))
    assert (MEMORY_SCALE * (np.nonzero(image[0] & MEMORY_VALUE)[1] - CENTRE)).max() <= -22
    memory.reset()
    assert not (look(memory, m, far) & MEMORY_VALUE).any()  # a new episode knows nothing


def test_memory_never_holds_what_was_not_seen() -> None:
    m, memory = wall_map(), ObstacleMemory(1)
    assert not (look(memory, m, np.array([[20.0, 30.0, 0.0]])) & MEMORY_VALUE).any()
    free = ObstacleMap.free_space()
    memory = ObstacleMemory(1)
    for x in range(0, 200, 10):
        assert not look(memory, free, np.array([[float(x), 0.0, 1.0]])).any()


def test_the_canvas_follows_a_long_walk_and_keeps_what_it_can() -> None:
    m, memory = wall_map(), ObstacleMemory(1)
    look(memory, m, np.array([[50.0, 30.0, 0.0]]))
    seen = memory.canvas[0].sum()
    origin = memory.origin[0].copy()
    look(memory, m, np.array([[50.0 + 60, 30.0, np.pi]]))  # past RECENTRE: the canvas shifts
    assert memory.origin[0][0] > origin[0]
    assert memory.canvas[0].sum() >= seen  # the wall is still there (and more of it)
    assert (look(memory, m, np.array([[38.0, 30.0, 0.0]])) & MEMORY_VALUE).any()
    look(memory, m, np.array([[50.0 + 5 * CANVAS, 30.0, 0.0]]))  # far off the map
    assert 0.8 * W * W <= memory.canvas[0].sum() <= W * W  # this view (all off-map), only
    # back again: the far canvas cannot overlap, the wall (22 a ahead, out of view) is gone
    assert not (look(memory, m, np.array([[38.0, 30.0, 0.0]])) & MEMORY_VALUE).any()


def test_the_env_draws_the_memory_for_a_network_that_reads_it_and_forgets_on_reset() -> None:
    assert not reads_memory(build_network("fast-ray")) and not reads_memory(None)
    assert reads_memory(build_network("fast-ray-memory"))
    assert ColloidNavVectorEnv(2, wall_map()).image_planes == 1
    env = ColloidNavVectorEnv(2, wall_map(), obstacle_memory=True, max_episode_steps=60)
    assert env.image_planes == 2
    env.reset(seed=0, options={"start": [45.0, 30.0, 0.0], "goal": [90.0, 30.0]})
    seen = False
    for _ in range(30):
        obs, *_ = env.step(np.ones(2, dtype=np.int64))
        seen |= bool((obs["image"] & MEMORY_VALUE).any())
    assert seen
    assert env.single_observation_space["image"].contains(obs["image"][0])  # values up to 3
    assert env.memory is not None
    wall = (slice(10, 50), slice(60, 62))  # in world cells (y, x)

    def remembered_wall() -> bool:
        i, j = (int(v) for v in env.memory.origin[0])
        return bool(env.memory.canvas[0, wall[0].start - j : wall[0].stop - j,
                                      wall[1].start - i : wall[1].stop - i].any())

    assert remembered_wall()
    env.reset(options={"start": [30.0, 30.0, 0.0], "goal": [5.0, 30.0]})
    assert not remembered_wall()  # 30 a ahead, out of view: a new episode has not seen it


def test_the_memory_network_reads_two_more_channels_on_both_paths() -> None:
    net = build_network("fast-ray-memory")
    rng = np.random.default_rng(1)
    image = torch.as_tensor((rng.integers(0, 2, (50, W, W))
                             | MEMORY_VALUE * rng.integers(0, 2, (50, W, W))).astype(np.uint8))
    goal = torch.as_tensor(rng.uniform(-W / 2, W / 2, (50, 2)), dtype=torch.float32)
    drawn = net.inputs(image, goal)
    assert drawn.shape == (50, 5, W, W)
    assert torch.equal(drawn[:, 0], (image & 1).float())
    assert torch.equal(drawn[:, 3], (image & MEMORY_VALUE > 0).float())
    # the far segment: the same one at half the resolution, so it is shorter on the image
    assert drawn[:, 4].sum() < drawn[:, 1].sum()
    by_torch = torch.cat([net.inputs.drawn_by_torch(image, goal), drawn[:, 3:4],
                          net.inputs.drawn_by_torch(image, goal / MEMORY_SCALE)[:, 1:2]], dim=1)
    assert torch.equal(drawn, by_torch)
    q = net(image, goal)
    assert q.shape == (50, 2) and torch.isfinite(q).all()


def test_the_evaluated_memory_policy_remembers_what_each_particle_saw() -> None:
    """run_episodes gives the memory network its own memory per episode: two particles, one
    walking up to the wall and one far from it, remember differently."""
    policy = QNetworkPolicy.untrained("fast-ray-memory")
    seen: list[np.ndarray] = []
    act = policy.net.forward

    def spy(image: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        seen.append((image.numpy() & MEMORY_VALUE).reshape(len(image), -1).any(axis=1))
        return act(image, goal)

    policy.net.forward = spy  # type: ignore[method-assign]
    starts = np.array([[50.0, 30.0, 0.0], [30.0, 30.0, 0.0]])  # the wall 10 and 30 a ahead
    out = run_episodes(policy, wall_map(), starts, np.array([[90.0, 30.0], [5.0, 30.0]]),
                       PhysicsParams(), np.random.default_rng(0), max_steps=5)
    assert out["steps"].tolist() == [5, 5]
    assert all(s[0] and not s[1] for s in seen)
    assert policy.memory is not None and policy.memory.canvas[0].any()
    assert not policy.memory.canvas[1].any()
