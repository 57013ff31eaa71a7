"""The chunk ids (stream, seq) the replay has stored, so that resent chunks are stored once.

Per stream it keeps `low`, below or at which every seq is held, and the seqs held above it
(a sender resends in order, so these are few: the chunks accepted while an earlier one was
refused as queue_full). Both tables are capped: past `max_ahead` seqs above `low`, `low`
moves up to the smallest of them (the gap below it then reads as held); past `max_streams`
streams, the one heard from longest ago is forgotten. The ledger travels in the snapshot
(`state()` / `restore()`) and is rebuilt from the write-ahead log on restore.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

MAX_STREAMS = 4096
"""Streams remembered; the one heard from longest ago is forgotten first."""
MAX_AHEAD = 1024
"""Seqs held above a stream's low mark before the mark moves up."""


@dataclass
class _Stream:
    low: int = 0
    ahead: set[int] = field(default_factory=set)
    chunks: int = 0
    transitions: int = 0
    actor_id: int = 0


class ChunkLedger:
    def __init__(self, max_streams: int = MAX_STREAMS, max_ahead: int = MAX_AHEAD) -> None:
        self.max_streams = max_streams
        self.max_ahead = max_ahead
        self._streams: dict[int, _Stream] = {}
        self.evicted = 0
        """Streams forgotten because the table was full."""

    def __len__(self) -> int:
        return len(self._streams)

    def holds(self, stream: int, seq: int) -> bool:
        """True if chunk (stream, seq) was stored; seq 0 (no identity) never is."""
        s = self._streams.get(stream)
        return seq > 0 and s is not None and (seq <= s.low or seq in s.ahead)

    def add(self, stream: int, seq: int, n: int, actor_id: int = 0) -> None:
        """Record a stored chunk of n transitions (call only when `holds` was False)."""
        if seq <= 0:
            return
        s = self._streams.pop(stream, None) or _Stream()
        self._streams[stream] = s  # the newest end: eviction takes the oldest
        s.chunks += 1
        s.transitions += n
        s.actor_id = actor_id
        if seq == s.low + 1:
            s.low = seq
        else:
            s.ahead.add(seq)
        if len(s.ahead) > self.max_ahead:
            s.low = min(s.ahead)
        while s.ahead and min(s.ahead) <= s.low + 1:
            s.low = max(s.low, min(s.ahead))
            s.ahead.discard(min(s.ahead))
        while len(self._streams) > self.max_streams:
            del self._streams[next(iter(self._streams))]
            self.evicted += 1

    def rows(self, limit: int = 1000) -> list[dict]:
        """The newest streams as info-reply rows."""
        items = list(self._streams.items())[-limit:]
        return [
            {"stream": k, "actor_id": s.actor_id, "seq_low": s.low, "seqs_ahead": len(s.ahead),
             "chunks": s.chunks, "transitions": s.transitions}
            for k, s in items
        ]

    # ------------------------------------------------------------ snapshot support

    def state(self) -> dict[str, np.ndarray]:
        """Arrays for the snapshot (names start with `ledger_`)."""
        keys = list(self._streams)
        rows = [self._streams[k] for k in keys]
        ahead = [(k, q) for k, s in zip(keys, rows, strict=True) for q in sorted(s.ahead)]
        return {
            "ledger_streams": np.array(
                [[k, s.low, s.chunks, s.transitions, s.actor_id] for k, s in zip(
                    keys, rows, strict=True)], dtype=np.uint64,
            ).reshape(-1, 5),
            "ledger_ahead": np.array(ahead, dtype=np.uint64).reshape(-1, 2),
        }

    def restore(self, state: dict[str, np.ndarray]) -> None:
        """Load `state()` output; a snapshot without a ledger leaves it empty."""
        self._streams = {}
        for k, low, chunks, transitions, actor_id in state.get(
            "ledger_streams", np.zeros((0, 5), np.uint64)
        ).tolist():
            self._streams[k] = _Stream(low, set(), chunks, transitions, actor_id)
        for k, q in state.get("ledger_ahead", np.zeros((0, 2), np.uint64)).tolist():
            if k in self._streams:
                self._streams[k].ahead.add(q)
