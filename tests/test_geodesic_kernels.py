"""The geodesic kernels give exactly what scipy and plain numpy give: the Dijkstra distance
fields over the 16-neighbour grid graph, and the bilinear distances and descent directions
read from them (the teacher's labels)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra as scipy_dijkstra

from colloidnav.common.sim.geodesic import (
    _MOVES,
    EpisodeDistances,
    GoalDistance,
    descent,
    interpolate,
)
from colloidnav.common.sim.mapgen import get_map, procedural_map
from colloidnav.common.sim.maps import ObstacleMap


def free_shifted(free: np.ndarray, dr: int, dc: int) -> np.ndarray:
    """free[r + dr, c + dc] for every (r, c), False off the map: numpy, as a reference."""
    out = np.zeros_like(free)
    rows, cols = free.shape
    r0, r1 = max(0, -dr), min(rows, rows - dr)
    c0, c1 = max(0, -dc), min(cols, cols - dc)
    if r0 < r1 and c0 < c1:
        out[r0:r1, c0:c1] = free[r0 + dr : r1 + dr, c0 + dc : c1 + dc]
    return out


def scipy_field(m: ObstacleMap, goal: np.ndarray) -> np.ndarray:
    """The field from the grid graph as a scipy sparse matrix, both ways of every move."""
    free = ~m.grid
    rows, cols = free.shape
    index = np.arange(rows * cols).reshape(rows, cols)
    src, dst, weight = [], [], []
    for dr, dc, beside in _MOVES:
        ok = free & free_shifted(free, dr, dc)
        for br, bc in beside:
            ok &= free_shifted(free, br, bc)
        r, c = np.nonzero(ok)
        src.append(index[r, c])
        dst.append(index[r + dr, c + dc])
        weight.append(np.full(len(r), m.cell * np.hypot(dr, dc)))
    s, d, w = np.concatenate(src), np.concatenate(dst), np.concatenate(weight)
    graph = csr_matrix((np.concatenate([w, w]), (np.concatenate([s, d]), np.concatenate([d, s]))),
                       shape=(rows * cols, rows * cols))
    row, col = (np.asarray(goal) // m.cell).astype(int)[::-1]
    return scipy_dijkstra(graph, directed=True, indices=row * cols + col).reshape(rows, cols)


@pytest.mark.parametrize("name", ["TrainA", "Rectangles", "Reentrant", "Moon", "Procedural"])
def test_distance_fields_are_scipys_bit_for_bit(name: str) -> None:
    maps = ([procedural_map(s) for s in range(3)] if name == "Procedural" else [get_map(name)])
    maps.append(ObstacleMap(maps[0].grid, cell=0.7))
    rng = np.random.default_rng(0)
    for m in maps:
        solver = GoalDistance(m)
        for goal in m.sample_free(rng, 6):
            field = solver.field(goal)
            assert field is not None
            np.testing.assert_array_equal(field, scipy_field(m, goal))
            assert np.isinf(field[m.grid]).all()


def test_cells_cut_off_from_the_goal_stay_infinite() -> None:
    grid = np.zeros((20, 30), dtype=bool)
    grid[:, 14:16] = True  # a wall across the whole map
    grid[3, 4] = True
    m = ObstacleMap(grid)
    field = GoalDistance(m).field(np.array([5.5, 10.5]))
    assert field is not None
    np.testing.assert_array_equal(field, scipy_field(m, np.array([5.5, 10.5])))
    assert np.isinf(field[:, 14:]).all() and np.isfinite(field[:, :14][~grid[:, :14]]).all()
    assert field[10, 5] == 0.0 and field[10, 6] == 1.0


def interpolate_reference(fields: np.ndarray, which: np.ndarray, cell: np.ndarray,
                          xy: np.ndarray) -> np.ndarray:
    _, rows, cols = fields.shape
    u, v = xy[:, 0] / cell - 0.5, xy[:, 1] / cell - 0.5
    c0, r0 = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
    fu, fv = u - c0, v - r0
    r = r0[None, :] + np.array([0, 0, 1, 1])[:, None]
    c = c0[None, :] + np.array([0, 1, 0, 1])[:, None]
    w = np.stack([(1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv])
    index = (which.astype(np.int64) * (rows * cols))[None, :] + (
        np.clip(r, 0, rows - 1) * cols + np.clip(c, 0, cols - 1))
    d = fields.reshape(-1).take(index)
    ok = (r >= 0) & (r < rows) & (c >= 0) & (c < cols) & np.isfinite(d)
    w = np.where(ok, w, 0.0)
    total = (w * np.where(ok, d, 0.0)).sum(axis=0)
    weight_sum = w.sum(axis=0)
    out = np.full(len(which), np.nan)
    good = weight_sum > 1e-6
    out[good] = total[good] / weight_sum[good]
    return out


def descent_reference(fields: np.ndarray, which: np.ndarray, cell: np.ndarray,
                      xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = len(which)
    h = 0.5 * cell
    offsets = np.array([[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1]], dtype=np.float64)
    points = (xy[None, :, :] + offsets[:, None, :] * h[None, :, None]).reshape(-1, 2)
    d = interpolate_reference(fields, np.tile(which, 5), np.tile(h * 2, 5),
                              points).reshape(5, n)
    grad = np.zeros((n, 2))
    for axis in (0, 1):
        plus, minus = d[1 + 2 * axis], d[2 + 2 * axis]
        with np.errstate(invalid="ignore"):
            g = np.where(np.isfinite(central := (plus - minus) / (2 * h)), central,
                         np.where(np.isfinite(forward := (plus - d[0]) / h), forward,
                                  (d[0] - minus) / h))
        grad[:, axis] = np.where(np.isfinite(g), g, 0.0)
    norm = np.hypot(grad[:, 0], grad[:, 1])
    out = np.full((n, 2), np.nan)
    good = np.isfinite(d[0]) & (norm > 1e-9)
    out[good] = -grad[good] / norm[good, None]
    return out, d[0]


@pytest.mark.parametrize("n", [1, 2, 7, 300])
def test_bilinear_distances_and_descent_are_numpys_bit_for_bit(n: int) -> None:
    rng = np.random.default_rng(n)
    maps = [procedural_map(10 + s) for s in range(3)] + [get_map("TrainB")]
    fields = np.full((len(maps), 80, 80), np.inf, dtype=np.float32)
    for k, m in enumerate(maps):
        field = GoalDistance(m).field(m.sample_free(rng, 1)[0])
        fields[k, : m.rows, : m.cols] = field
    for _ in range(20):
        which = rng.integers(0, len(maps), n)
        cell = np.where(rng.random(n) < 0.2, 0.5, 1.0)
        xy = rng.uniform(-2, 82, size=(n, 2))
        xy[: n // 3] = np.round(xy[: n // 3] * 2) / 2  # on cell edges and centres
        np.testing.assert_array_equal(interpolate(fields, which, cell, xy),
                                      interpolate_reference(fields, which, cell, xy))
        got, want = descent(fields, which, cell, xy), descent_reference(fields, which, cell, xy)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])


def test_episode_descent_reads_fields_straight_lines_or_nothing() -> None:
    rng = np.random.default_rng(9)
    free, bounded = ObstacleMap.free_space(), procedural_map(20)
    periodic = ObstacleMap(get_map("PeriodicSparse").grid, periodic=True)
    maps = [free, bounded, periodic]
    n = 60
    which = rng.integers(0, 3, n)
    goals = np.array([maps[k].sample_free(rng, 1)[0] for k in which])
    xy = np.array([maps[k].sample_free(rng, 1)[0] for k in which])
    distances = EpisodeDistances(maps, n)
    distances.refresh(np.arange(n), which, goals)
    got = distances.descent(xy, goals)
    want = descent_reference(distances.fields, np.arange(n), distances.cell, xy)
    want[0][which != 1], want[1][which != 1] = np.nan, np.nan
    offset = goals[which == 0] - xy[which == 0]
    norm = np.maximum(np.hypot(offset[:, 0], offset[:, 1]), 1e-9)
    want[0][which == 0], want[1][which == 0] = offset / norm[:, None], norm
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])
    assert np.isfinite(got[1][which == 1]).all() and np.isnan(got[1][which == 2]).all()
