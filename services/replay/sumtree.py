"""Sum tree (and min tree) over priorities, with vectorised updates and prefix-sum search."""

from __future__ import annotations

import numpy as np


class SumTree:
    """Binary tree in one array: node i has children 2i and 2i+1; leaves start at `leaves`.

    Holds a sum tree for proportional sampling and a min tree for the largest importance
    weight. Every operation takes arrays, so a batch costs one numpy pass per tree level.
    """

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError("capacity must be >= 1")
        self.capacity = capacity
        self.leaves = 1 << max(0, (capacity - 1).bit_length())
        self.depth = self.leaves.bit_length() - 1
        self._sum = np.zeros(2 * self.leaves)
        self._min = np.full(2 * self.leaves, np.inf)

    @property
    def total(self) -> float:
        return float(self._sum[1])

    @property
    def min(self) -> float:
        """Smallest priority ever set on a leaf still holding one (inf when empty)."""
        return float(self._min[1])

    def get(self, index: np.ndarray) -> np.ndarray:
        return self._sum[np.asarray(index) + self.leaves]

    def set(self, index: np.ndarray, value: np.ndarray) -> None:
        """Set leaves `index` to `value` (non-negative) and refresh their ancestors."""
        index = np.asarray(index, dtype=np.int64)
        if index.size == 0:
            return
        node = index + self.leaves
        self._sum[node] = value
        self._min[node] = value
        node = np.unique(node)
        while node[0] > 1:
            node = node >> 1
            # `node` stays sorted, so adjacent duplicates are all the duplicates.
            keep = np.empty(len(node), dtype=bool)
            keep[0] = True
            np.not_equal(node[1:], node[:-1], out=keep[1:])
            node = node[keep]
            left, right = node << 1, (node << 1) + 1
            self._sum[node] = self._sum[left] + self._sum[right]
            self._min[node] = np.minimum(self._min[left], self._min[right])

    def find(self, mass: np.ndarray) -> np.ndarray:
        """Leaf index whose prefix-sum interval holds each `mass` in [0, total)."""
        mass = np.array(mass, dtype=np.float64)
        node = np.ones(len(mass), dtype=np.int64)
        for _ in range(self.depth):
            left = node << 1
            left_sum = self._sum[left]
            # Going right needs mass there: rounding must never land on an empty leaf.
            right = (mass >= left_sum) & (self._sum[left + 1] > 0)
            mass -= np.where(right, left_sum, 0.0)
            node = left + right
        return node - self.leaves

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n leaves drawn with probability proportional to their value (stratified)."""
        total = self._sum[1]
        if not total > 0:
            raise ValueError("cannot sample from an empty tree")
        mass = (np.arange(n) + rng.random(n)) * (total / n)
        return self.find(np.minimum(mass, np.nextafter(total, 0)))

    def leaf_values(self) -> np.ndarray:
        return self._sum[self.leaves : self.leaves + self.capacity].copy()
