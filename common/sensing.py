"""Body-frame sensing: the neighbourhood image and the (proxy) target position."""

from __future__ import annotations

import numpy as np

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
