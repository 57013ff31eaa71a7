"""L_s: the Euclidean shortest path of a point around the obstacle cells of a map.

Exact any-angle search: a visibility graph over the convex corners of the obstacle cells
(vertices with exactly one obstacle cell among the four around them), with an exact
segment-versus-grid line-of-sight test, then Dijkstra. Shortest paths are taut strings, so
they bend only at convex corners, and only edges that stay tangent to the obstacle at both
ends are kept.

Semantics of "blocked" for a segment: it may run along obstacle boundaries but not through a
cell's interior, not between two obstacle cells that share an edge, and not through a
pinch point where two obstacle cells touch diagonally (the same 4-connectivity as the map's
free regions). Off a bounded map counts as obstacle.

Periodic maps are unrolled over the box spanned by start and goal, widened by 10 cells plus a
quarter of their distance on every side, and that box is treated as bounded; a shorter detour
that leaves the box is not found (on lattices with open channels none is needed).

`clearance` > 0 approximates the path of a disc of that radius: cells whose centre lies
closer than `clearance` to an obstacle cell become obstacle first (the path may still pass
up to half a cell closer than `clearance` along the new boundary).
"""

from __future__ import annotations

import hashlib
import math
from collections import OrderedDict

import numba
import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from colloidnav.common.sim.maps import ObstacleMap, free_components

_EPS = 1e-9
PERIODIC_MARGIN_CELLS = 10.0
_GRAPH_CACHE: OrderedDict[bytes, tuple[np.ndarray, np.ndarray, np.ndarray]] = OrderedDict()
_GRAPH_CACHE_SIZE = 8


@numba.njit(cache=True)
def _cell_blocked(grid: np.ndarray, row: int, col: int) -> bool:
    if row < 0 or col < 0 or row >= grid.shape[0] or col >= grid.shape[1]:
        return True
    return grid[row, col]


@numba.njit(cache=True)
def _is_int(v: float) -> bool:
    return abs(v - np.floor(v + 0.5)) < _EPS


@numba.njit(cache=True)
def _point_blocked(grid: np.ndarray, x: float, y: float) -> bool:
    """A point of a segment's interior: blocked if inside an obstacle cell, or on a grid line
    with obstacle on both sides (a vertex uses the pinch rule instead)."""
    on_x, on_y = _is_int(x), _is_int(y)
    if on_x and on_y:
        vx, vy = int(np.floor(x + 0.5)), int(np.floor(y + 0.5))
        ne = _cell_blocked(grid, vy, vx)
        nw = _cell_blocked(grid, vy, vx - 1)
        sw = _cell_blocked(grid, vy - 1, vx - 1)
        se = _cell_blocked(grid, vy - 1, vx)
        return (ne and sw) or (nw and se) or (ne and nw and se and sw)
    if on_x:
        vx, row = int(np.floor(x + 0.5)), int(np.floor(y))
        return _cell_blocked(grid, row, vx - 1) and _cell_blocked(grid, row, vx)
    if on_y:
        vy, col = int(np.floor(y + 0.5)), int(np.floor(x))
        return _cell_blocked(grid, vy - 1, col) and _cell_blocked(grid, vy, col)
    return _cell_blocked(grid, int(np.floor(y)), int(np.floor(x)))


@numba.njit(cache=True)
def _first_crossing(v0: float, dv: float) -> tuple[float, float]:
    """The next grid line strictly past v0 along dv and its segment parameter t."""
    if abs(dv) <= _EPS:
        return 0.0, np.inf
    k = np.floor(v0) + 1.0 if dv > 0 else np.ceil(v0) - 1.0
    return k, (k - v0) / dv


@numba.njit(cache=True)
def _visible(grid: np.ndarray, x0: float, y0: float, x1: float, y1: float) -> bool:
    """Exact line of sight between two points in grid units (cell = 1).

    Walks the grid-line crossings in order (no allocation): the open piece between two
    crossings lies in one cell (or on one grid line), so its midpoint decides it; each
    crossing point itself is checked for edges and pinches.
    """
    dx, dy = x1 - x0, y1 - y0
    kx, tx = _first_crossing(x0, dx)
    ky, ty = _first_crossing(y0, dy)
    prev = 0.0
    while True:
        t = min(tx, ty, 1.0)
        if t - prev > 1e-12:
            tm = 0.5 * (prev + t)
            if _point_blocked(grid, x0 + tm * dx, y0 + tm * dy):
                return False
        if t >= 1.0:
            return True
        if _point_blocked(grid, x0 + t * dx, y0 + t * dy):
            return False
        if tx <= t:
            kx += 1.0 if dx > 0 else -1.0
            tx = (kx - x0) / dx
        if ty <= t:
            ky += 1.0 if dy > 0 else -1.0
            ty = (ky - y0) / dy
        prev = t


