"""The numba kernels behind map generation and task sampling give exactly what the plain
numpy formulas give: shape rasters (common.sim.raster), placement in one numba call
(common.sim.placement) against the loop of single tries, and the clearance test of start
and goal sampling."""

from __future__ import annotations

import math

import numpy as np
import pytest

from colloidnav.common.sim.mapgen import procedural_map
from colloidnav.common.sim.maps import ObstacleMap
from colloidnav.common.sim.raster import _within
from colloidnav.common.sim.shapes import (
    Canvas,
    Maker,
    Mix,
    blobs,
    blocks,
    crescent,
    ellipse,
    moons,
    place_until,
    reentrants,
    u_shape,
    wall_band,
    wedge,
    wedges,
)

SHAPE = (60, 70)


def centres(shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    y, x = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float64) + 0.5
    return x, y


def ellipse_reference(cx: float, cy: float, a: float, b: float, angle: float) -> np.ndarray:
    x, y = centres(SHAPE)
    c, s = math.cos(angle), math.sin(angle)
    u = (x - cx) * c + (y - cy) * s
    v = -(x - cx) * s + (y - cy) * c
    return (u / a) ** 2 + (v / b) ** 2 <= 1.0


def crescent_reference(cx: float, cy: float, radius: float, angle: float) -> np.ndarray:
    x, y = centres(SHAPE)
    bx, by = cx + 0.45 * radius * math.cos(angle), cy + 0.45 * radius * math.sin(angle)
    return (np.hypot(x - cx, y - cy) <= radius) & ~(np.hypot(x - bx, y - by) <= 0.8 * radius)


def wedge_reference(cx: float, cy: float, arms: tuple[float, float], direction: float,
                    opening: float, thick: float) -> np.ndarray:
    x, y = centres(SHAPE)
    out = np.zeros(SHAPE, dtype=bool)
    for arm, side in zip(arms, (-1.0, 1.0), strict=True):
        a = direction + side * opening / 2
        ux, uy = math.cos(a), math.sin(a)
        t = np.clip((x - cx) * ux + (y - cy) * uy, 0.0, arm)
        out |= np.hypot(x - cx - t * ux, y - cy - t * uy) <= thick / 2
    return out


def test_curved_shapes_rasterise_cell_for_cell_as_numpy_does() -> None:
    rng = np.random.default_rng(1)
    for _ in range(400):
        # centres anywhere on the map and a little off it, so windows clip at every edge
        cx, cy = rng.uniform(-5, SHAPE[1] + 5), rng.uniform(-5, SHAPE[0] + 5)
        a, b, angle = rng.uniform(0.5, 12), rng.uniform(0.5, 12), rng.uniform(0, 2 * math.pi)
        np.testing.assert_array_equal(ellipse(SHAPE, cx, cy, a, b, angle),
                                      ellipse_reference(cx, cy, a, b, angle))
        np.testing.assert_array_equal(crescent(SHAPE, cx, cy, a, angle),
                                      crescent_reference(cx, cy, a, angle))
        arms, opening, thick = (a, b), rng.uniform(0.5, 2.5), rng.uniform(1.0, 3.5)
        np.testing.assert_array_equal(wedge(SHAPE, cx, cy, arms, angle, opening, thick),
                                      wedge_reference(cx, cy, arms, angle, opening, thick))
    # cells exactly on the boundary: centres at half-integers, radii that reach them exactly
    np.testing.assert_array_equal(ellipse(SHAPE, 10.0, 10.0, 3.5, 2.5),
                                  ellipse_reference(10.0, 10.0, 3.5, 2.5, 0.0))
    np.testing.assert_array_equal(crescent(SHAPE, 20.5, 20.5, 5.0, 0.0),
                                  crescent_reference(20.5, 20.5, 5.0, 0.0))


def test_the_disc_test_is_hypots_also_at_and_next_to_the_boundary() -> None:
    rng = np.random.default_rng(5)
    r = rng.uniform(0.5, 15, 20000)
    phi = rng.uniform(0, 2 * math.pi, 20000)
    scale = 1 + rng.choice([0.0, 1e-16, -1e-16, 1e-12, -1e-12, 1e-9, -1e-9, 1e-3], 20000)
    dx, dy = r * scale * np.cos(phi), r * scale * np.sin(phi)
    cases = [*zip(dx, dy, r, strict=True), (3.0, 4.0, 5.0), (-0.5, 0.5, math.sqrt(0.5)),
             (1.5, 0.5, float(np.hypot(1.5, 0.5))), (0.0, 2.0, 2.0), (2.0, 0.0, 2.0 - 1e-15)]
    for x, y, radius in cases:
        assert _within(x, y, radius) == (np.hypot(x, y) <= radius), (x, y, radius)


def test_u_shapes_clip_at_the_map_edges_like_full_masks() -> None:
    rng = np.random.default_rng(2)
    for _ in range(300):
        x0, y0 = int(rng.integers(-15, SHAPE[1] + 5)), int(rng.integers(-15, SHAPE[0] + 5))
        w, h, t = int(rng.integers(1, 20)), int(rng.integers(1, 20)), int(rng.integers(1, 4))
        opening = "NSEW"[int(rng.integers(4))]
        outer = np.zeros(SHAPE, dtype=bool)
        outer[max(y0, 0) : max(y0 + h, 0), max(x0, 0) : max(x0 + w, 0)] = True
        ix0, iy0, iw, ih = x0 + t, y0 + t, w - 2 * t, h - 2 * t
        if opening == "N":
            ih += t
        elif opening == "S":
            iy0, ih = y0, ih + t
        elif opening == "E":
            iw += t
        else:
            ix0, iw = x0, iw + t
        inner = np.zeros(SHAPE, dtype=bool)
        inner[max(iy0, 0) : max(iy0 + ih, 0), max(ix0, 0) : max(ix0 + iw, 0)] = True
        np.testing.assert_array_equal(u_shape(SHAPE, x0, y0, w, h, t, opening), outer & ~inner)


