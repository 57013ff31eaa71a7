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

from common.baselines.teacher import (
    FixedCone,
    FreeSpaceMDPCone,
    GeodesicPolicy,
    cone_or_straight,
)
from common.params import SENSOR_WIDTH
from common.sim.geodesic import GridGraph, descent, dijkstra
from common.sim.maps import ObstacleMap
from common.sim.memory import paint_kernel
from common.sim.sensing import render_images


class ExplorerPolicy:
    """The geodesic cone on each particle's remembered map (unseen cells free); a
    `common.baselines.policies.Policy` for one bounded, non-periodic map."""

    needs_image = False

    def __init__(self, obstacle_map: ObstacleMap, cone: FixedCone | FreeSpaceMDPCone,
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
                 cone: FixedCone | FreeSpaceMDPCone) -> ExplorerPolicy | GeodesicPolicy:
    """The explorer on a bounded map; in free space (nothing to see) and on periodic maps
    the geodesic teacher, which takes the straight line there."""
    if obstacle_map.unbounded or obstacle_map.periodic:
        return GeodesicPolicy(obstacle_map, cone)
    return ExplorerPolicy(obstacle_map, cone)


REPLAN_SLACK = 2.0
"""Cells (of the map's size) by which a remembered cell may lie off the particle's planned
way and still make `ExplorerDistances` replan."""


@njit(cache=True)
def _on_the_way(memory: np.ndarray, fields: np.ndarray, shape: np.ndarray, cell: np.ndarray,
                xy: np.ndarray, rows: np.ndarray, slack: float) -> np.ndarray:
    """bool (len(rows),): whether particle rows[k] at xy[k] remembers an obstacle cell that
    its field still plans through (finite there) within `slack` cells of its way to the
    goal: d(c) + |c - p| <= d(p) + slack cell. Only then can its descent change."""
    out = np.zeros(len(rows), dtype=np.bool_)
    for k in range(len(rows)):
        i, h = rows[k], cell[rows[k]]
        nr, nc = shape[i, 0], shape[i, 1]
        pr = min(max(int(np.floor(xy[k, 1] / h)), 0), nr - 1)
        pc = min(max(int(np.floor(xy[k, 0] / h)), 0), nc - 1)
        here = fields[i, pr, pc]
        if not np.isfinite(here):
            out[k] = True
            continue
        bound = here + slack * h
        for r in range(nr):
            for c in range(nc):
                if memory[i, r, c] and fields[i, r, c] < bound:
                    dx, dy = (c + 0.5) * h - xy[k, 0], (r + 0.5) * h - xy[k, 1]
                    if fields[i, r, c] + np.sqrt(dx * dx + dy * dy) <= bound:
                        out[k] = True
                        break
            if out[k]:
                break
    return out