@numba.njit(cache=True)
def _taut(qx: int, qy: int, dx: float, dy: float) -> bool:
    """A segment with direction (dx, dy) through a convex corner whose obstacle cell lies in
    quadrant (qx, qy) keeps that cell on one side (neither d nor -d points into it)."""
    return (dx * qx) * (dy * qy) <= 0.0


@numba.njit(cache=True)
def _corner_edges(
    grid: np.ndarray, corners: np.ndarray, quad: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = corners.shape[0]
    ii = []
    jj = []
    ww = []
    for i in range(n):
        xi, yi = corners[i, 0], corners[i, 1]
        for j in range(i + 1, n):
            dx, dy = corners[j, 0] - xi, corners[j, 1] - yi
            if not _taut(quad[i, 0], quad[i, 1], dx, dy):
                continue
            if not _taut(quad[j, 0], quad[j, 1], dx, dy):
                continue
            if _visible(grid, xi, yi, corners[j, 0], corners[j, 1]):
                ii.append(i)
                jj.append(j)
                ww.append(math.sqrt(dx * dx + dy * dy))
    return np.array(ii, dtype=np.int64), np.array(jj, dtype=np.int64), np.array(ww)


@numba.njit(cache=True)
def _point_edges(
    grid: np.ndarray, corners: np.ndarray, quad: np.ndarray, px: float, py: float
) -> tuple[np.ndarray, np.ndarray]:
    idx = []
    ww = []
    for j in range(corners.shape[0]):
        dx, dy = corners[j, 0] - px, corners[j, 1] - py
        if not _taut(quad[j, 0], quad[j, 1], dx, dy):
            continue
        if _visible(grid, px, py, corners[j, 0], corners[j, 1]):
            idx.append(j)
            ww.append(math.sqrt(dx * dx + dy * dy))
    return np.array(idx, dtype=np.int64), np.array(ww)


def convex_corners(grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lattice vertices (K, 2) float as (x, y) in grid units with exactly one obstacle cell
    among their four, and that cell's quadrant (K, 2) int in {-1, +1}."""
    padded = np.pad(np.asarray(grid, dtype=bool), 1, constant_values=True)
    # vertex (x, y) sits between cells (y-1, x-1) sw, (y-1, x) se, (y, x-1) nw, (y, x) ne
    sw, se = padded[:-1, :-1], padded[:-1, 1:]
    nw, ne = padded[1:, :-1], padded[1:, 1:]
    count = sw.astype(np.int8) + se + nw + ne
    vy, vx = np.nonzero(count == 1)
    qx = np.where(se[vy, vx] | ne[vy, vx], 1, -1)
    qy = np.where(nw[vy, vx] | ne[vy, vx], 1, -1)
    return np.stack([vx, vy], axis=1).astype(np.float64), np.stack([qx, qy], axis=1)


def _inflate(grid: np.ndarray, clearance_cells: float) -> np.ndarray:
    """Block every cell whose centre lies closer than `clearance_cells` to an obstacle cell."""
    if clearance_cells <= 0:
        return grid
    r = math.ceil(clearance_cells + 0.5)
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    gap = np.hypot(np.maximum(np.abs(xx) - 0.5, 0), np.maximum(np.abs(yy) - 0.5, 0))
    return ndimage.binary_dilation(grid, structure=gap < clearance_cells)


def _corner_graph(grid: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Corners, quadrants and a symmetric CSR-ready edge list, cached per grid."""
    key = hashlib.sha1(np.packbits(grid).tobytes() + str(grid.shape).encode()).digest()
    hit = _GRAPH_CACHE.get(key)
    if hit is not None:
        _GRAPH_CACHE.move_to_end(key)
        return hit
    corners, quad = convex_corners(grid)
    ii, jj, ww = _corner_edges(grid, corners, quad)
    edges = np.stack([ii, jj]).astype(np.int64) if len(ii) else np.zeros((2, 0), np.int64)
    value = (corners, quad, np.vstack([edges, ww[None, :]]) if len(ii) else np.zeros((3, 0)))
    _GRAPH_CACHE[key] = value
    while len(_GRAPH_CACHE) > _GRAPH_CACHE_SIZE:
        _GRAPH_CACHE.popitem(last=False)
    return value


def _search_grid(
    obstacle_map: ObstacleMap, start: np.ndarray, goal: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The grid to search and its origin (x, y) in map units.

    A periodic map is unrolled over the box spanned by start and goal, widened on every side
    by PERIODIC_MARGIN_CELLS plus a quarter of their distance; the box counts as bounded.
    """
    if not obstacle_map.periodic:
        return obstacle_map.grid, np.zeros(2)
    cell = obstacle_map.cell
    margin = PERIODIC_MARGIN_CELLS + 0.25 * float(np.hypot(*(goal - start))) / cell
    lo = np.floor(np.minimum(start, goal) / cell - margin).astype(np.int64)
    hi = np.ceil(np.maximum(start, goal) / cell + margin).astype(np.int64)
    rows = np.arange(lo[1], hi[1]) % obstacle_map.rows
    cols = np.arange(lo[0], hi[0]) % obstacle_map.cols
    return obstacle_map.grid[np.ix_(rows, cols)], lo * cell


def shortest_path(
    obstacle_map: ObstacleMap,
    start_xy: np.ndarray,
    goal_xy: np.ndarray,
    clearance: float = 0.0,
) -> tuple[float, np.ndarray]:
    """Length and polyline (K, 2) of the shortest obstacle-avoiding path of a point.

    Returns (inf, empty (0, 2)) when the goal cannot be reached or either end is blocked.
    """
    start = np.asarray(start_xy, dtype=np.float64).reshape(2)
    goal = np.asarray(goal_xy, dtype=np.float64).reshape(2)
    unreachable = (math.inf, np.zeros((0, 2)))
    if obstacle_map.unbounded:
        return float(np.hypot(*(goal - start))), np.stack([start, goal])
    grid, origin = _search_grid(obstacle_map, start, goal)
    cell = obstacle_map.cell
    grid = np.ascontiguousarray(_inflate(grid, clearance / cell))
    s = (start - origin) / cell
    g = (goal - origin) / cell
    probe = ObstacleMap(grid)
    if probe.blocked(np.stack([s, g])).any():
        return unreachable
    labels, _ = free_components(grid)
    (sr, gr), (sc, gc) = np.floor([s[1], g[1]]).astype(int), np.floor([s[0], g[0]]).astype(int)
    if labels[sr, sc] != labels[gr, gc]:
        return unreachable
    if _visible(grid, s[0], s[1], g[0], g[1]):
        return float(np.hypot(*(goal - start))), np.stack([start, goal])

    corners, quad, edges = _corner_graph(grid)
    k = len(corners)
    si, sw = _point_edges(grid, corners, quad, s[0], s[1])
    gi, gw = _point_edges(grid, corners, quad, g[0], g[1])
    src, dst = k, k + 1
    rows = np.concatenate([edges[0], edges[1], np.full(len(si), src), gi]).astype(np.int64)
    cols = np.concatenate([edges[1], edges[0], si, np.full(len(gi), dst)]).astype(np.int64)
    wts = np.concatenate([edges[2], edges[2], sw, gw])
    graph = coo_matrix((wts, (rows, cols)), shape=(k + 2, k + 2)).tocsr()
    dist, pred = dijkstra(graph, directed=True, indices=src, return_predecessors=True)
    if not np.isfinite(dist[dst]):
        return unreachable
    nodes = [dst]
    while nodes[-1] != src:
        nodes.append(int(pred[nodes[-1]]))
    pts = np.vstack([corners, s[None, :], g[None, :]])[nodes[::-1]]
    path = pts * cell + origin
    path[0], path[-1] = start, goal
    return float(dist[dst]) * cell, path


def shortest_path_length(
    obstacle_map: ObstacleMap,
    start_xy: np.ndarray,
    goal_xy: np.ndarray,
    clearance: float = 0.0,
) -> float:
    """L_s: the length of `shortest_path` (inf when unreachable)."""
    return shortest_path(obstacle_map, start_xy, goal_xy, clearance)[0]
