"""Body-frame sensing: the neighbourhood image and the (proxy) target position."""

from __future__ import annotations

import numpy as np
from numba import njit

from common.params import SENSOR_WIDTH


def body_frame_target(
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    target_x: np.ndarray,
    target_y: np.ndarray,
    radius: float = float(SENSOR_WIDTH),
) -> np.ndarray:
    """Target offset in the body frame, float32 (N, 2) as (forward, left).

    A target farther than `radius` is projected radially onto the circle of that radius:
    the paper's local proxy target (no global planner).
    """
    dx = np.asarray(target_x, dtype=np.float64) - np.asarray(x, dtype=np.float64)
    dy = np.asarray(target_y, dtype=np.float64) - np.asarray(y, dtype=np.float64)
    c, s = np.cos(theta), np.sin(theta)
    forward = c * dx + s * dy
    left = -s * dx + c * dy
    dist = np.hypot(forward, left)
    scale = np.where(dist > radius, radius / np.maximum(dist, 1e-12), 1.0)
    return np.stack([forward * scale, left * scale], axis=-1).astype(np.float32)


@njit(cache=True)
def _render_kernel(grid, cell, periodic, unbounded, x, y, theta, width, out):  # pragma: no cover
    if unbounded:  # free space: nothing to see
        out[:] = 0
        return
    rows, cols = grid.shape
    half = (width - 1) / 2.0
    inv = 1.0 / cell
    for i in range(x.shape[0]):
        c, s = np.cos(theta[i]), np.sin(theta[i])
        for r in range(width):
            left = r - half
            for k in range(width):
                forward = k - half
                px = x[i] + forward * c - left * s
                py = y[i] + forward * s + left * c
                col = int(np.floor(px * inv))
                row = int(np.floor(py * inv))
                if periodic:
                    col %= cols
                    row %= rows
                elif col < 0 or row < 0 or col >= cols or row >= rows:
                    out[i, r, k] = 1
                    continue
                out[i, r, k] = 1 if grid[row, col] else 0


def render_images(
    obstacle_map,
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    width: int = SENSOR_WIDTH,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Body-frame neighbourhood images, uint8 (N, W, W) of 0/1 (1 = obstacle or off-map).

    `image[r, c]` is the map at body-frame offset forward = c - (W-1)/2, left = r - (W-1)/2
    (in a), sampled at the rotated pixel centre: drawn with origin='lower' the particle faces
    right, and a wall on its left fills the highest-index rows.
    """
    x, y, theta = (np.ascontiguousarray(a, dtype=np.float64).reshape(-1) for a in (x, y, theta))
    n = x.shape[0]
    if out is None:
        out = np.empty((n, width, width), dtype=np.uint8)
    grid = np.ascontiguousarray(obstacle_map.grid, dtype=np.bool_)
    _render_kernel(grid, float(obstacle_map.cell), bool(obstacle_map.periodic),
                   bool(obstacle_map.unbounded), x, y, theta, int(width), out)
    return out
