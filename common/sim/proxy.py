"""Proxy targets: the point a particle is told to head for, in its observation.

The network sees the target only through a proxy within PROXY_RADIUS of the particle.
Two planners make it, chosen by `env.proxy` (`make_proxy`):

- "straight" (`StraightProxy`): the paper's proxy, the point PROXY_RADIUS along the straight
  line to the target (or the target itself where it is nearer);
- "seen" (`SeenProxy`): on the shortest path to the target through what the particle's own
  views have shown it this episode (cells it has not seen taken as free), the farthest of
  the path's points within PROXY_RADIUS of path length that the particle can see past what
  it remembers; the proxy lies in that direction, as far as the path's length to the target
  (at most PROXY_RADIUS). So it always points where the particle can go straight away, and
  its distance is the way's. Wherever the straight line to the target crosses no
  remembered obstacle, that is the straight proxy.

`SeenProxy` remembers, per particle, every obstacle pixel of its body-frame images, placed
by its own pose (what a tracking microscope gives) on a world-aligned canvas of 1 a cells
that starts empty in each episode. It reads nothing but those images, the poses and the
targets: never the map. It plans with A* (the 16-move grid graph of `common.sim.geodesic`)
from the particle to the target and keeps the path; it plans again only when a newly seen
obstacle lies on the planned way, when the particle is more than DRIFT from it or cannot
see its nearest cell past what it remembers, or when it had no plan. A particle off its
path heads for the path's point PROXY_RADIUS along from the path cell nearest to it, less
its distance from that cell. Everything per step runs in one numba kernel for all particles.

Both are called the same way by everything that builds observations: the Gymnasium envs
(and so the actors), `common.baselines.policies.run_episodes` (the evaluator and the
report) and, through `QNetworkPolicy.proxy`, a loaded policy's own mode.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np
from numba import njit

from colloidnav.common.choices import PROXY_MODES
from colloidnav.common.params import PROXY_RADIUS

__all__ = ["DEFAULT_PROXY", "PROXY_MODES", "ProxyPlanner", "SeenProxy", "StraightProxy",
           "make_proxy"]
DEFAULT_PROXY = "seen"
"""The mode of env.proxy's default and of the Gymnasium envs'."""

CANVAS = 192
"""Least canvas side (cells of 1 a) per particle; longer tasks get a larger one."""
MARGIN = 48
"""Cells kept around the start and the target when a canvas is placed for an episode."""
DRIFT = PROXY_RADIUS
"""A particle farther than this (a) from its planned path, or whose nearest path cell it
cannot see past what it remembers, plans again; nearer, its proxy lies on the path."""

# The 16 moves of common.sim.geodesic's grid graph, as (dx, dy) in cells, each with the
# cells it passes beside (both must be free); the second half runs the first backwards.
_HALF = (
    (1, 0, ()), (0, 1, ()),
    (1, 1, ((1, 0), (0, 1))), (-1, 1, ((-1, 0), (0, 1))),
    (2, 1, ((1, 0), (1, 1))), (1, 2, ((0, 1), (1, 1))),
    (-2, 1, ((-1, 0), (-1, 1))), (-1, 2, ((0, 1), (-1, 1))),
)
_MOVES = np.array([(dx, dy) for dx, dy, _ in _HALF] + [(-dx, -dy) for dx, dy, _ in _HALF],
                  dtype=np.int64)
_BESIDE = np.zeros((16, 2, 2), dtype=np.int64)
_NBESIDE = np.zeros(16, dtype=np.int64)
for _k, (_dx, _dy, _cells) in enumerate(_HALF):
    _NBESIDE[_k] = _NBESIDE[_k + 8] = len(_cells)
    for _j, (_bx, _by) in enumerate(_cells):
        _BESIDE[_k, _j] = (_bx, _by)
        _BESIDE[_k + 8, _j] = (_bx - _dx, _by - _dy)  # the same cells, seen from the end
_LENGTH = np.hypot(_MOVES[:, 0], _MOVES[:, 1])


@njit(cache=True)
def paint_view(image: np.ndarray, p: int, x: float, y: float, theta: float,
               canvas: np.ndarray, q: int, inv_cell: float, ox: float, oy: float) -> bool:
    """Remember the obstacle pixels (bit 0) of image p, seen at pose (x, y, theta), in the
    (H, W) canvas q of `canvas`: cell (j, i) holds world points with
    floor(world x * inv_cell - ox) = i and floor(world y * inv_cell - oy) = j. Whether a
    cell was new."""
    width = image.shape[1]
    height, side = canvas.shape[1], canvas.shape[2]
    half = 0.5 * (width - 1)
    c, s = math.cos(theta), math.sin(theta)
    changed = False
    for r in range(width):
        left = r - half
        for k in range(width):
            if image[p, r, k] & 1 == 0:
                continue
            forward = k - half
            i = math.floor((x + forward * c - left * s) * inv_cell - ox)
            j = math.floor((y + forward * s + left * c) * inv_cell - oy)
            if 0 <= i < side and 0 <= j < height and not canvas[q, j, i]:
                canvas[q, j, i] = True
                changed = True
    return changed


@njit(cache=True)
def _blocked(canvas: np.ndarray, q: int, i: int, j: int) -> bool:
    """Cell (i, j) (x, y) of canvas q is a remembered obstacle; off the canvas is not."""
    side = canvas.shape[1]
    return 0 <= i < side and 0 <= j < side and canvas[q, j, i]


@njit(cache=True)
def _move_ok(canvas: np.ndarray, q: int, i: int, j: int, k: int, moves: np.ndarray,
             beside: np.ndarray, nbeside: np.ndarray) -> bool:
    """Move k from cell (i, j) stays on the canvas and neither ends in nor cuts the corner of
    a remembered obstacle."""
    side = canvas.shape[1]
    i1, j1 = i + moves[k, 0], j + moves[k, 1]
    if not (0 <= i1 < side and 0 <= j1 < side) or canvas[q, j1, i1]:
        return False
    for b in range(nbeside[k]):
        if _blocked(canvas, q, i + beside[k, b, 0], j + beside[k, b, 1]):
            return False
    return True


@njit(cache=True)
def _astar(canvas: np.ndarray, q: int, si: int, sj: int, ti: int, tj: int, moves: np.ndarray,
           beside: np.ndarray, nbeside: np.ndarray, length: np.ndarray, path: np.ndarray,
           g: np.ndarray, parent: np.ndarray, seen: np.ndarray, hkey: np.ndarray,
           hcell: np.ndarray) -> int:
    """A* over the free cells of canvas q from cell (si, sj) to (ti, tj); writes the path's
    cells (source first) into path (P, 2) and returns their count, 0 if none fits.
    g, parent, seen (one per cell) and hkey, hcell (the heap) are scratch: seen[0] counts
    searches, and a cell's g and parent hold only where seen[cell + 1] equals it (so
    nothing needs clearing between searches); a settled cell has seen = -count."""
    side = canvas.shape[1]
    seen[0] += 1
    stamp = seen[0]
    cap = len(hkey)
    source, target = sj * side + si, tj * side + ti
    g[source], parent[source], seen[source + 1] = 0.0, -1, stamp
    hkey[0], hcell[0], size = math.hypot(ti - si, tj - sj), source, 1
    found = False
    while size > 0:
        u = hcell[0]
        size -= 1  # pop the least key: move the last entry to the root and sift it down
        key, cell = hkey[size], hcell[size]
        pos = 0
        while True:
            child = 2 * pos + 1
            if child >= size:
                break
            if child + 1 < size and hkey[child + 1] < hkey[child]:
                child += 1
            if hkey[child] >= key:
                break
            hkey[pos], hcell[pos] = hkey[child], hcell[child]
            pos = child
        if size > 0:
            hkey[pos], hcell[pos] = key, cell
        if seen[u + 1] == -stamp:
            continue
        seen[u + 1] = -stamp
        if u == target:
            found = True
            break
        ui, uj = u % side, u // side
        for k in range(16):
            if not _move_ok(canvas, q, ui, uj, k, moves, beside, nbeside):
                continue
            vi, vj = ui + moves[k, 0], uj + moves[k, 1]
            v = vj * side + vi
            if seen[v + 1] == -stamp:
                continue
            d = g[u] + length[k]
            if (seen[v + 1] != stamp or d < g[v]) and size < cap:
                g[v], parent[v], seen[v + 1] = d, u, stamp
                key = d + math.hypot(ti - vi, tj - vj)
                pos = size  # push: sift up
                size += 1
                while pos > 0:
                    up = (pos - 1) // 2
                    if hkey[up] <= key:
                        break
                    hkey[pos], hcell[pos] = hkey[up], hcell[up]
                    pos = up
                hkey[pos], hcell[pos] = key, v
    if not found:
        return 0
    count, u = 0, target
    while u >= 0:
        count += 1
        u = parent[u]
    if count > path.shape[0]:
        return 0
    u = target
    for k in range(count - 1, -1, -1):
        path[k, 0], path[k, 1] = u % side, u // side
        u = parent[u]
    return count


@njit(cache=True)
def _clear_line(canvas: np.ndarray, q: int, x0: float, y0: float, x1: float,
                y1: float) -> bool:
    """The segment between canvas points (x0, y0) and (x1, y1) crosses no remembered
    obstacle cell (sampled every 0.25 a, ends included)."""
    steps = math.ceil(4.0 * math.hypot(x1 - x0, y1 - y0)) + 1
    for s in range(steps + 1):
        f = s / steps
        if _blocked(canvas, q, math.floor(x0 + f * (x1 - x0)),
                    math.floor(y0 + f * (y1 - y0))):
            return False
    return True


@njit(cache=True)
def _path_ok(canvas: np.ndarray, q: int, path: np.ndarray, start: int, count: int,
             moves: np.ndarray, beside: np.ndarray, nbeside: np.ndarray) -> bool:
    """Every move of the path from index `start` on is still allowed by the canvas."""
    for p in range(max(start, 0), count - 1):
        di, dj = path[p + 1, 0] - path[p, 0], path[p + 1, 1] - path[p, 1]
        for k in range(16):
            if moves[k, 0] == di and moves[k, 1] == dj:
                if not _move_ok(canvas, q, path[p, 0], path[p, 1], k, moves, beside, nbeside):
                    return False
                break
    return True


@njit(cache=True)
def _seen_kernel(image, x, y, theta, goal, rows, canvas, origin, path, count, cursor,
                 radius, moves, beside, nbeside, length, g, parent, seen, hkey, hcell, out,
                 stats):
    """`SeenProxy.points` for particles p (rows[p] of the planner's batch): remember the
    obstacle pixels of image p, then write its proxy point (world x, y) into out[p].
    stats: [plans, lines of sight taken]."""
    n = image.shape[0]
    side = canvas.shape[1]
    for p in range(n):
        q = rows[p]
        ox, oy = origin[q, 0], origin[q, 1]
        changed = paint_view(image, p, x[p], y[p], theta[p], canvas, q, 1.0, ox, oy)
        if changed and count[q] > 0 and not _path_ok(canvas, q, path[q], cursor[q] - 1,
                                                     count[q], moves, beside, nbeside):
            count[q] = 0  # a new obstacle lies on the planned way
        px, py = x[p] - ox, y[p] - oy  # canvas coordinates
        gx, gy = goal[p, 0] - ox, goal[p, 1] - oy
        out[p, 0], out[p, 1] = goal[p, 0], goal[p, 1]  # the straight proxy, clipped later
        si, sj = math.floor(px), math.floor(py)
        ti, tj = math.floor(gx), math.floor(gy)
        inside = 0 <= si < side and 0 <= sj < side and 0 <= ti < side and 0 <= tj < side
        if not inside or _clear_line(canvas, q, px, py, gx, gy):
            stats[1] += 1
            continue
        # the nearest cell of the plan; plan again if it is far or hidden behind a wall
        best, nearest = np.inf, -1
        for m in range(count[q]):
            d = math.hypot(path[q, m, 0] + 0.5 - px, path[q, m, 1] + 0.5 - py)
            if d < best:
                best, nearest = d, m
        if nearest >= 0 and (best > DRIFT or not _clear_line(
                canvas, q, px, py, path[q, nearest, 0] + 0.5, path[q, nearest, 1] + 0.5)):
            nearest = -1
        if nearest < 0:
            count[q] = _astar(canvas, q, si, sj, ti, tj, moves, beside, nbeside, length,
                              path[q], g, parent, seen, hkey, hcell)
            stats[0] += 1
            if count[q] == 0:
                continue  # no way through what it remembers: the straight proxy
            nearest, best = 0, math.hypot(path[q, 0, 0] + 0.5 - px, path[q, 0, 1] + 0.5 - py)
        cursor[q] = nearest
        # walk the path's cell centres (the target itself last) for the radius less the offset
        budget = radius - best
        ax, ay = path[q, nearest, 0] + 0.5, path[q, nearest, 1] + 0.5
        last = count[q] - 1
        within = nearest  # the last path point within the budget
        for m in range(nearest + 1, count[q]):
            bx, by = (gx, gy) if m == last else (path[q, m, 0] + 0.5, path[q, m, 1] + 0.5)
            step = math.hypot(bx - ax, by - ay)
            if step >= budget:
                f = budget / step if step > 0 else 0.0
                ax, ay = ax + f * (bx - ax), ay + f * (by - ay)
                break
            budget -= step
            ax, ay = bx, by
            within = m
        # the farthest of those points it can see past what it remembers (the nearest cell
        # it can, by the check above) ...
        vx, vy = ax, ay
        m = within
        while m > nearest and not _clear_line(canvas, q, px, py, vx, vy):
            vx, vy = (gx, gy) if m == last else (path[q, m, 0] + 0.5, path[q, m, 1] + 0.5)
            m -= 1
        if not _clear_line(canvas, q, px, py, vx, vy):
            vx, vy = path[q, nearest, 0] + 0.5, path[q, nearest, 1] + 0.5
        # ... in whose direction the proxy lies as far as the way to the target, at most
        # the radius
        togo = best
        bx, by = path[q, nearest, 0] + 0.5, path[q, nearest, 1] + 0.5
        for m in range(nearest + 1, count[q]):
            cx, cy = (gx, gy) if m == last else (path[q, m, 0] + 0.5, path[q, m, 1] + 0.5)
            togo += math.hypot(cx - bx, cy - by)
            bx, by = cx, cy
            if togo >= radius:
                break
        norm = math.hypot(vx - px, vy - py)
        if norm > 1e-6:
            reach = min(radius, togo) / norm
            out[p, 0], out[p, 1] = px + reach * (vx - px) + ox, py + reach * (vy - py) + oy
        else:
            out[p, 0], out[p, 1] = ax + ox, ay + oy


class ProxyPlanner(Protocol):
    """What observation builders call: `reset` when episodes start, `points` once per
    observation of the particles `rows` of the planner's batch."""

    mode: str
    needs_image: bool

    def reset(self, rows: np.ndarray, pose: np.ndarray, goal: np.ndarray) -> None: ...

    def points(self, rows: np.ndarray, image: np.ndarray | None, pose: np.ndarray,
               goal: np.ndarray) -> np.ndarray: ...


class StraightProxy:
    """The paper's proxy: the target itself, which the body-frame offset then clips to
    PROXY_RADIUS along the straight line."""

    mode = "straight"
    needs_image = False

    def __init__(self, n: int = 0) -> None:
        self.n = int(n)

    def reset(self, rows: np.ndarray, pose: np.ndarray, goal: np.ndarray) -> None:
        """Nothing to forget."""

    def points(self, rows: np.ndarray, image: np.ndarray | None, pose: np.ndarray,
               goal: np.ndarray) -> np.ndarray:
        return np.array(goal, dtype=np.float64).reshape(-1, 2)


class SeenProxy:
    """The proxy on the shortest path through what each particle has seen (module doc) for
    a batch of n particles (rows 0..n-1)."""

    mode = "seen"
    needs_image = True

    def __init__(self, n: int, radius: float = PROXY_RADIUS) -> None:
        self.n = int(n)
        self.radius = float(radius)
        self.plans = 0  # A* searches so far
        self.lines = 0  # proxies taken on the straight line (nothing remembered in between)
        self._allocate(CANVAS)

    def _allocate(self, side: int) -> None:
        n = self.n
        self.canvas = np.zeros((n, side, side), dtype=np.bool_)  # [row, y, x]
        self.origin = np.zeros((n, 2))  # world (x, y) of canvas cell (0, 0)'s corner
        self.path = np.zeros((n, 4 * side, 2), dtype=np.int64)
        self.count = np.zeros(n, dtype=np.int64)  # path cells; 0: no plan
        self.cursor = np.zeros(n, dtype=np.int64)
        cells = side * side  # the search's scratch, shared by the particles (see _astar)
        self._scratch = (np.zeros(cells), np.zeros(cells, dtype=np.int64),
                         np.zeros(cells + 1, dtype=np.int64), np.zeros(8 * cells),
                         np.zeros(8 * cells, dtype=np.int64))

    @property
    def side(self) -> int:
        return int(self.canvas.shape[1])

    def reset(self, rows: np.ndarray, pose: np.ndarray, goal: np.ndarray) -> None:
        """Forget particles `rows` and place their canvases round start `pose` (m, 3) and
        target `goal` (m, 2): each new episode starts knowing nothing."""
        rows = np.asarray(rows, dtype=np.int64).reshape(-1)
        pose = np.asarray(pose, dtype=np.float64).reshape(-1, 3)
        goal = np.asarray(goal, dtype=np.float64).reshape(-1, 2)
        span = np.abs(goal - pose[:, :2]).max(axis=1) if len(rows) else np.zeros(0)
        need = int(np.ceil(span.max() + 2 * MARGIN)) if len(rows) else 0
        if need > self.side:  # a longer task than any before: larger canvases for all
            keep = (self.canvas, self.origin, self.side)
            self._allocate(-(-need // 64) * 64)
            old, origin, side = keep
            self.canvas[:, :side, :side] = old
            self.origin[:] = origin
        centre = 0.5 * (pose[:, :2] + goal)
        self.origin[rows] = np.floor(centre) - self.side // 2
        self.canvas[rows] = False
        self.count[rows] = 0
        self.cursor[rows] = 0

    def points(self, rows: np.ndarray, image: np.ndarray | None, pose: np.ndarray,
               goal: np.ndarray) -> np.ndarray:
        """World proxy points float64 (m, 2) of particles `rows` seeing `image` (m, W, W)
        at `pose` (m, 3) with targets `goal` (m, 2); the images are remembered first."""
        if image is None:
            raise ValueError("the seen proxy plans on the particles' images")
        rows = np.asarray(rows, dtype=np.int64).reshape(-1)
        pose = np.ascontiguousarray(pose, dtype=np.float64).reshape(-1, 3)
        goal = np.ascontiguousarray(goal, dtype=np.float64).reshape(-1, 2)
        image = np.ascontiguousarray(image, dtype=np.uint8).reshape(len(rows), *image.shape[-2:])
        out = np.empty((len(rows), 2))
        stats = np.zeros(2, dtype=np.int64)
        x, y, theta = (np.ascontiguousarray(pose[:, k]) for k in range(3))
        _seen_kernel(image, x, y, theta, goal, rows, self.canvas, self.origin, self.path,
                     self.count, self.cursor, self.radius, _MOVES, _BESIDE, _NBESIDE,
                     _LENGTH, *self._scratch, out, stats)
        self.plans += int(stats[0])
        self.lines += int(stats[1])
        return out

    def planned_path(self, row: int) -> np.ndarray:
        """World centres float64 (k, 2) of the cells of particle `row`'s current plan (empty
        while the straight line is clear or nothing was planned)."""
        cells = self.path[row, : self.count[row]]
        return cells + 0.5 + self.origin[row]

    def remembered(self, row: int) -> np.ndarray:
        """World centres float64 (k, 2) of the obstacle cells particle `row` remembers."""
        j, i = np.nonzero(self.canvas[row])
        return np.stack([i, j], axis=1) + 0.5 + self.origin[row]


def make_proxy(mode: str, n: int) -> StraightProxy | SeenProxy:
    """The planner of `mode` (one of PROXY_MODES) for a batch of n particles."""
    if mode == "seen":
        return SeenProxy(n)
    if mode == "straight":
        return StraightProxy(n)
    raise ValueError(f"unknown proxy mode {mode!r}; choose one of {', '.join(PROXY_MODES)}")
