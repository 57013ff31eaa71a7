"""Per-episode bookkeeping for hindsight relabelling with the "future" strategy.

Each episode keeps the slots of its transitions in arrival order (actors send an episode's
steps in order). Because eviction is FIFO, every transition that arrived after one still in
the buffer is in the buffer too, so "a uniformly chosen transition at the same or a later
step of the same episode" is a uniform pick from that episode's list from the transition's
own position to the end. Inserts and evictions group a whole chunk by episode at once; the
only per-item Python work is an array lookup at sample time.
"""

from __future__ import annotations

from array import array

import numpy as np


class _Episode:
    """Slots in arrival order; positions are logical, so they survive compaction."""

    __slots__ = ("base", "end", "slots", "start")

    def __init__(self) -> None:
        self.slots = array("q")  # 8 bytes a slot, cheap item access
        self.base = 0  # logical position of slots[0]
        self.start = 0  # first logical position still in the buffer
        self.end = 0  # one past the last logical position

    def compact(self) -> None:
        """Drop evicted slots once they are most of the list."""
        dead = self.start - self.base
        if dead > 64 and dead > len(self.slots) // 2:
            del self.slots[:dead]
            self.base = self.start


def _groups(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[int]]:
    """Stable sort order, group starts and lengths (in that order), and the group keys."""
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    starts = np.flatnonzero(np.r_[True, sorted_keys[1:] != sorted_keys[:-1]])
    lengths = np.diff(np.r_[starts, len(keys)])
    return order, starts, lengths, sorted_keys[starts].tolist()


class EpisodeIndex:
    """episode id -> its slots in arrival order; `position[slot]` is the slot's place."""

    def __init__(self, capacity: int) -> None:
        self._episodes: dict[int, _Episode] = {}
        self.position = np.zeros(capacity, dtype=np.int64)

    def __len__(self) -> int:
        return len(self._episodes)

    def add(self, episode_ids: np.ndarray, slots: np.ndarray) -> None:
        """Record newly written slots (in arrival order) of their episodes."""
        order, starts, lengths, keys = _groups(episode_ids)
        sorted_slots = np.ascontiguousarray(slots[order], dtype=np.int64)
        firsts = []
        episodes = self._episodes
        for key, a, n in zip(keys, starts.tolist(), lengths.tolist(), strict=True):
            episode = episodes.get(key)
            if episode is None:
                episode = episodes[key] = _Episode()
            firsts.append(episode.end)
            episode.slots.frombytes(sorted_slots[a : a + n].tobytes())
            episode.end += n
        rank = np.arange(len(slots)) - np.repeat(starts, lengths)
        self.position[sorted_slots] = np.repeat(firsts, lengths) + rank

    def evict(self, episode_ids: np.ndarray, slots: np.ndarray) -> None:
        """Forget slots about to be overwritten (the oldest of their episodes)."""
        order, starts, _, keys = _groups(episode_ids)
        newest = np.maximum.reduceat(self.position[slots[order]], starts).tolist()
        episodes = self._episodes
        for key, last in zip(keys, newest, strict=True):
            episode = episodes.get(key)
            if episode is None:
                continue
            episode.start = max(episode.start, last + 1)
            if episode.start >= episode.end:
                del episodes[key]
            else:
                episode.compact()

    def later(self, episode_ids: np.ndarray, slots: np.ndarray, offset: int) -> np.ndarray:
        """For each slot, the slot `offset` places later in its episode (-1 if none yet)."""
        out = [-1] * len(slots)
        episodes = self._episodes
        positions = self.position[slots].tolist()
        for i, (key, pos) in enumerate(zip(episode_ids.tolist(), positions, strict=True)):
            episode = episodes.get(key)
            if episode is not None and episode.start <= pos < pos + offset < episode.end:
                out[i] = episode.slots[pos + offset - episode.base]
        return np.array(out, dtype=np.int64)

    def future(
        self, episode_ids: np.ndarray, slots: np.ndarray, rng: np.random.Generator
    ) -> np.ndarray:
        """For each slot, a uniformly chosen slot of its episode at or after it (-1 if none)."""
        out = [-1] * len(slots)
        episodes = self._episodes
        positions = self.position[slots].tolist()
        draws = rng.random(len(slots)).tolist()
        for i, (key, pos, u) in enumerate(zip(episode_ids.tolist(), positions, draws, strict=True)):
            episode = episodes.get(key)
            if episode is not None and episode.start <= pos < episode.end:
                out[i] = episode.slots[pos - episode.base + int(u * (episode.end - pos))]
        return np.array(out, dtype=np.int64)
