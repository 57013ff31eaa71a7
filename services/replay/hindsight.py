"""Per-episode bookkeeping for hindsight relabelling with the "future" strategy.

Each episode keeps the slots of its transitions in arrival order (actors send an episode's
steps in order). Because eviction is FIFO, every transition that arrived after one still in
the buffer is in the buffer too, so "a uniformly chosen transition at the same or a later
step of the same episode" is a uniform pick from that episode's list from the transition's
own position to the end. Inserts and evictions handle a whole chunk, grouped by episode.
"""

from __future__ import annotations

import numpy as np


class _Episode:
    """Slots in arrival order; positions are logical (they survive compaction)."""

    __slots__ = ("base", "end", "slots", "start")

    def __init__(self) -> None:
        self.slots = np.empty(8, dtype=np.int64)
        self.base = 0  # logical position of slots[0]
        self.start = 0  # first logical position still in the buffer
        self.end = 0  # one past the last logical position

    def append(self, slots: np.ndarray) -> int:
        """Append slots; return the logical position of the first."""
        need = self.end - self.base + len(slots)
        if need > len(self.slots):
            live = self.slots[self.start - self.base : self.end - self.base]
            grown = np.empty(max(8, 2 * (len(live) + len(slots))), dtype=np.int64)
            grown[: len(live)] = live
            self.slots, self.base = grown, self.start
        first = self.end
        self.slots[first - self.base : first - self.base + len(slots)] = slots
        self.end += len(slots)
        return first


def group_by(keys: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """Unique keys and, for each, the indices (in original order) holding it."""
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    cuts = np.flatnonzero(sorted_keys[1:] != sorted_keys[:-1]) + 1
    return sorted_keys[np.r_[0, cuts]], np.split(order, cuts)


class EpisodeIndex:
    """episode id -> its slots in arrival order; `position[slot]` is the slot's place."""

    def __init__(self, capacity: int) -> None:
        self._episodes: dict[int, _Episode] = {}
        self.position = np.zeros(capacity, dtype=np.int64)

    def __len__(self) -> int:
        return len(self._episodes)

    def add(self, episode_ids: np.ndarray, slots: np.ndarray) -> None:
        """Record newly written slots (in arrival order) of their episodes."""
        keys, groups = group_by(episode_ids)
        for key, idx in zip(keys.tolist(), groups, strict=True):
            episode = self._episodes.get(key)
            if episode is None:
                episode = self._episodes[key] = _Episode()
            first = episode.append(slots[idx])
            self.position[slots[idx]] = np.arange(first, first + len(idx))

    def evict(self, episode_ids: np.ndarray, slots: np.ndarray) -> None:
        """Forget slots about to be overwritten (the oldest of their episodes)."""
        keys, groups = group_by(episode_ids)
        for key, idx in zip(keys.tolist(), groups, strict=True):
            episode = self._episodes.get(key)
            if episode is None:
                continue
            episode.start = max(episode.start, int(self.position[slots[idx]].max()) + 1)
            if episode.start >= episode.end:
                del self._episodes[key]

    def future(
        self, episode_ids: np.ndarray, slots: np.ndarray, rng: np.random.Generator
    ) -> np.ndarray:
        """For each slot, a uniformly chosen slot of its episode at or after it (-1 if none)."""
        out = np.full(len(slots), -1, dtype=np.int64)
        draws = rng.random(len(slots))
        positions = self.position[slots]
        for i, (key, pos, u) in enumerate(
            zip(episode_ids.tolist(), positions.tolist(), draws.tolist(), strict=True)
        ):
            episode = self._episodes.get(key)
            if episode is None or not episode.start <= pos < episode.end:
                continue
            pick = pos + int(u * (episode.end - pos))
            out[i] = episode.slots[pick - episode.base]
        return out
