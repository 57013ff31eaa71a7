"""An obstacle memory: every obstacle pixel a particle has seen this episode, drawn into its
body-frame image for networks that read it (`common.agent.experimental`, `fast-ray-memory`).

Each particle keeps a world-aligned canvas of 1 a cells, centred near it. Every observation
paints the obstacle pixels of its view into the canvas (its own sensing, placed by its own
pose: nothing it has not seen), then draws the canvas into bit 1 of the image (value 2) at
MEMORY_SCALE a per pixel, so the W x W image remembers 2W a around the particle. At the mouth
of a pocket deeper than half the view, which it has just left, the particle still "sees" the
pocket's closed end. A new episode starts with an empty canvas.

Images then have two bit planes on the wire and in replay (`MEMORY_PLANES`); goals relabelled
by hindsight keep their memory, which does not depend on the goal.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from colloidnav.common.sim.proxy import paint_view

MEMORY_VALUE = 2
"""Bit of a remembered-obstacle pixel in the image (obstacles in view are bit 0, value 1)."""
MEMORY_PLANES = 2
"""Bit planes of an image with the memory drawn in."""
MEMORY_SCALE = 2
"""A memory pixel spans MEMORY_SCALE x MEMORY_SCALE a: the W x W memory covers 2W a."""
CANVAS = 192
"""Canvas side (cells of 1 a) kept per particle, centred near the particle."""
RECENTRE = 48.0
"""When a particle is this far (a) from its canvas centre, the canvas shifts to centre it."""


@njit(cache=True)
def paint_kernel(image, x, y, theta, canvas, origin, rows, inv_cell, changed):
    """Obstacle pixels (bit 0) of image p, rendered at pose (x, y, theta)[p], into the
    (H, W) canvas rows[p] of `canvas` (cells 1 / inv_cell a wide, in canvas cells from
    origin[rows[p]]); changed[p] is set where a cell was new."""
    for p in range(image.shape[0]):
        q = rows[p]
        if paint_view(image, p, x[p], y[p], theta[p], canvas, q, inv_cell, origin[q, 0],
                      origin[q, 1]):
            changed[p] = True


@njit(cache=True)
def _draw_kernel(image, x, y, theta, canvas, origin, rows, scale, value):
    """Each pixel of image p, read at `scale` a per pixel, gets `value` if any cell of its
    scale x scale block in the canvas of particle rows[p] is a remembered obstacle."""
    n, width = image.shape[0], image.shape[1]
    side = canvas.shape[1]
    half = 0.5 * (width - 1)
    for p in range(n):
        q = rows[p]
        c, s = math.cos(theta[p]), math.sin(theta[p])
        for r in range(width):
            for k in range(width):
                # the block's centre, then its cells' centres around it
                fx = x[p] - origin[q, 0] + scale * ((k - half) * c - (r - half) * s)
                fy = y[p] - origin[q, 1] + scale * ((k - half) * s + (r - half) * c)
                hit = False
                for a in range(scale):
                    da = a + 0.5 - 0.5 * scale
                    for b in range(scale):
                        db = b + 0.5 - 0.5 * scale
                        i = math.floor(fx + da * c - db * s)
                        j = math.floor(fy + da * s + db * c)
                        if 0 <= i < side and 0 <= j < side and canvas[q, j, i]:
                            hit = True
                if hit:
                    image[p, r, k] |= value


class ObstacleMemory:
    """Per particle, a CANVAS x CANVAS boolean canvas of remembered obstacle cells (1 a)."""

    def __init__(self, n: int) -> None:
        self.canvas = np.zeros((n, CANVAS, CANVAS), dtype=bool)
        self.origin = np.full((n, 2), np.nan)  # world (x, y) of cell [0, 0]'s corner

    def reset(self, idx: np.ndarray | None = None) -> None:
        """Forget particles `idx` (default all): a new episode starts knowing nothing."""
        rows = slice(None) if idx is None else idx
        self.canvas[rows] = False
        self.origin[rows] = np.nan

    def _recentre(self, xy: np.ndarray, rows: np.ndarray) -> None:
        """Shift the canvases of particles `rows` at positions xy whose centre is far (or
        unset), keeping the cells that stay on them."""
        centre = self.origin[rows] + 0.5 * CANVAS
        far = ~(np.abs(xy - centre) < RECENTRE).all(axis=1)  # nan origin: far
        for row, pos in zip(rows[far], xy[far], strict=True):
            new = np.floor(pos) - CANVAS // 2
            old = self.origin[row]
            if np.isnan(old).any():
                self.origin[row] = new
                continue
            di, dj = (int(v) for v in new - old)  # cells moved in x, y
            kept = np.zeros((CANVAS, CANVAS), dtype=bool)
            src = self.canvas[row]
            if abs(di) < CANVAS and abs(dj) < CANVAS:
                kept[max(0, -dj) : CANVAS - max(0, dj), max(0, -di) : CANVAS - max(0, di)] = src[
                    max(0, dj) : CANVAS - max(0, -dj), max(0, di) : CANVAS - max(0, -di)
                ]
            self.canvas[row] = kept
            self.origin[row] = new

    def draw(self, image: np.ndarray, pose: np.ndarray, idx: np.ndarray | None = None) -> None:
        """Remember the obstacles in the freshly rendered images (len(idx), W, W) of particles
        `idx` (default all) at `pose`, then draw everything remembered into them as
        MEMORY_VALUE, in place."""
        rows = np.arange(len(self.canvas)) if idx is None else np.asarray(idx, dtype=np.int64)
        pose = np.asarray(pose, dtype=np.float64)
        self._recentre(pose[:, :2], rows)
        x, y, theta = (np.ascontiguousarray(pose[:, k]) for k in range(3))
        paint_kernel(image, x, y, theta, self.canvas, self.origin, rows, 1.0,
                     np.zeros(len(rows), dtype=np.bool_))
        _draw_kernel(image, x, y, theta, self.canvas, self.origin, rows, MEMORY_SCALE,
                     np.uint8(MEMORY_VALUE))


def reads_memory(net: object) -> bool:
    """Whether a network (None: no network) reads the obstacle memory from its image."""
    return bool(getattr(getattr(net, "inputs", None), "memory", False))
