"""Transition id -> slot, as an open-addressing hash table in two numpy arrays (numba).

A Python dict of 500,000 ids costs about 80 MB; this costs 16 bytes per table cell (two
cells per transition). Linear probing; deletions leave tombstones, and the table is rebuilt
from the live ids when tombstones make probe chains long.
"""

from __future__ import annotations

import numpy as np
from numba import njit

EMPTY = -1
TOMBSTONE = -2


class IdIndex:
    def __init__(self, capacity: int) -> None:
        self.bits = max(4, (2 * capacity - 1).bit_length())
        self.keys = np.zeros(1 << self.bits, dtype=np.uint64)
        self.slots = np.full(1 << self.bits, EMPTY, dtype=np.int64)
        self._filled = np.zeros(1, dtype=np.int64)  # live cells + tombstones

    @property
    def nbytes(self) -> int:
        return self.keys.nbytes + self.slots.nbytes

    @property
    def max_filled(self) -> int:
        """Live cells plus tombstones allowed before a rebuild (probe chains stay short)."""
        return 3 * len(self.keys) // 4

    def filled_after(self, n: int) -> int:
        """Upper bound on filled cells after inserting n more ids."""
        return int(self._filled[0]) + n

    def insert(self, ids: np.ndarray, slots: np.ndarray) -> None:
        """Map ids to slots; a repeated id maps to its newest slot.

        The caller rebuilds before `max_filled` is passed (the buffer holds at most
        `capacity` live ids). A full table raises ValueError instead of probing forever."""
        _insert(self.keys, self.slots, self._filled, self.bits, _u64(ids), _i64(slots))

    def remove(self, ids: np.ndarray, slots: np.ndarray) -> None:
        """Forget id -> slot pairs (an id since re-mapped to another slot stays)."""
        _remove(self.keys, self.slots, self.bits, _u64(ids), _i64(slots))

    def lookup(self, ids: np.ndarray) -> np.ndarray:
        """Slot of each id, -1 if absent."""
        out = np.empty(len(ids), dtype=np.int64)
        _lookup(self.keys, self.slots, self.bits, _u64(ids), out)
        return out

    def rebuild(self, ids: np.ndarray, slots: np.ndarray) -> None:
        """Start over from the live pairs (in arrival order, so the newest wins)."""
        self.keys[:] = 0
        self.slots[:] = EMPTY
        self._filled[0] = 0
        self.insert(ids, slots)


def _u64(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.uint64)


def _i64(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.int64)


@njit(cache=True)
def _home(key, bits):  # pragma: no cover - compiled
    # Fibonacci hashing: the top bits of key * 2^64 / golden ratio.
    return np.int64((key * np.uint64(0x9E3779B97F4A7C15)) >> np.uint64(64 - bits))


@njit(cache=True)
def _insert(keys, slots, filled, bits, ids, new_slots):  # pragma: no cover - compiled
    mask = (1 << bits) - 1
    for j in range(ids.size):
        key = ids[j]
        i = _home(key, bits)
        free = -1
        found = False
        for _ in range(mask + 1):  # at most every cell once: a full table has no EMPTY
            if slots[i] == EMPTY:
                break
            if slots[i] >= 0 and keys[i] == key:
                found = True
                break
            if slots[i] == TOMBSTONE and free < 0:
                free = i
            i = (i + 1) & mask
        if not found:
            if free >= 0:
                i = free
            elif slots[i] == EMPTY:
                filled[0] += 1
            else:
                raise ValueError("the id table is full; rebuild it first")
        keys[i] = key
        slots[i] = new_slots[j]


@njit(cache=True)
def _remove(keys, slots, bits, ids, old_slots):  # pragma: no cover - compiled
    mask = (1 << bits) - 1
    for j in range(ids.size):
        key = ids[j]
        i = _home(key, bits)
        for _ in range(mask + 1):  # at most every cell once: a full table has no EMPTY
            if slots[i] == EMPTY:
                break
            if keys[i] == key and slots[i] >= 0:
                if slots[i] == old_slots[j]:
                    slots[i] = TOMBSTONE
                break
            i = (i + 1) & mask


@njit(cache=True)
def _lookup(keys, slots, bits, ids, out):  # pragma: no cover - compiled
    mask = (1 << bits) - 1
    for j in range(ids.size):
        key = ids[j]
        i = _home(key, bits)
        out[j] = -1
        for _ in range(mask + 1):
            if slots[i] == EMPTY:
                break
            if keys[i] == key and slots[i] >= 0:
                out[j] = slots[i]
                break
            i = (i + 1) & mask
