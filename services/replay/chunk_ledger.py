"""The chunk ids the replay has stored, so that resent chunks are stored once.

A chunk's id is (sender, stream, seq): the sender is the name of the CURVE key that sent it
(`common.wire.keys.sender_of`: an actor's own key, or a role's shared key), "" without keys,
so that an actor cannot pre-empt another's (stream, seq) by inserting under its stream ids
first. Chunks restored from the write-ahead log come back under their sender (a log record
names it), so a chunk logged before a crash is not stored twice when its sender resends it
after, and another sender's chunk of the same (stream, seq) is still stored.

Per (sender, stream) it keeps `low`, below or at which every seq is held, and the seqs held above it
(a sender resends in order, so these are few: the chunks accepted while an earlier one was
refused as queue_full). Both tables are capped: past `max_ahead` seqs above `low`, `low`
moves up to the smallest of them (the gap below it then reads as held); past `max_streams`
streams, the one heard from longest ago is forgotten. The ledger travels in the snapshot
(`state()` / `restore()`: the senders' names in `ledger_senders`, which rows are whose in
`ledger_owners`, the seqs above a named sender's mark in `ledger_ahead_owned`; a snapshot
without them reads as every row sender "") and is rebuilt from the write-ahead log on restore.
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
        self._streams: dict[tuple[str, int], _Stream] = {}
        self.evicted = 0
        """Streams forgotten because the table was full."""

    def __len__(self) -> int:
        return len(self._streams)

    def holds(self, stream: int, seq: int, sender: str = "") -> bool:
        """True if chunk (sender, stream, seq) was stored (the write-ahead log restores each
        chunk under its sender); seq 0 (no identity) never is."""
        if seq <= 0:
            return False
        s = self._streams.get((sender, stream))
        return s is not None and (seq <= s.low or seq in s.ahead)

    def add(self, stream: int, seq: int, n: int, actor_id: int = 0, sender: str = "") -> None:
        """Record a stored chunk of n transitions (call only when `holds` was False)."""
        if seq <= 0:
            return
        s = self._streams.pop((sender, stream), None) or _Stream()
        self._streams[(sender, stream)] = s  # the newest end: eviction takes the oldest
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
        """The newest streams as info-reply rows (`sender`: the key's name, "" without keys;
        `seq_high`: the highest seq held, above `seq_low` when a seq below it never came)."""
        items = list(self._streams.items())[-limit:]
        return [
            {"stream": k, "sender": sender, "actor_id": s.actor_id, "seq_low": s.low,
             "seq_high": max(s.ahead, default=s.low), "seqs_ahead": len(s.ahead),
             "chunks": s.chunks, "transitions": s.transitions}
            for (sender, k), s in items
        ]

    # ------------------------------------------------------------ snapshot support

    def state(self) -> dict[str, np.ndarray]:
        """Arrays for the snapshot (names start with `ledger_`; every one but
        `ledger_streams` of two columns, as the snapshot reader checks)."""
        keys = list(self._streams)
        rows = [self._streams[k] for k in keys]
        names = sorted({sender for sender, _ in keys if sender})
        index = {name: i for i, name in enumerate(names)}
        ahead = [(k, q) for (sender, k), s in zip(keys, rows, strict=True) if not sender
                 for q in sorted(s.ahead)]
        owned = [(i, q) for i, ((sender, _), s) in enumerate(zip(keys, rows, strict=True))
                 if sender for q in sorted(s.ahead)]
        owners = [(i, index[sender]) for i, (sender, _) in enumerate(keys) if sender]
        return {
            "ledger_streams": np.array(
                [[k, s.low, s.chunks, s.transitions, s.actor_id] for (_, k), s in zip(
                    keys, rows, strict=True)], dtype=np.uint64,
            ).reshape(-1, 5),
            "ledger_ahead": np.array(ahead, dtype=np.uint64).reshape(-1, 2),
            "ledger_ahead_owned": np.array(owned, dtype=np.uint64).reshape(-1, 2),
            "ledger_owners": np.array(owners, dtype=np.uint64).reshape(-1, 2),
            "ledger_senders": _pack_names(names),
        }

    def restore(self, state: dict[str, np.ndarray]) -> None:
        """Load `state()` output; a snapshot without a ledger leaves it empty."""
        self._streams = {}
        empty = np.zeros((0, 2), np.uint64)
        names = _unpack_names(state.get("ledger_senders", empty))
        owners = dict(state.get("ledger_owners", empty).tolist())
        keys: list[tuple[str, int]] = []
        for i, (k, low, chunks, transitions, actor_id) in enumerate(state.get(
            "ledger_streams", np.zeros((0, 5), np.uint64)
        ).tolist()):
            owner = owners.get(i)
            sender = names[owner] if owner is not None and owner < len(names) else ""
            keys.append((sender, k))
            self._streams[(sender, k)] = _Stream(low, set(), chunks, transitions, actor_id)
        for k, q in state.get("ledger_ahead", empty).tolist():
            if ("", k) in self._streams:
                self._streams[("", k)].ahead.add(q)
        for i, q in state.get("ledger_ahead_owned", empty).tolist():
            if i < len(keys) and keys[i] in self._streams:
                self._streams[keys[i]].ahead.add(q)


def _pack_names(names: list[str]) -> np.ndarray:
    """Names as (name index, 8 bytes of it as a little-endian uint64) rows."""
    rows = []
    for i, name in enumerate(names):
        raw = name.encode()
        raw += b"\0" * (-len(raw) % 8)
        rows += [(i, int.from_bytes(raw[j:j + 8], "little")) for j in range(0, len(raw), 8)]
    return np.array(rows, dtype=np.uint64).reshape(-1, 2)


def _unpack_names(rows: np.ndarray) -> list[str]:
    parts: dict[int, bytes] = {}
    for i, word in rows.tolist():
        parts[i] = parts.get(i, b"") + int(word).to_bytes(8, "little")
    return [parts[i].rstrip(b"\0").decode(errors="replace") for i in sorted(parts)]
