"""Exploration for actors: the Ape-X epsilon ladder and the start-target curriculum."""

from __future__ import annotations

import numpy as np


def ladder_epsilons(
    base: float, alpha: float, ladder_size: int, num_envs: int, actor_id: int
) -> np.ndarray:
    """Ape-X epsilons eps_i = base^(1 + alpha * i / (N - 1)) for this actor's particles.

    One ladder of N rungs is shared by every particle of every actor. Each actor spreads its
    particles evenly over the whole ladder, so even a single actor explores at many rates,
    and actors are offset from each other so that together they fill the rungs in between.
    """
    if ladder_size < 2:
        return np.full(num_envs, base)
    stride = ladder_size / num_envs
    # Golden-ratio offsets keep any number of actors interleaved without knowing the count.
    offset = (actor_id * 0.6180339887498949 % 1.0) * stride
    rungs = np.floor(np.arange(num_envs) * stride + offset).astype(np.int64) % ladder_size
    return base ** (1.0 + alpha * rungs / (ladder_size - 1))


def curriculum_range(
    progress: float, start: tuple[float, float], end: tuple[float, float]
) -> tuple[float, float]:
    """Start-target distance range, linear from `start` (progress 0) to `end` (progress 1)."""
    p = float(np.clip(progress, 0.0, 1.0))
    return (start[0] + p * (end[0] - start[0]), start[1] + p * (end[1] - start[1]))


def epsilon_greedy(
    greedy: np.ndarray, epsilons: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """Per-particle epsilon-greedy over two actions."""
    explore = rng.random(greedy.shape[0]) < epsilons
    return np.where(explore, rng.integers(0, 2, greedy.shape[0]), greedy).astype(np.int64)
