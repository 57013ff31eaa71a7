"""Fixed-seed navigation tasks for the figures: start-goal pairs picked by distance."""

from __future__ import annotations

import numpy as np

from colloidnav.common.sim.maps import ObstacleMap
from colloidnav.common.sim.shortest_path import shortest_path


def pick_task(
    obstacle_map: ObstacleMap,
    rng: np.random.Generator,
    distance: tuple[float, float],
    tries: int = 12,
    detour: bool = True,
) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """A start (2,), goal (2,), L_s and the shortest path (K, 2), Euclidean distance in
    `distance`. With `detour`, of `tries` candidate pairs the one whose shortest path bends
    most (largest L_s / distance): the figure should show obstacles being circumvented."""
    lo, hi = distance
    if obstacle_map.unbounded:
        start = np.array([30.0, 30.0])
        r, phi = rng.uniform(lo, hi), rng.uniform(0, 2 * np.pi)
        goal = start + r * np.array([np.cos(phi), np.sin(phi)])
        length, path = shortest_path(obstacle_map, start, goal)
        return start, goal, length, path
    best: tuple[float, tuple] | None = None
    for _ in range(200):
        start = obstacle_map.sample_free(rng, 1, margin=1.5)[0]
        cands = obstacle_map.sample_free(rng, 64, margin=1.5)
        d = np.hypot(*(cands - start).T)
        ok = np.flatnonzero((d >= lo) & (d <= hi))
        if ok.size == 0:
            continue
        goal = cands[ok[0]]
        length, path = shortest_path(obstacle_map, start, goal)
        if not np.isfinite(length):
            continue
        score = length / d[ok[0]] if detour else 1.0
        if best is None or score > best[0]:
            best = (score, (start, goal, length, path))
        tries -= 1
        if tries <= 0:
            break
    if best is None:
        raise ValueError(f"{obstacle_map.name}: no connected start-goal pair at {distance} a")
    return best[1]


def starts_by_length(
    obstacle_map: ObstacleMap,
    goal: np.ndarray,
    lengths: tuple[float, ...],
    rng: np.random.Generator,
    candidates: int = 400,
    tolerance: float = 2.5,
) -> tuple[np.ndarray, np.ndarray]:
    """Start points whose shortest path to `goal` is closest to each wanted L_s.

    Returns starts (M, 2) and their L_s (M,) for the wanted lengths some candidate matches
    within `tolerance` a (the map may not offer the longest ones).
    """
    pts = obstacle_map.sample_free(rng, candidates, margin=1.5)
    ls = np.array([shortest_path(obstacle_map, p, goal)[0] for p in pts])
    starts, found = [], []
    for want in lengths:
        err = np.abs(ls - want)
        i = int(np.argmin(err))
        if err[i] <= tolerance:
            starts.append(pts[i])
            found.append(ls[i])
    return np.array(starts).reshape(-1, 2), np.array(found)
