"""What a particle observes and how one control step moves it: the one path that training
(the Gymnasium environments), evaluation and the report all take.

An observation is a dict of
- "goal_offset": float32 (N, 2), the body-frame offset (forward, left) in a of the proxy
  target within PROXY_RADIUS: by default the paper's (the goal clipped to PROXY_RADIUS along
  the straight line), or that of a `common.sim.proxy` planner;
- "image": uint8 (N, W, W) of 0/1, the body-frame neighbourhood (`common.sim.sensing`);
  left out where the caller needs no image (reference policies that ignore it).
"""

from __future__ import annotations

import numpy as np

from colloidnav.common.params import PROXY_RADIUS, SENSOR_WIDTH, PhysicsParams
from colloidnav.common.sim.physics import GridMap, advance_actions
from colloidnav.common.sim.proxy import ProxyPlanner
from colloidnav.common.sim.sensing import body_frame_goal_offset, render_images

__all__ = ["advance", "goal_offset", "observe"]


def goal_offset(pose: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Body-frame offset float32 (N, 2) of each world goal (N, 2) from its pose (N, 3)
    (x, y, theta), clipped to PROXY_RADIUS."""
    return body_frame_goal_offset(
        pose[:, 0], pose[:, 1], pose[:, 2], goal[:, 0], goal[:, 1], PROXY_RADIUS
    )


def observe(
    obstacle_map: GridMap,
    pose: np.ndarray,
    goal: np.ndarray,
    width: int | None = SENSOR_WIDTH,
    planner: ProxyPlanner | None = None,
    rows: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """The observation of N particles at `pose` (N, 3) with goals `goal` (N, 2) on one map;
    with `width` None, the goal offset only. With a `planner`, the offset is that of its
    proxy for particles `rows` of its batch (default 0..N-1), which also go in the
    observation as "proxy", float64 (N, 2) world points; its images are rendered even
    where `width` is None (and then left out)."""
    obs: dict[str, np.ndarray] = {}
    render = width
    if render is None and planner is not None and planner.needs_image:
        render = SENSOR_WIDTH  # the planner remembers what the view shows
    image = None
    if render is not None:
        image = render_images(obstacle_map, pose[:, 0], pose[:, 1], pose[:, 2], render)
        if width is not None:
            obs["image"] = image
    if planner is None:
        obs["goal_offset"] = goal_offset(pose, goal)
        return obs
    rows = np.arange(len(pose)) if rows is None else rows
    proxy = planner.points(rows, image, pose, goal)
    obs["goal_offset"] = goal_offset(pose, proxy)
    obs["proxy"] = proxy
    return obs


def advance(
    obstacle_map: GridMap,
    pose: np.ndarray,
    actions: np.ndarray,
    params: PhysicsParams,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """One control step of N particles on one map with int actions (N,) (0 = OFF, 1 = ON):
    the new poses float64 (N, 3) and whether an obstacle stopped a move, bool (N,).
    `pose` is not changed."""
    # copies: a one-particle column is a "contiguous" view numpy would not copy
    x, y, theta = (pose[:, k].copy() for k in range(3))
    collided = advance_actions(x, y, theta, actions, obstacle_map, params, rng)
    return np.stack([x, y, theta], axis=1), collided
