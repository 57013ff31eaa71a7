"""Geodesic distance to a goal over a map's free cells, for the map-aware teacher.

A grid graph over the free cells, with 16 neighbours (the 8 king moves and the 8 knight
moves; a move may not cut an obstacle cell's corner), runs up to about 5% longer than the
exact shortest path (`common.sim.shortest_path`), plus up to a cell near the goal, which is
measured from its cell's centre. One Dijkstra from the goal's cell gives the distance field of a
whole episode; positions read it by bilinear interpolation between cell centres, so the
distance changes smoothly as a particle moves. The search (`dijkstra`, over a `GridGraph`)
and the reads (`interpolate`, `descent`) are numba kernels.

The agent never sees these distances: the geodesic teacher (`common.baselines.teacher`)
labels actions by their descent, and the report and benchmarks measure with them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from colloidnav.common.sim.maps import ObstacleMap

# (drow, dcol) moves, each with the cells it passes beside (both must be free).
_MOVES: tuple[tuple[int, int, tuple[tuple[int, int], ...]], ...] = (
    (0, 1, ()),
    (1, 0, ()),
    (1, 1, ((0, 1), (1, 0))),
    (1, -1, ((0, -1), (1, 0))),
    (1, 2, ((0, 1), (1, 1))),
    (2, 1, ((1, 0), (1, 1))),
    (1, -2, ((0, -1), (1, -1))),
    (2, -1, ((1, 0), (1, -1))),
)


_MOVE_DR = np.array([m[0] for m in _MOVES], dtype=np.int64)
_MOVE_DC = np.array([m[1] for m in _MOVES], dtype=np.int64)
_BESIDE = np.array([[b for b in m[2]] or [(0, 0), (0, 0)] for m in _MOVES], dtype=np.int64)
_BESIDE_COUNT = np.array([len(m[2]) for m in _MOVES], dtype=np.int64)


@njit(cache=True)
def _graph_bits(free: np.ndarray, move_dr: np.ndarray, move_dc: np.ndarray,
                beside: np.ndarray, beside_count: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """uint16 (rows, cols) move bits of `GridGraph` and int64 (8,) the forward moves of each
    kind: move k leaves (r, c) where it, its end and the cells it passes beside are free."""
    rows, cols = free.shape
    bits = np.zeros((rows, cols), dtype=np.uint16)
    count = np.zeros(len(move_dr), dtype=np.int64)
    for r in range(rows):
        for c in range(cols):
            if not free[r, c]:
                continue
            for k in range(len(move_dr)):
                r1, c1 = r + move_dr[k], c + move_dc[k]
                if r1 < 0 or r1 >= rows or c1 < 0 or c1 >= cols or not free[r1, c1]:
                    continue
                ok = True
                for j in range(beside_count[k]):
                    rb, cb = r + beside[k, j, 0], c + beside[k, j, 1]
                    if rb < 0 or rb >= rows or cb < 0 or cb >= cols or not free[rb, cb]:
                        ok = False
                if ok:
                    bits[r, c] |= np.uint16(1 << k)
                    bits[r1, c1] |= np.uint16(1 << (8 + k))
                    count[k] += 1
    return bits, count


@dataclass(frozen=True)
class GridGraph:
    """The grid graph over a map's free cells, as `dijkstra` reads it: which of the 16 moves
    leave each cell, where each goes and how long it is. Moves of one length form a kind;
    each kind has its own queue in the search."""

    bits: np.ndarray  # uint16 (rows, cols): bit k, move k; bit 8 + k, move k backwards
    step: np.ndarray  # int64 (16,): the move's change of row-major cell index
    length: np.ndarray  # float64 (16,)
    kind: np.ndarray  # int64 (16,): index of the move's length among the distinct lengths
    capacity: np.ndarray  # int64 (kinds,): moves of each kind in the graph, plus one

    @classmethod
    def of(cls, free: np.ndarray, cell: float = 1.0) -> GridGraph:
        """The graph of a (rows, cols) mask of free cells; symmetric: a move back is allowed
        where the move forward from its end is."""
        bits, forward = _graph_bits(np.ascontiguousarray(free, dtype=np.bool_), _MOVE_DR,
                                    _MOVE_DC, _BESIDE, _BESIDE_COUNT)
        cols = free.shape[1]
        step, length = np.zeros(16, np.int64), np.zeros(16)
        count = np.concatenate([forward, forward])
        for k, (dr, dc, _) in enumerate(_MOVES):
            step[k], step[8 + k] = dr * cols + dc, -(dr * cols + dc)
            length[k] = length[8 + k] = cell * np.hypot(dr, dc)
        lengths, kind = np.unique(length, return_inverse=True)
        capacity = np.bincount(kind, weights=count, minlength=len(lengths)).astype(np.int64) + 1
        return cls(bits, step, length, kind.astype(np.int64), capacity)


@njit(cache=True)
def dijkstra(bits: np.ndarray, step: np.ndarray, length: np.ndarray, kind: np.ndarray,
             capacity: np.ndarray, source: int) -> np.ndarray:
    """float64 (rows * cols) shortest distances from cell `source` (row-major) over a
    `GridGraph`, inf where unreachable.

    Dijkstra with one FIFO queue per move length instead of a heap: cells are settled in
    order of distance, so the keys d(u) + length enter each queue in order, and the least
    key of all is the least of the queues' heads. Each distance is the least d(u) + length
    over its settled neighbours u, in any Dijkstra, so the floats are the same as scipy's.
    """
    n = bits.size
    flat = bits.ravel()
    kinds = len(capacity)
    keys = np.empty((kinds, capacity.max()))
    cells = np.empty((kinds, capacity.max()), dtype=np.int64)
    head, tail = np.zeros(kinds, np.int64), np.zeros(kinds, np.int64)
    dist = np.full(n, np.inf)
    done = np.zeros(n, dtype=np.bool_)
    dist[source] = 0.0
    keys[0, 0], cells[0, 0], tail[0] = 0.0, source, 1
    while True:
        q = -1
        for c in range(kinds):
            if head[c] < tail[c] and (q < 0 or keys[c, head[c]] < keys[q, head[q]]):
                q = c
        if q < 0:
            return dist
        u = cells[q, head[q]]
        head[q] += 1
        if done[u]:
            continue
        done[u] = True
        du, b, k = dist[u], int(flat[u]), 0
        while b:
            if b & 1:
                v, d = u + step[k], du + length[k]
                if d < dist[v]:
                    dist[v] = d
                    c = kind[k]
                    keys[c, tail[c]], cells[c, tail[c]] = d, v
                    tail[c] += 1
            b >>= 1
            k += 1


class GoalDistance:
    """Distance fields to goals on one bounded map; `None` fields mean "use Euclidean"."""

    def __init__(self, obstacle_map: ObstacleMap) -> None:
        self.map = obstacle_map
        # Free space and periodic maps: the straight line is the answer (or close enough).
        self.euclidean = obstacle_map.unbounded or obstacle_map.periodic
        if not self.euclidean:
            g = GridGraph.of(~obstacle_map.grid, obstacle_map.cell)
            self.graph = (g.bits, g.step, g.length, g.kind, g.capacity)

    def field(self, goal_xy: np.ndarray) -> np.ndarray | None:
        """(rows, cols) distances from each cell centre to the goal's cell (inf if cut off)."""
        if self.euclidean:
            return None
        row, col, inside = self.map.cell_index(np.asarray(goal_xy, dtype=np.float64))
        if not inside or self.map.grid[row, col]:
            return None
        d = dijkstra(*self.graph, int(row) * self.map.cols + int(col))
        return d.reshape(self.map.rows, self.map.cols)