def test_a_patch_is_placed_exactly_when_its_full_mask_would_be() -> None:
    grid = procedural_map(3).grid
    makers = [blobs((4, 16)), blocks((3, 14)), reentrants((6, 16), (2, 3)), moons((3, 9)),
              wedges((5, 15), (60, 140))]
    rng = np.random.default_rng(3)
    patched = Canvas(grid.copy(), gap=3, edge_gap=2)
    masked = Canvas(grid.copy(), gap=3, edge_gap=2)
    placed = 0
    for k in range(600):
        patch = makers[k % len(makers)](rng, grid.shape)
        mask = patch.mask()
        fits = patched.try_place(patch)
        assert fits == masked.try_place(mask)
        placed += fits
        np.testing.assert_array_equal(patched.grid, masked.grid)
        np.testing.assert_array_equal(patched.forbid, masked.forbid)
    assert 0 < placed < 600


MAKERS = (blobs((4, 16)), blocks((3, 14)), reentrants((6, 16), (2, 3)), moons((3, 9)),
          wedges((5, 15), (60, 140)))


def canvas_pair(seed: int, gap: int) -> tuple[Canvas, Canvas]:
    rng = np.random.default_rng(seed)
    grid = np.zeros((70, 90), dtype=bool)
    grid |= wall_band(rng, grid.shape, 2, 0.5)
    return Canvas(grid.copy(), gap=gap, edge_gap=2), Canvas(grid.copy(), gap=gap, edge_gap=2)


@pytest.mark.parametrize("maker", [*MAKERS, Mix(MAKERS, np.array([0.1, 0.3, 0.2, 0.25, 0.15]))])
def test_placing_in_one_call_is_placing_try_by_try(maker: Maker | Mix) -> None:
    for seed, gap, count, cover in ((0, 4, None, 0.2), (1, 0, 12, None), (2, 3, 5, 0.08)):
        fast, slow = canvas_pair(seed, gap)
        rng_fast, rng_slow = np.random.default_rng(seed), np.random.default_rng(seed)
        placed = place_until(fast, rng_fast, maker, count=count, cover=cover)
        assert placed == place_until(slow, rng_slow, lambda r, s: maker(r, s), count=count,
                                     cover=cover)
        assert placed > 0
        np.testing.assert_array_equal(fast.grid, slow.grid)
        np.testing.assert_array_equal(fast.forbid, slow.forbid)
        assert fast.cover == slow.cover == fast.grid.mean()
        assert rng_fast.bit_generator.state == rng_slow.bit_generator.state


def clearance_reference(m: ObstacleMap, xy: np.ndarray, margin: float) -> np.ndarray:
    """ObstacleMap.clearance_ok as numpy over the cells around all points at once."""
    p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    ok = ~m.blocked(p)
    if m.unbounded or margin <= 0:
        return ok
    reach = int(np.ceil(margin / m.cell))
    base_col = np.floor(p[:, 0] / m.cell).astype(np.int64)
    base_row = np.floor(p[:, 1] / m.cell).astype(np.int64)
    for dr in range(-reach, reach + 1):
        for dc in range(-reach, reach + 1):
            col, row = base_col + dc, base_row + dr
            x0, y0 = col * m.cell, row * m.cell
            gx = np.maximum(np.maximum(x0 - p[:, 0], p[:, 0] - x0 - m.cell), 0.0)
            gy = np.maximum(np.maximum(y0 - p[:, 1], p[:, 1] - y0 - m.cell), 0.0)
            near = np.hypot(gx, gy) < margin
            centres = np.stack([(col + 0.5) * m.cell, (row + 0.5) * m.cell], axis=1)
            ok &= ~(near & m.blocked(centres))
    return ok


@pytest.mark.parametrize("periodic", [False, True])
@pytest.mark.parametrize("cell", [1.0, 0.7])
def test_clearance_matches_the_numpy_formula(periodic: bool, cell: float) -> None:
    grid = procedural_map(4).grid
    m = ObstacleMap(grid, cell=cell, periodic=periodic)
    rng = np.random.default_rng(4)
    side = grid.shape[0] * cell
    xy = rng.uniform(-3, side + 3, size=(4000, 2))
    xy[:500] = np.round(xy[:500] / cell * 2) * cell / 2  # on cell edges and centres
    for margin in (0.0, 0.4, 1.0, 1.3, 2.5):
        np.testing.assert_array_equal(m.clearance_ok(xy, margin),
                                      clearance_reference(m, xy, margin))


def test_free_cells_follow_changes_of_the_grid() -> None:
    m = ObstacleMap(np.zeros((6, 6), dtype=bool))
    m.sample_free(np.random.default_rng(0), 5, margin=0.0)
    m.grid[:, :3] = True  # the grid changed in place: its free cells are read anew
    assert (m.sample_free(np.random.default_rng(0), 200, margin=0.0)[:, 0] >= 3).all()
    m.grid = np.ones((3, 12), dtype=bool)
    m.grid[0, 11] = False
    points = m.sample_free(np.random.default_rng(0), 50, margin=0.0)
    assert (np.floor(points).astype(int) == [11, 0]).all()
