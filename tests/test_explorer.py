"""The explorer: the geodesic teacher on the map as far as it has seen it, with memory."""

from __future__ import annotations

import numpy as np
import pytest

from colloidnav.common.baselines.explorer import ExplorerPolicy
from colloidnav.common.baselines.policies import EpisodicPolicy, RulePolicy, run_episodes
from colloidnav.common.baselines.teacher import FreeSpaceMDPCone, GeodesicPolicy
from colloidnav.common.params import PhysicsParams
from colloidnav.common.sim.maps import ObstacleMap

GOAL = np.array([[70.0, 30.0]])


def deep_u() -> ObstacleMap:
    """A U 42 a deep, open to the left (-x), its closed end at x = 50-52; the goal beyond it.
    From its mouth the closed end is farther than the 15 a half-view."""
    grid = np.zeros((60, 80), dtype=bool)
    grid[20:22, 10:52] = True
    grid[38:40, 10:52] = True
    grid[20:40, 50:52] = True
    return ObstacleMap(grid, name="deep-u")


def act(policy: ExplorerPolicy | GeodesicPolicy, x: float, y: float, heading: float) -> int:
    if isinstance(policy, ExplorerPolicy):
        policy.focus(np.array([0]))
    return int(policy(None, np.array([[x, y, heading]]), GOAL)[0])  # type: ignore[arg-type]


def test_the_explorer_walks_into_an_unseen_pocket_and_remembers_its_end() -> None:
    m, cone = deep_u(), FreeSpaceMDPCone()
    explorer = ExplorerPolicy(m, cone)
    explorer.start(1)
    # Inside the mouth, heading at the goal: the whole map says turn back (OFF); what the
    # explorer has seen (the arms, not the end) says go on (ON).
    assert act(GeodesicPolicy(m, cone), 16.0, 30.0, 0.0) == 0
    assert act(explorer, 16.0, 30.0, 0.0) == 1
    # Once it has seen the closed end, it turns back there and at the mouth alike.
    assert act(explorer, 45.0, 30.0, 0.0) == 0
    assert act(explorer, 16.0, 30.0, 0.0) == 0
    # A new episode forgets.
    explorer.start(1)
    assert act(explorer, 16.0, 30.0, 0.0) == 1


def test_the_explorer_gets_out_of_the_pocket_in_episodes_beside_others() -> None:
    m = deep_u()
    explorer = ExplorerPolicy(m, FreeSpaceMDPCone())
    assert isinstance(explorer, EpisodicPolicy) and not isinstance(RulePolicy(), EpisodicPolicy)
    rng = np.random.default_rng(0)
    n = 8
    starts = np.column_stack([np.full(n, 20.0), np.full(n, 30.0), rng.uniform(0, 2 * np.pi, n)])
    starts[:2, :2] = (66.0, 30.0)  # two start beside the goal and finish first
    out = run_episodes(explorer, m, starts, np.tile(GOAL, (n, 1)), PhysicsParams(), rng,
                       max_steps=1500)
    assert out["success"].all()
    assert out["steps"][:2].max() < out["steps"][2:].min()
    assert explorer.memory[2:, 20:40, 50:52].any(axis=(1, 2)).all()  # each saw the end
    assert not explorer.memory[:2, 20:40, 10:12].any()  # those beside the goal never the mouth


def test_the_explorer_refuses_maps_without_walls_and_calls_without_focus() -> None:
    with pytest.raises(ValueError, match="bounded"):
        ExplorerPolicy(ObstacleMap.free_space(), FreeSpaceMDPCone())
    explorer = ExplorerPolicy(deep_u(), FreeSpaceMDPCone())
    explorer.start(2)
    with pytest.raises(ValueError, match="focus"):
        explorer(None, np.zeros((2, 3)), np.tile(GOAL, (2, 1)))  # type: ignore[arg-type]
