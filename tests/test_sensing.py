"""Body-frame sensing: image orientation, off-map and periodic handling, symmetry, proxy target."""

from __future__ import annotations

import numpy as np
import pytest

from colloidnav.common.params import SENSOR_WIDTH
from colloidnav.common.sim.maps import ObstacleMap
from colloidnav.common.sim.sensing import body_frame_goal_offset, render_images

W = SENSOR_WIDTH


def one(obstacle_map: ObstacleMap, x: float, y: float, theta: float, width: int = W):
    return render_images(obstacle_map, np.array([x]), np.array([y]), np.array([theta]), width)[0]


def test_wall_on_the_left_fills_the_highest_rows():
    grid = np.zeros((60, 60), dtype=bool)
    grid[35:, :] = True  # everything at y >= 35
    image = one(ObstacleMap(grid), 30.3, 30.2, 0.0)  # facing +x: +y is on the left
    # row r samples left = r - 14.5, i.e. y = 30.2 + r - 14.5 >= 35 from r = 20 on
    assert (image[20:] == 1).all() and (image[:20] == 0).all()


def test_wall_in_front_fills_the_highest_columns():
    grid = np.zeros((60, 60), dtype=bool)
    grid[35:, :] = True
    image = one(ObstacleMap(grid), 30.3, 30.2, np.pi / 2)  # now facing the wall (+y)
    assert (image[:, 20:] == 1).all() and (image[:, :20] == 0).all()
    behind = one(ObstacleMap(grid), 30.3, 30.2, -np.pi / 2)  # facing away from it
    # facing -y: y = 30.2 - (c - 14.5) >= 35 for c <= 9, the lowest columns
    assert (behind[:, :10] == 1).all() and (behind[:, 10:] == 0).all()


def test_off_a_bounded_map_is_obstacle_and_free_space_is_empty():
    empty = ObstacleMap(np.zeros((40, 40), dtype=bool))
    image = one(empty, 3.4, 20.5, 0.0)
    # forward = c - 14.5 reaches x < 0 for c <= 11
    assert (image[:, :11] == 1).all() and (image[:, 12:] == 0).all()
    assert image.dtype == np.uint8
    free = render_images(ObstacleMap.free_space(), np.zeros(3), np.zeros(3), np.ones(3))
    assert free.shape == (3, W, W) and not free.any()


def test_periodic_map_wraps_like_a_tiled_bounded_map():
    rng = np.random.default_rng(4)
    grid = rng.random((17, 23)) < 0.3
    periodic = ObstacleMap(grid, periodic=True)
    tiled = ObstacleMap(np.tile(grid, (5, 5)))  # centre tile +- 2 periods > reach 21.2 a
    n = 50
    x = rng.uniform(0, 23, n)
    y = rng.uniform(0, 17, n)
    theta = rng.uniform(-np.pi, np.pi, n)
    wrapped = render_images(periodic, x, y, theta)
    np.testing.assert_array_equal(wrapped, render_images(tiled, x + 46, y + 34, theta))
    # unwrapped positions a few periods away see the same
    np.testing.assert_array_equal(wrapped, render_images(periodic, x - 46, y + 51, theta))


def random_poses(rng, n, width, height):
    """Poses anywhere on the map, many near its edges (so off-map pixels are in view)."""
    return (rng.uniform(0, width, n), rng.uniform(0, height, n), rng.uniform(-10, 10, n))


def test_rotating_map_and_pose_by_90_degrees_changes_nothing():
    rng = np.random.default_rng(5)
    rows, cols = 31, 44
    grid = rng.random((rows, cols)) < 0.25
    # world (x, y) -> (rows - y, x): new grid[r', c'] = grid[rows - 1 - c', r']
    rotated_grid = grid.T[:, ::-1]
    x, y, theta = random_poses(rng, 200, cols, rows)
    tx, ty = rng.uniform(-50, 100, 200), rng.uniform(-50, 100, 200)
    for periodic in (False, True):
        a = render_images(ObstacleMap(grid, periodic=periodic), x, y, theta)
        b = render_images(ObstacleMap(rotated_grid, periodic=periodic), rows - y, x,
                          theta + np.pi / 2)
        np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(
        body_frame_goal_offset(x, y, theta, tx, ty),
        body_frame_goal_offset(rows - y, x, theta + np.pi / 2, rows - ty, tx),
        atol=1e-4,
    )


