"""Map-aware teachers: the action a planner that knows the map would take.

A teacher is privileged: it reads the map and the world pose, which the agent never sees.
Actors label transitions with its action (`teacher_action`, for the learner's large-margin
loss) and act by it in a share of episodes; the agent's network still reads only its own
view and the body-frame target.

`geodesic`: ON when the heading lies within the free-space MDP's cone (`FreeSpaceMDPCone`)
about the steepest descent of the geodesic distance to the goal (`common.sim.geodesic`),
else OFF to let rotational diffusion turn the particle. One Dijkstra per episode; a step
costs five field look-ups per particle. In free space the descent is the straight line to
the goal; on periodic maps, which have no distance field, it gives no label.

`proxy`: ON when the heading lies within the cone about the direction to the proxy target
planned on what the particle has seen (`common.sim.proxy`, env.proxy=seen), at the distance
to that point. It knows only what the agent could know: it labels every step, free space
included.

`mdp`: the MDP planner's policy for a bank of targets (`MDPBankPolicy`), planned per map and
target and cached on disk. It is a reference for `colloidnav bench teacher`: planning takes
seconds per target, too slow for maps drawn fresh every few episodes.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
from pathlib import Path

import numpy as np

from colloidnav.common.choices import TEACHERS  # noqa: F401  (actor.teacher's choices, re-exported)
from colloidnav.common.params import PhysicsParams
from colloidnav.common.sim.geodesic import GoalDistance, descent
from colloidnav.common.sim.maps import ObstacleMap
from colloidnav.common.wire.protocol import NO_LABEL

FREE_SPACE_CONE = (
    (2.0, 41.2), (4.0, 42.2), (6.0, 47.0), (8.0, 50.9), (10.0, 54.2), (12.0, 59.1),
    (14.0, 62.0), (16.0, 64.1), (18.0, 66.6), (20.0, 68.2), (22.0, 70.0), (25.0, 72.3),
    (28.0, 74.3), (30.0, 75.3), (33.0, 76.4), (37.0, 77.5),
)
"""(distance a, half-angle degrees) of the free-space MDP's ON region: at each distance to the
target, pi times the share of orientations the MDP switches ON (its ON set is a cone about the
target direction). Planned by `common.baselines.mdp.solve_map` on an empty 81 x 81 a box,
target at the centre, 16 orientation bins, default physics; `free_space_cone` re-derives it."""


def free_space_cone(policy: np.ndarray, target: np.ndarray,
                    distances: np.ndarray) -> list[tuple[float, float]]:
    """(distance, half-angle degrees) at each of `distances` (1 a bands) from an MDP policy
    (rows, cols, bins) planned on an empty box: how FREE_SPACE_CONE is made."""
    rows, cols, _ = policy.shape
    ys, xs = np.mgrid[0:rows, 0:cols] + 0.5
    d = np.hypot(target[0] - xs, target[1] - ys)
    out = []
    for dist in distances:
        band = (d >= dist - 0.5) & (d < dist + 0.5)
        out.append((float(dist), round(math.degrees(math.pi * float(policy[band].mean())), 1)))
    return out


class FreeSpaceMDPCone:
    """ON within the free-space MDP's half-angle at the (geodesic) distance to the goal
    (FREE_SPACE_CONE, interpolated, held at its ends): narrow near the target, wide far from
    it. In free space it is the MDP's own policy, so free space is labelled too."""

    def __init__(self, table: tuple[tuple[float, float], ...] = FREE_SPACE_CONE) -> None:
        self.d = np.array([row[0] for row in table])
        self.angle = np.radians([row[1] for row in table])

    def half_angle(self, distance: np.ndarray) -> np.ndarray:
        return np.interp(np.nan_to_num(distance, nan=0.0), self.d, self.angle)


def cone_actions(heading: np.ndarray, direction: np.ndarray,
                 angle: float | np.ndarray) -> np.ndarray:
    """uint8 (n,): 1 (ON) where the heading angle lies within `angle` (radians, one or one
    per row) of the unit vector `direction`, 0 (OFF) elsewhere, NO_LABEL where the direction
    is NaN."""
    cos = np.cos(heading) * direction[:, 0] + np.sin(heading) * direction[:, 1]
    out = np.where(cos >= np.cos(angle), 1, 0).astype(np.uint8)
    out[~np.isfinite(direction[:, 0])] = NO_LABEL
    return out


def teacher_actions(cone: FreeSpaceMDPCone, heading: np.ndarray,
                    direction: np.ndarray, distance: np.ndarray) -> np.ndarray:
    """The geodesic teacher's uint8 actions: `cone_actions` with the cone's half-angle at each
    distance."""
    return cone_actions(heading, direction, cone.half_angle(distance))


def cone_or_straight(cone: FreeSpaceMDPCone, pose: np.ndarray, goal: np.ndarray,
                     direction: np.ndarray, distance: np.ndarray) -> np.ndarray:
    """int64 (n,) actions of the cone about `direction` (n, 2) at `distance` (n,) for poses
    (n, 3); rows without a direction (NaN) take the straight line to their goal (n, 2), so
    the cone acts everywhere. `direction` and `distance` are filled in place."""
    straight = goal - pose[:, :2]
    norm = np.maximum(np.hypot(straight[:, 0], straight[:, 1]), 1e-9)
    unknown = ~np.isfinite(direction[:, 0])
    direction[unknown] = straight[unknown] / norm[unknown, None]
    distance[unknown] = norm[unknown]
    return cone_actions(pose[:, 2], direction, cone.half_angle(distance)).astype(np.int64)