@njit(cache=True)
def _bilinear(fields: np.ndarray, k: int, cell: float, x: float, y: float) -> float:
    """The distance at (x, y) in `fields[k]`: bilinear between the finite cell centres
    around it, weighted in the order (r0, c0), (r0, c0 + 1), (r0 + 1, c0), (r0 + 1, c0 + 1);
    NaN where none is finite."""
    _, rows, cols = fields.shape
    u, v = x / cell - 0.5, y / cell - 0.5
    c0, r0 = int(np.floor(u)), int(np.floor(v))
    fu, fv = u - c0, v - r0
    total = weight_sum = 0.0
    for corner in range(4):
        r, c = r0 + corner // 2, c0 + corner % 2
        if r < 0 or r >= rows or c < 0 or c >= cols:
            continue
        d = fields[k, r, c]
        if not np.isfinite(d):
            continue
        w = (fu if corner % 2 else 1 - fu) * (fv if corner // 2 else 1 - fv)
        total += w * d
        weight_sum += w
    return total / weight_sum if weight_sum > 1e-6 else np.nan


@njit(cache=True)
def interpolate(
    fields: np.ndarray, which: np.ndarray, cell: np.ndarray, xy: np.ndarray
) -> np.ndarray:
    """float64 (n,): distance of each position `xy` to its goal, read from `fields[which]`
    (a stack of (rows, cols) fields, inf = obstacle or off the map) by bilinear
    interpolation between the finite cell centres around it; NaN where none is finite."""
    out = np.empty(len(which))
    for i in range(len(which)):
        out[i] = _bilinear(fields, which[i], cell[i], xy[i, 0], xy[i, 1])
    return out


@njit(cache=True)
def _slope(d0: float, plus: float, minus: float, h: float) -> float:
    """Central difference, else one-sided, else 0 where neither side is known."""
    g = (plus - minus) / (2 * h)
    if not np.isfinite(g):
        g = (plus - d0) / h
        if not np.isfinite(g):
            g = (d0 - minus) / h
    return g if np.isfinite(g) else 0.0


@njit(cache=True)
def _descend(fields: np.ndarray, k: int, cell: float, x: float,
             y: float) -> tuple[float, float, float]:
    """`descent` of one position in `fields[k]`: (direction x, direction y, distance)."""
    h = 0.5 * cell
    d0 = _bilinear(fields, k, h * 2, x, y)
    gx = _slope(d0, _bilinear(fields, k, h * 2, x + h, y), _bilinear(fields, k, h * 2, x - h, y),
                h)
    gy = _slope(d0, _bilinear(fields, k, h * 2, x, y + h), _bilinear(fields, k, h * 2, x, y - h),
                h)
    norm = np.hypot(gx, gy)
    if np.isfinite(d0) and norm > 1e-9:
        return -gx / norm, -gy / norm, d0
    return np.nan, np.nan, d0


@njit(cache=True)
def descent(
    fields: np.ndarray, which: np.ndarray, cell: np.ndarray, xy: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """float64 (n, 2) unit vectors of steepest descent of the interpolated distance at `xy`
    (central differences half a cell wide, one-sided beside obstacles), and float64 (n,) the
    distance there; NaN where unknown."""
    n = len(which)
    out, distance = np.empty((n, 2)), np.empty(n)
    for i in range(n):
        out[i, 0], out[i, 1], distance[i] = _descend(fields, which[i], cell[i], xy[i, 0],
                                                     xy[i, 1])
    return out, distance


@njit(cache=True)
def _episode_descent(fields: np.ndarray, cell: np.ndarray, known: np.ndarray,
                     straight: np.ndarray, xy: np.ndarray,
                     goals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`EpisodeDistances.descent`: particle i reads fields[i] where `known`, the straight
    line to its goal where `straight`, and NaN elsewhere."""
    n = len(known)
    out, distance = np.full((n, 2), np.nan), np.full(n, np.nan)
    for i in range(n):
        if straight[i]:
            ox, oy = goals[i, 0] - xy[i, 0], goals[i, 1] - xy[i, 1]
            norm = max(np.hypot(ox, oy), 1e-9)
            out[i, 0], out[i, 1], distance[i] = ox / norm, oy / norm, norm
        elif known[i]:
            out[i, 0], out[i, 1], distance[i] = _descend(fields, i, cell[i], xy[i, 0], xy[i, 1])
    return out, distance


class EpisodeDistances:
    """Per-particle distance fields of a vector env, refreshed when an episode changes.

    `maps` is the env's own list: a map it replaces (fresh procedural maps) gets a new
    solver the next time an episode starts on it.
    """

    def __init__(self, maps: list[ObstacleMap], num_envs: int) -> None:
        self.maps = maps
        self._solvers: dict[int, tuple[ObstacleMap, GoalDistance]] = {}
        self.fields = np.full((num_envs, 1, 1), np.inf, dtype=np.float32)
        self.known = np.zeros(num_envs, dtype=bool)  # False: Euclidean
        self.open = np.zeros(num_envs, dtype=bool)  # free space: the straight line is exact
        self.cell = np.ones(num_envs)
        self.episode = np.full(num_envs, -1, dtype=np.int64)

    def _solver(self, index: int) -> GoalDistance:
        m = self.maps[index]
        cached = self._solvers.get(index)
        if cached is None or cached[0] is not m:
            cached = (m, GoalDistance(m))
            self._solvers[index] = cached
        return cached[1]

    def refresh(self, episode_ids: np.ndarray, map_index: np.ndarray, goals: np.ndarray) -> None:
        for i in np.flatnonzero(episode_ids.astype(np.int64) != self.episode):
            field = self._solver(int(map_index[i])).field(goals[i])
            self.known[i] = field is not None
            self.open[i] = self.maps[int(map_index[i])].unbounded
            self.cell[i] = self.maps[int(map_index[i])].cell
            if field is not None:
                rows = max(self.fields.shape[1], field.shape[0])
                cols = max(self.fields.shape[2], field.shape[1])
                if (rows, cols) != self.fields.shape[1:]:  # a larger map: grow the stack
                    grown = np.full((len(self.fields), rows, cols), np.inf, dtype=np.float32)
                    grown[:, : self.fields.shape[1], : self.fields.shape[2]] = self.fields
                    self.fields = grown
                self.fields[i] = np.inf
                self.fields[i, : field.shape[0], : field.shape[1]] = field
            self.episode[i] = episode_ids[i]

    def descent(self, xy: np.ndarray, goals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n, 2) unit vectors of steepest descent towards each particle's goal and (n,) the
        distance to it: geodesic on bounded maps, the straight line in free space; NaN on
        periodic maps and where no free cell is near."""
        return _episode_descent(self.fields, self.cell, self.known, self.open, xy, goals)