def test_translating_map_and_pose_changes_nothing():
    rng = np.random.default_rng(6)
    grid = rng.random((25, 35)) < 0.25
    x, y, theta = random_poses(rng, 200, 35, 25)
    a = render_images(ObstacleMap(grid), x, y, theta)
    # padding with obstacle cells is indistinguishable from off-map
    padded = np.pad(grid, ((7, 7), (4, 4)), constant_values=True)
    np.testing.assert_array_equal(a, render_images(ObstacleMap(padded), x + 4, y + 7, theta))
    # a periodic map rolled by (3 rows, 5 cols) seen from a pose moved by (5, 3)
    p = render_images(ObstacleMap(grid, periodic=True), x, y, theta)
    rolled = ObstacleMap(np.roll(grid, (3, 5), axis=(0, 1)), periodic=True)
    np.testing.assert_array_equal(p, render_images(rolled, x + 5, y + 3, theta))
    tx, ty = rng.uniform(-50, 100, 200), rng.uniform(-50, 100, 200)
    np.testing.assert_allclose(
        body_frame_goal_offset(x, y, theta, tx, ty),
        body_frame_goal_offset(x + 5, y + 3, theta, tx + 5, ty + 3),
        atol=1e-4,
    )


def test_cell_size_scales_the_map_not_the_pixels():
    grid = np.zeros((20, 20), dtype=bool)
    grid[:, 12:] = True  # x >= 12 cells
    image = one(ObstacleMap(grid, cell=2.0), 20.3, 20.0, 0.0)  # wall at x >= 24 a
    # forward = c - 14.5: x = 20.3 + c - 14.5 >= 24 from c = 19 on
    assert (image[:, 19:] == 1).all() and (image[:, :19] == 0).all()


def test_out_buffer_is_filled_and_checked():
    obstacle_map = ObstacleMap(np.eye(30, dtype=bool))
    x, y, theta = np.array([10.5, 20.5]), np.array([12.5, 3.5]), np.array([0.1, 2.0])
    out = np.full((2, W, W), 7, dtype=np.uint8)
    result = render_images(obstacle_map, x, y, theta, out=out)
    assert result is out and set(np.unique(out)) <= {0, 1}
    np.testing.assert_array_equal(out, render_images(obstacle_map, x, y, theta))
    with pytest.raises(ValueError):
        render_images(obstacle_map, x, y, theta, out=np.empty((2, W, W + 1), dtype=np.uint8))


def test_proxy_target_projects_far_targets_onto_the_sensor_radius():
    x, y, theta = np.array([5.0, 5.0]), np.array([5.0, 5.0]), np.array([0.0, np.pi / 2])
    far = body_frame_goal_offset(x, y, theta, np.array([105.0, 5.0]), np.array([5.0, 105.0]))
    # both straight ahead, 100 a away: on the circle of radius W, in front
    np.testing.assert_allclose(far, [[W, 0.0], [W, 0.0]], atol=1e-5)
    near = body_frame_goal_offset(x, y, theta, np.array([8.0, 8.0]), np.array([9.0, 9.0]))
    # (3, 4) in the world: ahead-left for theta = 0; for theta = pi/2 forward 4, right 3
    np.testing.assert_allclose(near, [[3.0, 4.0], [4.0, -3.0]], atol=1e-5)
    oblique = body_frame_goal_offset(x[:1], y[:1], theta[:1], np.array([-55.0]), np.array([-75.0]))
    np.testing.assert_allclose(np.hypot(*oblique[0]), W, rtol=1e-6)
    np.testing.assert_allclose(oblique[0] / W, [-0.6, -0.8], atol=1e-6)
