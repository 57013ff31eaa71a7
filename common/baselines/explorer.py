"""The explorer: the geodesic teacher on the map as far as the particle has seen it.

A reference for what memory could buy an agent that sees only its own view. It starts each
episode knowing nothing of the map; after every step it adds the obstacle cells its
body-frame view showed (the very pixels `common.sim.sensing.render_images` samples) to its
memory, and follows the geodesic teacher's cone on the distance field of that memory, with
every cell it has not seen taken as free. That is the optimistic planner of navigation in
unknown terrain: it walks into a pocket it cannot see the end of, remembers the walls once
seen, and never goes back in.

It needs the world pose to place what it sees, and perfect memory: more than a learned agent
has. A map-free agent with the same view and memory cannot know more of the map than it does,
so its <T> is a fair yardstick for an agent with memory, where the geodesic teacher (the whole
map) is the ceiling for one without.

It keeps one memory per particle of an episode batch: `run_episodes` calls `start(n)` before
the first step and `focus(rows)` before each, naming the particles still running.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from colloidnav.common.baselines.teacher import FreeSpaceMDPCone, GeodesicPolicy, cone_or_straight
from colloidnav.common.params import SENSOR_WIDTH
from colloidnav.common.sim.geodesic import GridGraph, descent, dijkstra
from colloidnav.common.sim.maps import ObstacleMap
from colloidnav.common.sim.proxy import paint_view
from colloidnav.common.sim.sensing import render_images


@njit(cache=True)
def paint_kernel(image, x, y, theta, canvas, origin, rows, inv_cell, changed):
    """Obstacle pixels (bit 0) of image p, rendered at pose (x, y, theta)[p], into the
    (H, W) canvas rows[p] of `canvas` (cells 1 / inv_cell a wide, in canvas cells from
    origin[rows[p]]); changed[p] is set where a cell was new."""
    for p in range(image.shape[0]):
        q = rows[p]
        if paint_view(image, p, x[p], y[p], theta[p], canvas, q, inv_cell, origin[q, 0],
                      origin[q, 1]):
            changed[p] = True


class ExplorerPolicy:
    """The geodesic cone on each particle's remembered map (unseen cells free); a
    `common.baselines.policies.Policy` for one bounded, non-periodic map."""

    needs_image = False

    def __init__(self, obstacle_map: ObstacleMap, cone: FreeSpaceMDPCone,
                 width: int = SENSOR_WIDTH) -> None:
        if obstacle_map.unbounded or obstacle_map.periodic:
            raise ValueError("the explorer plans on bounded, non-periodic maps only")
        self.map = obstacle_map
        self.cone = cone
        self.width = int(width)
        self.rows = np.zeros(0, dtype=np.int64)
        self.start(0)

    def start(self, n: int) -> None:
        """Forget everything: n fresh episodes."""
        shape = (n, self.map.rows, self.map.cols)
        self.memory = np.zeros(shape, dtype=np.bool_)
        self.fields = np.full(shape, np.inf, dtype=np.float32)
        self.planned = np.zeros(n, dtype=bool)
        self._origin = np.zeros((n, 2))
        self.replans = 0

    def focus(self, rows: np.ndarray) -> None:
        """The episodes (rows of `start`'s batch) the next call's particles belong to."""
        self.rows = np.asarray(rows, dtype=np.int64)

    def _plan(self, i: int, goal: np.ndarray) -> None:
        g = GridGraph.of(~self.memory[i], self.map.cell)
        row, col, _ = self.map.cell_index(goal)
        source = int(row) * self.map.cols + int(col)
        d = dijkstra(g.bits, g.step, g.length, g.kind, g.capacity, source)
        self.fields[i] = d.reshape(self.map.rows, self.map.cols)
        self.planned[i] = True
        self.replans += 1

    def __call__(
        self, observation: dict[str, np.ndarray], pose: np.ndarray, goal: np.ndarray
    ) -> np.ndarray:
        pose = np.ascontiguousarray(pose, dtype=np.float64)
        goal = np.asarray(goal, dtype=np.float64)
        if len(self.rows) != len(pose):
            raise ValueError("call focus(rows) with one row per particle before each step")
        changed = ~self.planned[self.rows]
        x, y, theta = (np.ascontiguousarray(pose[:, k]) for k in range(3))
        image = render_images(self.map, x, y, theta, self.width)
        # the map's own cells are the canvas, as the view samples them
        paint_kernel(image, x, y, theta, self.memory, self._origin, self.rows,
                     1.0 / self.map.cell, changed)
        for p in np.flatnonzero(changed):
            self._plan(int(self.rows[p]), goal[p])
        cell = np.full(len(pose), self.map.cell)
        direction, distance = descent(self.fields, self.rows, cell, pose[:, :2])
        return cone_or_straight(self.cone, pose, goal, direction, distance)


def explorer_for(obstacle_map: ObstacleMap,
                 cone: FreeSpaceMDPCone) -> ExplorerPolicy | GeodesicPolicy:
    """The explorer on a bounded map; in free space (nothing to see) and on periodic maps
    the geodesic teacher, which takes the straight line there."""
    if obstacle_map.unbounded or obstacle_map.periodic:
        return GeodesicPolicy(obstacle_map, cone)
    return ExplorerPolicy(obstacle_map, cone)
