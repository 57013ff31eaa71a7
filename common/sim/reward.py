"""The paper's reward R(s): 1 within TARGET_RADIUS of the target, else 0.

One function shared by the environments and by hindsight relabelling in the replay server,
so that relabelled rewards are exactly what the environment would have paid.
"""

from __future__ import annotations

import numpy as np

from colloidnav.common.params import TARGET_RADIUS


def reached(achieved_xy: np.ndarray, desired_xy: np.ndarray) -> np.ndarray:
    """Boolean array (...,): achieved position within TARGET_RADIUS of the desired one."""
    d = np.asarray(achieved_xy, dtype=np.float64) - np.asarray(desired_xy, dtype=np.float64)
    return np.einsum("...i,...i->...", d, d) < TARGET_RADIUS**2


def compute_reward(
    achieved_goal: np.ndarray, desired_goal: np.ndarray, info: object = None
) -> np.ndarray:
    """Vectorised R: float32 array (...,) of 0/1 (gymnasium-robotics GoalEnv signature)."""
    return reached(achieved_goal, desired_goal).astype(np.float32)
