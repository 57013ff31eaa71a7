"""Reverb's SampleToInsertRatio: keep samples per insert near a target, within a tolerance.

With diff = inserts * samples_per_insert - samples, inserts wait while diff exceeds
samples_per_insert * min_size + tolerance (the learner lags), and samples wait
while diff is below samples_per_insert * min_size - tolerance (the actors lag)
or while fewer than min_size transitions are stored.

Unlike Reverb, which checks the state *after* a single-item operation, a whole chunk or
batch is admitted when the state *before* it is inside the bounds. The two conditions then
can never both fail (that would need diff > max and diff < min), so large chunks and
batches cannot deadlock each other, and each overshoots by at most one chunk or batch.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class SampleToInsertRatio:
    samples_per_insert: float
    """Target transitions sampled per transition inserted; 0 disables the ratio."""
    min_size: int
    """No sampling until this many transitions are stored."""
    tolerance: float
    """Tolerance, in sampled transitions, around the target ratio."""
    inserts: int = 0
    samples: int = 0

    @property
    def diff(self) -> float:
        return self.inserts * self.samples_per_insert - self.samples

    def can_insert(self, size: int) -> bool:
        if self.samples_per_insert <= 0 or size < self.min_size:
            return True
        return self.diff <= self.samples_per_insert * self.min_size + self.tolerance

    def can_sample(self, size: int) -> bool:
        if size < max(1, self.min_size):
            return False
        if self.samples_per_insert <= 0:
            return True
        return self.diff >= self.samples_per_insert * self.min_size - self.tolerance

    def inserted(self, n: int) -> None:
        self.inserts += n

    def sampled(self, n: int) -> None:
        self.samples += n
