"""Numba kernels that draw random shapes and place them on a map, for `common.sim.shapes`.

`draw_shape` draws one shape of a kind (`BLOB`, `BLOCK`, `MOON`, `REENTRANT`, `WEDGE`) from a
`np.random.Generator`, number for number as the shape makers of `common.sim.shapes`
describe it (numba's Generator methods run numpy's own algorithms on the generator's bit
stream, so the generator ends in the same state), and rasterises it (`common.sim.raster`).
`place` runs `place_until`'s loop of tries in one call: draw a shape (first its kind, if
there is a mix), keep it if it is not empty and touches no forbidden cell, then paint it and
forbid the cells within the gap of it, until a count or a cover is reached.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from colloidnav.common.sim.raster import (
    crescent_of,
    ellipse_of,
    overlaps,
    rectangle_of,
    u_shape_of,
    wedge_of,
)

BLOB, BLOCK, MOON, REENTRANT, WEDGE = range(5)
"""Shape kinds; each reads its four parameters p as its maker in common.sim.shapes says."""


@njit(cache=True)
def uniform(rng: np.random.Generator, low: float, high: float) -> float:
    """rng.uniform(low, high): numpy's uniform is low + (high - low) times the generator's
    next double, the number `rng.random()` draws."""
    return low + (high - low) * rng.random()


@njit(cache=True)
def draw_shape(rng: np.random.Generator, kind: int, p: np.ndarray, rows: int,
               cols: int) -> tuple[int, int, int, int, np.ndarray]:
    """One random shape of `kind` with parameters `p` (float64 (4,)) on a (rows, cols) map,
    as (r0, r1, c0, c1, window)."""
    if kind == BLOB:  # ellipse of long axis in p[0]..p[1], aspect 0.6-1, any orientation
        a = uniform(rng, p[0], p[1]) / 2
        b = a * uniform(rng, 0.6, 1.0)
        cx, cy = uniform(rng, 0, cols), uniform(rng, 0, rows)
        return ellipse_of(rows, cols, cx, cy, a, b, uniform(rng, 0, math.pi))
    if kind in (BLOCK, REENTRANT):  # sides in p[0]..p[1]; walls p[2]..p[3] thick
        w = int(rng.integers(int(p[0]), int(p[1]) + 1))
        h = int(rng.integers(int(p[0]), int(p[1]) + 1))
        t = int(rng.integers(int(p[2]), int(p[3]) + 1)) if kind == REENTRANT else 0
        x0, y0 = int(rng.integers(0, cols - w)), int(rng.integers(0, rows - h))
        if kind == BLOCK:
            return rectangle_of(rows, cols, x0, y0, w, h)
        return u_shape_of(rows, cols, x0, y0, w, h, t, int(rng.integers(0, 4)))
    if kind == MOON:  # crescent of radius in p[0]..p[1], any orientation
        r = uniform(rng, p[0], p[1])
        cx, cy = uniform(rng, 0, cols), uniform(rng, 0, rows)
        return crescent_of(rows, cols, cx, cy, r, uniform(rng, 0, 2 * math.pi), 0.8, 0.45)
    # WEDGE: arms in p[0]..p[1], opening p[2]..p[3] degrees, bars 2-3.2 thick
    arm_a, arm_b = uniform(rng, p[0], p[1]), uniform(rng, p[0], p[1])
    cx, cy = uniform(rng, 0, cols), uniform(rng, 0, rows)
    opening = math.radians(uniform(rng, p[2], p[3]))
    thick = uniform(rng, 2.0, 3.2)
    return wedge_of(rows, cols, cx, cy, arm_a, arm_b, uniform(rng, 0, 2 * math.pi), opening,
                    thick)


@njit(cache=True)
def paint(grid: np.ndarray, forbid: np.ndarray, disc: np.ndarray, r0: int, c0: int,
          window: np.ndarray) -> int:
    """Paint `window` at (r0, c0) into `grid` and forbid the cells within `disc` (a
    (2g + 1, 2g + 1) bool structure) of its cells; returns the number of cells newly set."""
    rows, cols = grid.shape
    g = disc.shape[0] // 2
    added = 0
    for i in range(window.shape[0]):
        for j in range(window.shape[1]):
            if not window[i, j]:
                continue
            r, c = r0 + i, c0 + j
            if not grid[r, c]:
                grid[r, c] = True
                added += 1
            for di in range(max(-g, -r), min(g, rows - 1 - r) + 1):
                for dj in range(max(-g, -c), min(g, cols - 1 - c) + 1):
                    if disc[di + g, dj + g]:
                        forbid[r + di, c + dj] = True
    return added


@njit(cache=True)
def place(grid: np.ndarray, forbid: np.ndarray, filled: int, disc: np.ndarray,
          rng: np.random.Generator, kinds: np.ndarray, params: np.ndarray, cdf: np.ndarray,
          count: int, cover: float, tries: int) -> tuple[int, int]:
    """Up to `tries` tries at placing a shape of `kinds[k]` with `params[k]`, k drawn by
    the cumulative weights `cdf` (a uniform number, then the first entry above it) when
    `cdf` is not empty, else k = 0; until `count` are placed (count >= 0) or the cover
    filled / grid.size reaches `cover` (cover >= 0). Returns (placed, filled)."""
    rows, cols = grid.shape
    placed = 0
    for _ in range(tries):
        if count >= 0 and placed >= count:
            break
        if cover >= 0 and filled / grid.size >= cover:
            break
        k = 0
        if len(cdf):
            u = rng.random()
            while cdf[k] <= u:  # cdf.searchsorted(u, side="right"); cdf[-1] is 1
                k += 1
        r0, _, c0, _, window = draw_shape(rng, kinds[k], params[k], rows, cols)
        if not window.any() or overlaps(window, forbid, r0, c0):
            continue
        filled += paint(grid, forbid, disc, r0, c0, window)
        placed += 1
    return placed, filled
