"""n-step returns accumulated in the actor (Ape-X style), for `actor.n_step > 1`.

Each particle keeps its last n one-step transitions. A full window leaves as one transition
from its oldest state to its newest next state with the discounted reward sum; when an
episode ends every pending window is flushed, each shorter than n. The learner discounts the
bootstrap by gamma ** n_steps. (Hindsight relabelling applies to one-step transitions only.)
"""

from __future__ import annotations

from collections import deque

import numpy as np

NEXT_FIELDS = ("next_image", "next_pose", "terminated", "truncated", "next_goal_distance")


class NStepAccumulator:
    def __init__(self, n: int, gamma: float, num_envs: int) -> None:
        if n < 1:
            raise ValueError(f"n_step must be >= 1, got {n}")
        self.n = n
        self.gamma = gamma
        self.pending: list[deque[dict[str, np.ndarray]]] = [deque() for _ in range(num_envs)]

    def _combine(self, window: deque[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
        first, last = window[0], window[-1]
        row = dict(first)
        for name in NEXT_FIELDS:
            row[name] = last[name]
        row["reward"] = np.float32(
            sum(self.gamma**k * float(t["reward"]) for k, t in enumerate(window))
        )
        row["n_steps"] = np.uint8(len(window))
        return row

    def add(self, step: dict[str, np.ndarray]) -> dict[str, np.ndarray] | None:
        """One step of all particles in; the n-step transitions that are complete out."""
        done = step["terminated"] | step["truncated"]
        rows = []
        for j, window in enumerate(self.pending):
            window.append({name: values[j] for name, values in step.items()})
            if done[j]:
                while window:
                    rows.append(self._combine(window))
                    window.popleft()
            elif len(window) == self.n:
                rows.append(self._combine(window))
                window.popleft()
        if not rows:
            return None
        return {name: np.stack([r[name] for r in rows]) for name in rows[0]}
