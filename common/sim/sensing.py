"""Body-frame sensing: the neighbourhood image and the (proxy) goal offset.

Image convention: `image[r, c]` samples the map at body-frame offset forward = c - (W-1)/2,
left = r - (W-1)/2 (units of a), i.e. at world point
(x, y) + forward * (cos th, sin th) + left * (-sin th, cos th). Drawn with origin='lower' the
particle faces right; an obstacle on its left fills the highest-index rows. 1 = obstacle or
off a bounded map; periodic maps wrap; free space is all 0.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from colloidnav.common.params import PROXY_RADIUS, SENSOR_WIDTH
from colloidnav.common.sim.physics import GridMap, grid_as_uint8


def body_frame_goal_offset(
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    goal_x: np.ndarray,
    goal_y: np.ndarray,
    radius: float | np.ndarray = PROXY_RADIUS,
) -> np.ndarray:
    """The goal offset in the body frame, float32 (N, 2) as (forward, left).

    A goal farther than `radius` is projected radially onto the circle of that radius:
    the paper's local proxy goal (no global planner).
    """
    dx = np.asarray(goal_x, dtype=np.float64) - np.asarray(x, dtype=np.float64)
    dy = np.asarray(goal_y, dtype=np.float64) - np.asarray(y, dtype=np.float64)
    c, s = np.cos(theta), np.sin(theta)
    forward = c * dx + s * dy
    left = -s * dx + c * dy
    dist = np.hypot(forward, left)
    scale = np.where(dist > radius, radius / np.maximum(dist, 1e-12), 1.0)
    return np.stack([forward * scale, left * scale], axis=-1).astype(np.float32)


@njit(cache=True)
def _render_kernel(grid, inv_cell, periodic, x, y, theta, out):
    rows, cols = grid.shape
    n, width = out.shape[0], out.shape[1]
    half = 0.5 * (width - 1)
    for p in range(n):
        c = math.cos(theta[p])
        s = math.sin(theta[p])
        for r in range(width):
            left = r - half
            for k in range(width):
                forward = k - half
                fx = (x[p] + forward * c - left * s) * inv_cell
                fy = (y[p] + forward * s + left * c) * inv_cell
                if periodic:
                    fx -= math.floor(fx / cols) * cols
                    fy -= math.floor(fy / rows) * rows
                    # min: wrapping can round fx up to cols
                    out[p, r, k] = grid[min(int(fy), rows - 1), min(int(fx), cols - 1)]
                elif fx >= 0.0 and fy >= 0.0 and fx < cols and fy < rows:
                    out[p, r, k] = grid[int(fy), int(fx)]
                else:
                    out[p, r, k] = 1


def render_images(
    obstacle_map: GridMap,
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    width: int = SENSOR_WIDTH,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Body-frame images, uint8 (N, width, width) of 0/1, one per pose (x, y, theta).

    `out`, if given, must be C-contiguous uint8 of that shape; it is filled and returned.
    """
    x, y, theta = (np.ascontiguousarray(a, dtype=np.float64).reshape(-1) for a in (x, y, theta))
    if not x.shape == y.shape == theta.shape:
        raise ValueError("x, y, theta must have the same length")
    shape = (x.shape[0], int(width), int(width))
    if out is None:
        out = np.empty(shape, dtype=np.uint8)
    elif out.shape != shape or out.dtype != np.uint8 or not out.flags.c_contiguous:
        raise ValueError(f"out must be a C-contiguous uint8 array of shape {shape}")
    if obstacle_map.unbounded:
        out.fill(0)
        return out
    _render_kernel(
        grid_as_uint8(obstacle_map), 1.0 / float(obstacle_map.cell),
        bool(obstacle_map.periodic), x, y, theta, out,
    )
    return out


OVERLAY_RAY_HALF_WIDTH = 0.75
"""Pixels whose centre lies within this distance (a) of the particle-goal segment form the
ray channel of `overlay_goal`."""


@njit(cache=True)
def _overlay_kernel(image, offset, ray_half_width, disc_radius, out):
    n, width = out.shape[0], out.shape[1]
    half = 0.5 * (width - 1)
    ray2, disc2 = ray_half_width * ray_half_width, disc_radius * disc_radius
    for b in range(n):
        tf, tl = offset[b, 0], offset[b, 1]
        length2 = max(tf * tf + tl * tl, 1e-6)
        for r in range(width):
            pl = r - half
            for c in range(width):
                pf = c - half
                along = min(max((pf * tf + pl * tl) / length2, 0.0), 1.0)
                df, dl = pf - along * tf, pl - along * tl
                ef, el = pf - tf, pl - tl
                out[b, r, c, 0] = 1.0 if image[b, r, c] & 1 else 0.0
                out[b, r, c, 1] = 1.0 if df * df + dl * dl <= ray2 else 0.0
                out[b, r, c, 2] = 1.0 if ef * ef + el * el <= disc2 else 0.0


def overlay_goal(
    image: np.ndarray, goal_offset: np.ndarray, disc_radius: float = 2.0
) -> np.ndarray:
    """Images (N, W, W) with the body-frame goal offsets (N, 2) drawn in: float32
    (N, W, W, 3), channels last (the layout the CPU convolutions want). Channel 0 is the
    obstacles; 1 the straight segment from the particle to the (proxy) goal (pixels within
    OVERLAY_RAY_HALF_WIDTH of it); 2 the goal's disc of `disc_radius` (empty when the goal is
    out of view). Pixel (r, c) is at body-frame offset as in the image."""
    image = np.ascontiguousarray(image)
    n, width = image.shape[0], image.shape[1]
    goal_offset = np.ascontiguousarray(goal_offset, dtype=np.float64).reshape(n, 2)
    out = np.empty((n, width, width, 3), dtype=np.float32)
    _overlay_kernel(image, goal_offset, OVERLAY_RAY_HALF_WIDTH, float(disc_radius), out)
    return out
