"""What a new episode draws: its map, when a map family stands for fresh maps
(`FreshMaps`), and its task, a free start pose and a free goal (`sample_tasks`)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from colloidnav.common.config import EvaluatorConfig
from colloidnav.common.sim.maps import ObstacleMap

__all__ = ["DEFAULT_DISTANCE_RANGE", "FreshMaps", "sample_tasks"]

_LO, _HI = EvaluatorConfig().distance_range
DEFAULT_DISTANCE_RANGE: tuple[float, float] = (float(_LO), float(_HI))
"""Start-goal distance of random tasks, in a (the evaluation range)."""

def sample_tasks(
    obstacle_map: ObstacleMap,
    n: int,
    rng: np.random.Generator,
    distance_range: tuple[float, float],
) -> tuple[np.ndarray, np.ndarray]:
    """Random free starts (n, 3) and free goals (n, 2) at a distance within the range."""
    lo, hi = distance_range
    if not 0 <= lo <= hi:
        raise ValueError(f"distance range must satisfy 0 <= lo <= hi, got {distance_range}")
    starts = np.empty((n, 3))
    goals = np.empty((n, 2))
    starts[:, 2] = rng.uniform(0.0, 2 * np.pi, n)
    if obstacle_map.unbounded:
        starts[:, :2] = obstacle_map.sample_free(rng, n)
        # Uniform in the annulus' area, so short and long tasks are weighted as on a map.
        r = np.sqrt(rng.uniform(lo**2, hi**2, n))
        phi = rng.uniform(0.0, 2 * np.pi, n)
        goals[:] = starts[:, :2] + np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1)
        return starts, goals
    # n uniforms drawn and not used: each seed keeps the tasks its figures were measured on
    rng.random(n)
    for i in range(n):
        for _ in range(200):
            start = obstacle_map.sample_free(rng, 1)[0]
            candidates = obstacle_map.sample_free(rng, 64)
            d = np.hypot(*(candidates - start).T)
            ok = np.flatnonzero((d >= lo) & (d <= hi))
            if ok.size:
                starts[i, :2] = start
                goals[i] = candidates[rng.choice(ok)]
                break
        else:
            raise ValueError(
                f"map {obstacle_map.name!r} has no free start-goal pair at distance "
                f"{lo}-{hi} a"
            )
    return starts, goals


class FreshMaps:
    """Maps of one family for a vector env, drawn anew as episodes use them up.

    `slots` maps are in use at a time; one that has started `episodes_per_map` episodes is
    retired and a fresh one (a new seed from the env's generator) takes its place in `maps`
    (the env's list), in the entry of a retired map that no particle is on any more, or a
    new one.
    """

    def __init__(self, maps: list[ObstacleMap], make: Callable[[int], ObstacleMap],
                 slots: int, episodes_per_map: int) -> None:
        if slots < 1 or episodes_per_map < 1:
            raise ValueError("fresh maps need slots >= 1 and episodes_per_map >= 1")
        self.maps, self.make = maps, make
        self.episodes_per_map = episodes_per_map
        self.slots = slots
        self.active: list[int] = []  # entries of `maps` that new episodes may draw
        self.used: dict[int, int] = {}  # episodes started per active entry
        self.retired: list[int] = []
        self.made = 0

    def restart(self) -> None:
        """Retire every map in use (on env.reset(seed=...): fresh maps from the new seed)."""
        for entry in self.active:
            self.retired.append(entry)
        self.active, self.used = [], {}

    def _fresh(self, rng: np.random.Generator, map_index: np.ndarray) -> int:
        seed = int(rng.integers(2**62))
        fresh = self.make(seed)
        self.made += 1
        on = set(np.unique(map_index).tolist())
        for k, entry in enumerate(self.retired):
            if entry not in on:
                del self.retired[k]
                self.maps[entry] = fresh
                return entry
        self.maps.append(fresh)
        return len(self.maps) - 1

    def draw(self, particles: np.ndarray, rng: np.random.Generator,
             map_index: np.ndarray) -> np.ndarray:
        """An entry of `maps` for each particle starting an episode on this family, with the
        env's generator; `map_index` is the entry every particle is on now."""
        out = np.empty(particles.size, dtype=np.int64)
        for i in range(particles.size):
            while len(self.active) < self.slots:
                entry = self._fresh(rng, map_index)
                self.active.append(entry)
                self.used[entry] = 0
            entry = self.active[int(rng.integers(len(self.active)))]
            out[i] = entry
            self.used[entry] += 1
            if self.used[entry] >= self.episodes_per_map:
                self.active.remove(entry)
                del self.used[entry]
                self.retired.append(entry)
        return out
