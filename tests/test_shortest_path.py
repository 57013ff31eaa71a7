"""L_s against known Euclidean answers, an independent grid search, and path validity."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from colloidnav.common.sim.mapgen import get_map
from colloidnav.common.sim.maps import ObstacleMap
from colloidnav.common.sim.shortest_path import shortest_path, shortest_path_length


def _empty(rows: int = 40, cols: int = 40) -> np.ndarray:
    return np.zeros((rows, cols), dtype=bool)


def _assert_valid_path(m: ObstacleMap, start, goal, length: float, path: np.ndarray) -> None:
    """Ends match, length is the polyline's, and no piece crosses an obstacle cell's interior."""
    np.testing.assert_allclose(path[0], start)
    np.testing.assert_allclose(path[-1], goal)
    assert math.isclose(np.linalg.norm(np.diff(path, axis=0), axis=1).sum(), length, rel_tol=1e-9)
    for a, b in itertools.pairwise(path):
        t = np.linspace(0, 1, 4000)[:, None]
        pts = (a + t * (b - a)) / m.cell
        frac = pts - np.floor(pts)
        interior = ((frac > 1e-6) & (frac < 1 - 1e-6)).all(axis=1)
        assert not m.blocked(pts[interior] * m.cell).any(), f"segment {a} -> {b} cuts an obstacle"


def _grid_path_length(m: ObstacleMap, start, goal) -> float:
    """Independent reference: Dijkstra over free cell centres with 16 move directions whose
    straight move touches only free cells. Never shorter than the true Euclidean path."""
    rows, cols = m.grid.shape
    pad = 3
    padded = np.pad(m.grid, pad, constant_values=True)
    index = np.arange(rows * cols).reshape(rows, cols)
    src, dst, wts = [], [], []
    for dr, dc in itertools.product(range(-2, 3), repeat=2):
        if (dr, dc) == (0, 0) or math.gcd(abs(dr), abs(dc)) != 1:
            continue
        # cells the centre-to-centre segment touches, as offsets from the start cell
        touched = set()
        for t in np.linspace(0, 1, 41):
            y, x = 0.5 + t * dr, 0.5 + t * dc
            for oy in {math.floor(y - 1e-9), math.floor(y + 1e-9)}:
                for ox in {math.floor(x - 1e-9), math.floor(x + 1e-9)}:
                    touched.add((oy, ox))
        ok = ~m.grid.copy()
        for oy, ox in touched:
            ok &= ~padded[pad + oy : pad + oy + rows, pad + ox : pad + ox + cols]
        r, c = np.nonzero(ok)
        src.append(index[r, c])
        dst.append(index[r + dr, c + dc])
        wts.append(np.full(len(r), math.hypot(dr, dc)))
    graph = coo_matrix(
        (np.concatenate(wts), (np.concatenate(src), np.concatenate(dst))), shape=(rows * cols,) * 2
    ).tocsr()
    s = index[int(start[1] // m.cell), int(start[0] // m.cell)]
    g = index[int(goal[1] // m.cell), int(goal[0] // m.cell)]
    # start and goal sit at cell centres in the tests that use this
    return float(dijkstra(graph, indices=s)[g]) * m.cell


def test_free_space_is_the_straight_line() -> None:
    length, path = shortest_path(ObstacleMap.free_space(), (-50.0, 3.0), (250.0, 403.0))
    assert length == pytest.approx(500.0)
    assert path.shape == (2, 2)


def test_open_bounded_map_is_the_straight_line() -> None:
    m = ObstacleMap(_empty())
    assert shortest_path_length(m, (1.3, 2.2), (38.1, 35.5)) == pytest.approx(
        math.hypot(36.8, 33.3)
    )


def test_around_a_single_block_is_the_taut_string_over_its_corners() -> None:
    grid = _empty()
    grid[10:20, 10:20] = True  # block x, y in [10, 20)
    m = ObstacleMap(grid)
    # symmetric: over the top corners (10, 20) and (20, 20)
    length, path = shortest_path(m, (5.0, 15.0), (25.0, 15.0))
    assert length == pytest.approx(10 + 2 * math.hypot(5, 5), rel=0.02)
    _assert_valid_path(m, (5.0, 15.0), (25.0, 15.0), length, path)
    # asymmetric: the lower route via corners (10, 10) and (20, 10) is shorter
    start, goal = (5.0, 12.0), (30.0, 13.0)
    expected = math.hypot(5, 2) + 10 + math.hypot(10, 3)
    length, path = shortest_path(m, start, goal)
    assert length == pytest.approx(expected, rel=1e-9)
    np.testing.assert_allclose(path[1:-1], [[10, 10], [20, 10]])


def test_through_the_gap_in_a_wall() -> None:
    grid = _empty(30, 30)
    grid[15, :] = True  # wall y in [15, 16)
    grid[15, 20:22] = False  # gap x in [20, 22)
    m = ObstacleMap(grid)
    start, goal = (5.0, 5.0), (5.0, 25.0)
    expected = math.hypot(15, 10) + 1 + math.hypot(15, 9)
    length, path = shortest_path(m, start, goal)
    assert length == pytest.approx(expected, rel=0.02)
    _assert_valid_path(m, start, goal, length, path)


def test_sliding_along_an_obstacle_edge_is_allowed() -> None:
    grid = _empty(10, 10)
    grid[5, 2:8] = True  # y in [5, 6)
    m = ObstacleMap(grid)
    assert shortest_path_length(m, (1.0, 5.0), (9.0, 5.0)) == pytest.approx(8.0)


def test_diagonal_pinch_is_not_a_passage() -> None:
    grid = _empty(4, 4)
    grid[1, 1] = grid[2, 2] = True  # touching only at the vertex (2, 2)
    m = ObstacleMap(grid)
    length, path = shortest_path(m, (1.5, 2.5), (2.5, 1.5))
    assert length > math.hypot(1, 1) + 1.0
    _assert_valid_path(m, (1.5, 2.5), (2.5, 1.5), length, path)


def test_unreachable_goals_give_inf_and_an_empty_path() -> None:
    grid = _empty(30, 30)
    grid[15, :] = True
    m = ObstacleMap(grid)
    length, path = shortest_path(m, (5.0, 5.0), (5.0, 25.0))
    assert math.isinf(length) and path.shape == (0, 2)
    assert math.isinf(shortest_path_length(m, (5.0, 15.5), (5.0, 25.0)))  # start in a wall
    assert math.isinf(shortest_path_length(m, (5.0, 5.0), (-1.0, 5.0)))  # goal off the map


def test_clearance_widens_detours_and_closes_narrow_gaps() -> None:
    grid = _empty(30, 30)
    grid[10:20, 10:20] = True
    m = ObstacleMap(grid)
    bare = shortest_path_length(m, (3.0, 15.0), (27.0, 15.0))
    assert shortest_path_length(m, (3.0, 15.0), (27.0, 15.0), clearance=1.5) > bare
    wall = _empty(30, 30)
    wall[15, :] = True
    wall[15, 20:22] = False  # a gap of 2 a
    assert math.isfinite(shortest_path_length(ObstacleMap(wall), (5, 5), (5, 25), clearance=0.4))
    assert math.isinf(shortest_path_length(ObstacleMap(wall), (5, 5), (5, 25), clearance=1.5))


def test_cell_size_scales_lengths() -> None:
    grid = _empty(20, 20)
    grid[5:10, 5:10] = True
    unit = shortest_path_length(ObstacleMap(grid), (2.0, 7.0), (13.0, 8.0))
    double = shortest_path_length(ObstacleMap(grid, cell=2.0), (4.0, 14.0), (26.0, 16.0))
    assert double == pytest.approx(2 * unit)


def test_periodic_map_uses_unwrapped_positions() -> None:
    grid = _empty(20, 20)
    grid[8:12, 8:12] = True
    m = ObstacleMap(grid, periodic=True)
    # the same block repeats at x in [28, 32): the unwrapped path from (25, 10) to (35, 10)
    # goes around it like around the block at [8, 12)
    far = shortest_path_length(m, (25.0, 10.0), (35.0, 10.0))
    near = shortest_path_length(m, (5.0, 10.0), (15.0, 10.0))
    assert far == pytest.approx(near) and near > 10.0
    # across the wrap, a straight free row
    assert shortest_path_length(m, (15.0, 2.0), (65.0, 2.0)) == pytest.approx(50.0)


@pytest.mark.parametrize("name", ["TrainA", "Moon", "Reentrant"])
def test_named_maps_agree_with_an_independent_grid_search(name: str) -> None:
    m = get_map(name)
    rng = np.random.default_rng(7)
    cells = np.argwhere(~m.grid)
    for _ in range(6):
        (sr, sc), (gr, gc) = cells[rng.choice(len(cells), 2, replace=False)]
        start, goal = np.array([sc + 0.5, sr + 0.5]), np.array([gc + 0.5, gr + 0.5])
        length, path = shortest_path(m, start, goal)
        reference = _grid_path_length(m, start, goal)
        # the any-angle path is never longer than the grid path and only a little shorter
        assert length <= reference + 1e-9
        assert length >= 0.93 * reference
        assert length >= np.linalg.norm(goal - start) - 1e-9
        _assert_valid_path(m, start, goal, length, path)


def test_large_map_paths_are_valid() -> None:
    m = get_map("LargeTest")
    pts = m.sample_free(np.random.default_rng(2), 6)
    for a, b in zip(pts[::2], pts[1::2], strict=True):
        length, path = shortest_path(m, a, b)
        assert math.isfinite(length) and length >= np.linalg.norm(b - a) - 1e-9
        _assert_valid_path(m, a, b, length, path)