def proxy_cone_actions(cone: FreeSpaceMDPCone, pose: np.ndarray,
                       proxy: np.ndarray) -> np.ndarray:
    """uint8 (n,): the `proxy` teacher's actions for poses (n, 3) heading for world proxy
    points (n, 2): the cone about the direction to each point at the distance to it."""
    offset = np.asarray(proxy, dtype=np.float64) - pose[:, :2]
    distance = np.hypot(offset[:, 0], offset[:, 1])
    direction = offset / np.maximum(distance, 1e-9)[:, None]
    return cone_actions(pose[:, 2], direction, cone.half_angle(distance))


class ProxyConePolicy:
    """The `proxy` teacher as a policy (`common.baselines.policies.Policy`): the cone about
    the direction to the seen proxy, which `run_episodes` plans because of `proxy`."""

    needs_image = False
    proxy = "seen"

    def __init__(self, cone: FreeSpaceMDPCone) -> None:
        self.cone = cone

    def __call__(
        self, observation: dict[str, np.ndarray], pose: np.ndarray, goal: np.ndarray
    ) -> np.ndarray:
        pose = np.asarray(pose, dtype=np.float64)
        return proxy_cone_actions(self.cone, pose, observation["proxy"]).astype(np.int64)


class GeodesicPolicy:
    """The geodesic teacher as a `common.baselines.policies.Policy`, for benchmarks and the report.

    Fields are planned once per distinct goal and kept; positions with no field (free space,
    periodic maps, a goal in an obstacle) fall back to the straight line to the goal.
    """

    needs_image = False

    def __init__(self, obstacle_map: ObstacleMap,
                 cone: FreeSpaceMDPCone | None = None) -> None:
        self.map = obstacle_map
        self.cone = cone or FreeSpaceMDPCone()
        self.solver = GoalDistance(obstacle_map)
        self._index: dict[tuple[float, float], int] = {}
        self._fields: list[np.ndarray] = []
        self._stack = np.full((1, 1, 1), np.inf, dtype=np.float32)

    def _which(self, goal: np.ndarray) -> np.ndarray:
        which = np.empty(len(goal), dtype=np.int64)
        grew = False
        for i, g in enumerate(goal):
            key = (float(g[0]), float(g[1]))
            if key not in self._index:
                field = self.solver.field(g)
                self._index[key] = len(self._fields) if field is not None else -1
                if field is not None:
                    self._fields.append(field.astype(np.float32))
                    grew = True
            which[i] = self._index[key]
        if grew:
            self._stack = np.stack(self._fields)
        return which

    def __call__(
        self, observation: dict[str, np.ndarray], pose: np.ndarray, goal: np.ndarray
    ) -> np.ndarray:
        pose = np.asarray(pose, dtype=np.float64)
        goal = np.asarray(goal, dtype=np.float64)
        which = self._which(goal)
        direction = np.full((len(pose), 2), np.nan)
        distance = np.full(len(pose), np.nan)
        known = which >= 0
        if known.any():
            cell = np.full(int(known.sum()), self.map.cell)
            direction[known], distance[known] = descent(self._stack, which[known], cell,
                                                        pose[known, :2])
        return cone_or_straight(self.cone, pose, goal, direction, distance)


def mdp_cache_dir() -> Path:
    """Where MDP plans are kept: $COLLOIDNAV_CACHE or $XDG_CACHE_HOME/colloidnav, + /mdp."""
    root = os.environ.get("COLLOIDNAV_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "colloidnav"
    )
    return Path(root) / "mdp"


class MDPBankPolicy:
    """The MDP planner's policy (`common.baselines.mdp`) for a bank of targets on one map.

    Each target is planned once (about 15 s on an 80 x 80 a map) and the plan cached on disk
    under a key of the map's grid, the target and the physics, so a second run loads it in
    milliseconds. Goals outside the bank raise ValueError: the MDP only knows its targets.
    """

    needs_image = False

    def __init__(self, obstacle_map: ObstacleMap, targets: np.ndarray, params: PhysicsParams,
                 cache_dir: Path | None = None) -> None:
        from colloidnav.common.baselines.mdp import MDPPolicy, MDPResult, solve_map

        cache = cache_dir or mdp_cache_dir()
        cache.mkdir(parents=True, exist_ok=True)
        self.plans: dict[tuple[float, float], MDPPolicy] = {}
        self.planned = 0
        for target in np.asarray(targets, dtype=np.float64).reshape(-1, 2):
            key = hashlib.sha1(
                obstacle_map.grid.tobytes() + repr((obstacle_map.grid.shape, obstacle_map.cell,
                                                    obstacle_map.periodic, target.tolist(),
                                                    dataclasses.asdict(params))).encode()
            ).hexdigest()[:20]
            path = cache / f"{key}.npz"
            if path.exists():
                result = MDPResult.load(path)
            else:
                result = solve_map(obstacle_map, (float(target[0]), float(target[1])), params)
                tmp = path.with_suffix(".tmp.npz")
                result.save(tmp)
                os.replace(tmp, path)
                self.planned += 1
            self.plans[(float(target[0]), float(target[1]))] = MDPPolicy(result)

    def __call__(
        self, observation: dict[str, np.ndarray], pose: np.ndarray, goal: np.ndarray
    ) -> np.ndarray:
        pose = np.asarray(pose, dtype=np.float64)
        goal = np.asarray(goal, dtype=np.float64)
        out = np.zeros(len(pose), dtype=np.int64)
        keys = [(float(g[0]), float(g[1])) for g in goal]
        for key in set(keys):
            if key not in self.plans:
                raise ValueError(f"target {key} is not in this MDP's bank")
            rows = np.array([k == key for k in keys])
            out[rows] = self.plans[key]({}, pose[rows], goal[rows])  # reads pose only
        return out