class ExplorerDistances:
    """The explorer's fields for the particles of a vector env, as the actors' teacher
    (`actor.teacher = explorer`): each particle remembers the obstacle cells its own views
    have shown it this episode, and its field is replanned on that memory (unseen cells
    free) whenever a view adds a cell. A teacher that knows no more of the map than what
    the particle has seen, so an agent that remembers its views can do as it does.

    `refresh` starts the memory of particles whose episode changed; `see` adds their views;
    `descent` reads the fields as `EpisodeDistances.descent` does: the straight line in free
    space, NaN on periodic maps.
    """

    def __init__(self, maps: list[ObstacleMap], num_envs: int) -> None:
        self.maps = maps
        self.memory = np.zeros((num_envs, 1, 1), dtype=np.bool_)
        self.fields = np.full((num_envs, 1, 1), np.inf, dtype=np.float32)
        self.shape = np.ones((num_envs, 2), dtype=np.int64)  # each particle's map (rows, cols)
        self.cell = np.ones(num_envs)
        self.bounded = np.zeros(num_envs, dtype=bool)  # the explorer plans here
        self.open = np.zeros(num_envs, dtype=bool)  # free space: the straight line
        self.goal = np.zeros((num_envs, 2))
        self.episode = np.full(num_envs, -1, dtype=np.int64)
        self._origin = np.zeros((num_envs, 2))
        self.pending = np.zeros(num_envs, dtype=bool)  # remembers cells its field ignores
        self.replans = 0

    def _grow(self, rows: int, cols: int) -> None:
        if rows <= self.memory.shape[1] and cols <= self.memory.shape[2]:
            return
        rows, cols = max(rows, self.memory.shape[1]), max(cols, self.memory.shape[2])
        n = len(self.memory)
        self.memory = np.zeros((n, rows, cols), dtype=np.bool_)
        self.fields = np.full((n, rows, cols), np.inf, dtype=np.float32)
        self.episode[:] = -1  # every memory starts again

    def refresh(self, episode_ids: np.ndarray, map_index: np.ndarray, goals: np.ndarray) -> None:
        """Forget the particles whose episode changed: their new episode has seen nothing."""
        for i in np.flatnonzero(episode_ids.astype(np.int64) != self.episode):
            m = self.maps[int(map_index[i])]
            self.open[i] = m.unbounded
            self.bounded[i] = not (m.unbounded or m.periodic)
            self.cell[i] = m.cell
            self.goal[i] = goals[i]
            if self.bounded[i]:
                self._grow(m.rows, m.cols)
                self.shape[i] = (m.rows, m.cols)
                self.memory[i] = False
                self._plan(int(i))
            self.episode[i] = episode_ids[i]

    def _plan(self, i: int) -> None:
        rows, cols = self.shape[i]
        cell = float(self.cell[i])
        free = ~self.memory[i, :rows, :cols]
        graph = GridGraph.of(free, cell)
        row = min(max(int(np.floor(self.goal[i, 1] / cell)), 0), rows - 1)
        col = min(max(int(np.floor(self.goal[i, 0] / cell)), 0), cols - 1)
        d = dijkstra(graph.bits, graph.step, graph.length, graph.kind, graph.capacity,
                     row * cols + col)
        self.fields[i] = np.inf
        self.fields[i, :rows, :cols] = d.reshape(rows, cols)
        self.pending[i] = False
        self.replans += 1

    def see(self, image: np.ndarray, pose: np.ndarray) -> None:
        """Remember the obstacle pixels (bit 0) of each particle's view `image` (n, W, W),
        rendered at `pose` (n, 3), and replan the fields that gained a cell."""
        rows = np.flatnonzero(self.bounded)
        if rows.size == 0:
            return
        pose = np.asarray(pose, dtype=np.float64)[rows]
        x, y, theta = (np.ascontiguousarray(pose[:, k]) for k in range(3))
        changed = np.zeros(rows.size, dtype=np.bool_)
        view = np.ascontiguousarray(image[rows])
        for cell in np.unique(self.cell[rows]):
            sel = self.cell[rows] == cell
            gained = np.zeros(int(sel.sum()), dtype=np.bool_)
            paint_kernel(view[sel], x[sel], y[sel], theta[sel], self.memory, self._origin,
                         rows[sel], 1.0 / float(cell), gained)
            changed[sel] = gained
        stale = rows[changed | self.pending[rows]]
        self.pending[stale] = True
        for i in stale[_on_the_way(self.memory, self.fields, self.shape, self.cell, pose[:, :2]
                                   [np.searchsorted(rows, stale)], stale, REPLAN_SLACK)]:
            self._plan(int(i))

    def descent(self, xy: np.ndarray, goals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n, 2) unit vectors of steepest descent of each particle's remembered-map field
        and (n,) the distance there; the straight line in free space, NaN elsewhere."""
        n = len(xy)
        direction, distance = np.full((n, 2), np.nan), np.full(n, np.nan)
        rows = np.flatnonzero(self.bounded)
        if rows.size:
            direction[rows], distance[rows] = descent(self.fields, rows, self.cell[rows],
                                                      xy[rows])
        if self.open.any():
            offset = goals[self.open] - xy[self.open]
            norm = np.maximum(np.hypot(offset[:, 0], offset[:, 1]), 1e-9)
            direction[self.open] = offset / norm[:, None]
            distance[self.open] = norm
        return direction, distance
