"""The replay's write-ahead log: every stored insert frame, appended before it is acknowledged.

A record is a header (magic, payload length, the buffer's `inserted` count before the chunk,
CRC-32 of the payload) and the payload: the insert frame as it arrived (magic `CNW1`), or,
for a chunk from a sender with a key of its own (`common.wire.keys`), one byte of the
sender's name length, the name, then the frame (`CNW2`), so that a restored chunk's
ledger entry is its sender's, as it was before the crash. Appends go to the file at once;
`sync()` fsyncs them, and the server acknowledges the chunks a sync covers only after it
(group commit: the chunks of one receive burst, or of `fsync_ms`, share one fsync). A
snapshot holds everything logged before it, so after each one the server rotates the log:
the current log becomes `replay-wal.prev.log` (replacing the one before) and a new log
starts. The previous log covers what lies between the previous snapshot and the newest, so a
newest snapshot found damaged on restore falls back to the previous snapshot plus both logs,
and still loses nothing acknowledged.

A failed fsync leaves the file's unsynced pages in doubt (Linux may drop them and report
nothing on the next fsync of the same file), so the file is set aside at once as a segment,
`replay-wal.s<k>-<bytes>.log`, named after the length its last good fsync made durable, and
a fresh `replay-wal.log` takes the appends that follow. Restore reads a segment only up to
that length; rotation moves the segments with the log (`replay-wal.prev.s<k>-<bytes>.log`).
Every create and rename of a log file is followed by an fsync of the folder.

Reading back: a record whose `inserted` count is below the snapshot's was already in it (a
crash between the snapshot and the rotation, or the previous log beside a good newest
snapshot). A record that is damaged (a bad header, a CRC that does not match, a frame that
does not decode or validate as an insert) is skipped: the reader scans on to the next whole
record and replays from there, counting the bytes and records it skipped (`LogReading`).
What follows the last whole record is cut off before appending: a torn last record (cut
short by a crash mid-append, never acknowledged) or damage with no whole record after it.
A record logged under protocol version 2 (whose chunks named the goal `target`) reads as
today's insert.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import struct
import time
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import msgpack

from colloidnav.common.files import sync_directory
from colloidnav.common.wire.protocol import (
    PROTOCOL_VERSION,
    InsertRequest,
    Message,
    ProtocolError,
    TransitionChunk,
    decode_message,
)

log = logging.getLogger("colloidnav.replay")

WAL_NAME = "replay-wal.log"
PREVIOUS_WAL_NAME = "replay-wal.prev.log"
_SEGMENT = re.compile(r"replay-wal\.(prev\.)?s(\d+)-(\d+)\.log")
"""A log set aside after a failed fsync: (prev.)s<number>-<bytes made durable>."""
_MAGIC = b"CNW1"
_MAGIC_SENDER = b"CNW2"
_MAGICS = (_MAGIC, _MAGIC_SENDER)
_HEADER = struct.Struct("<4sIQI")  # magic, payload bytes, inserted before, crc32
MAX_RECORD_BYTES = 256 * 1024 * 1024
"""A header announcing more is damage, not a record."""
_SHORT, _LAST = "short", "last"  # a record running past the end; the last one, CRC wrong


@dataclass
class LogReading:
    """What `read_log` (and `replay_log`) found besides the records they yielded."""

    good_bytes: int = 0
    """End of the last whole record: the log is cut there before appending to it."""
    torn: bool = False
    """The last record was cut short (a crash mid-append): harmless, never acknowledged."""
    damaged: str = ""
    """Why the first damaged record was skipped ("" if none)."""
    skipped_bytes: int = 0
    """Bytes of damaged records skipped."""
    skipped_records: int = 0
    """Records skipped, exact where `exact`; else a damaged stretch whose headers do not
    lead from one to the next counts as one."""
    exact: bool = True

    def skip(self, why: str, nbytes: int, records: int = 1, exact: bool = True) -> None:
        self.damaged = self.damaged or why
        self.skipped_bytes += nbytes
        self.skipped_records += records
        self.exact = self.exact and exact

    def summary(self) -> str:
        """The skips as words for a log line."""
        n = self.skipped_records
        records = f"{'' if self.exact else 'at least '}{n} record{'' if n == 1 else 's'}"
        return f"skipped {self.skipped_bytes} bytes, {records}; the first: {self.damaged}"


def _record_at(data: memoryview, pos: int, end: int) -> tuple[int, memoryview, bytes] | str:
    """(inserted before, payload, magic) of the whole record at `pos`, else why not."""
    if end - pos < _HEADER.size:
        return _SHORT
    magic, length, inserted, crc = _HEADER.unpack_from(data, pos)
    if magic not in _MAGICS or length > MAX_RECORD_BYTES:
        return f"a bad record header at byte {pos}"
    body = pos + _HEADER.size
    if body + length > end:
        return _SHORT
    frame = data[body : body + length]
    if zlib.crc32(frame) != crc:
        return _LAST if body + length == end else f"a record at byte {pos} that fails its CRC"
    if magic == _MAGIC_SENDER and (length < 1 or 1 + frame[0] > length):
        return f"a record at byte {pos} whose sender runs past its end"
    return inserted, frame, magic


def _find(data: bytes, start: int, end: int) -> int:
    """Offset of the first record magic in data[start:end], -1 if none."""
    found = [p for p in (data.find(m, start, end) for m in _MAGICS) if p != -1]
    return min(found) if found else -1


def _resync(data: bytes, start: int, end: int) -> tuple[int | None, int | None]:
    """(offset of the first whole record at or after `start`, or None; offset of the first
    record header there whose record runs past the end, or None)."""
    view, torn_at = memoryview(data), None
    pos = _find(data, start, end)
    while pos != -1:
        found = _record_at(view, pos, end)
        if not isinstance(found, str):
            return pos, torn_at
        if found in (_SHORT, _LAST) and torn_at is None:
            torn_at = pos
        pos = _find(data, pos + 1, end)
    return None, torn_at


def _records_in(data: memoryview, start: int, stop: int) -> tuple[int, bool]:
    """(records, exactly) in a damaged stretch: its headers followed from one to the next."""
    n, pos = 0, start
    while stop - pos >= _HEADER.size:
        magic, length, _, _ = _HEADER.unpack_from(data, pos)
        if magic not in _MAGICS or pos + _HEADER.size + length > stop:
            break
        n, pos = n + 1, pos + _HEADER.size + length
    return (n, True) if n and pos == stop else (max(n, 1), False)


def read_log(
    path: Path, reading: LogReading, limit: int | None = None
) -> Iterator[tuple[int, bytes]]:
    """(inserted before, insert frame) of each whole record in order (`read_records`)."""
    for inserted, _sender, frame in read_records(path, reading, limit):
        yield inserted, frame


def read_records(
    path: Path, reading: LogReading, limit: int | None = None
) -> Iterator[tuple[int, str, bytes]]:
    """(inserted before, sender, insert frame) of each whole record in order, damaged ones
    skipped; the sender is "" for a record without one. `limit`: read only the first bytes
    (a segment's durable length). `reading` tells what was skipped and how the log ended."""
    with open(path, "rb") as f:
        data = f.read() if limit is None else f.read(limit)
    view, pos, end = memoryview(data), 0, len(data)
    while pos < end:
        found = _record_at(view, pos, end)
        if not isinstance(found, str):
            inserted, payload, magic = found
            pos += _HEADER.size + len(payload)
            reading.good_bytes = pos
            if magic == _MAGIC_SENDER:
                name = bytes(payload[1 : 1 + payload[0]]).decode(errors="replace")
                yield inserted, name, bytes(payload[1 + payload[0] :])
            else:
                yield inserted, "", bytes(payload)
            continue
        resume, torn_at = _resync(data, pos + 1, end)
        if resume is None:  # nothing whole follows: the log ends here
            cut = pos if found in (_SHORT, _LAST) else torn_at
            reading.torn = cut is not None
            stop = end if cut is None else cut
            if stop > pos:
                reading.skip(found, stop - pos, *_records_in(view, pos, stop))
            break
        why = f"a record at byte {pos} whose length is wrong" if found in (_SHORT, _LAST) else found
        reading.skip(why, resume - pos, *_records_in(view, pos, resume))
        pos = resume


def record_spans(path: Path) -> list[tuple[int, int]]:
    """(offset, bytes) of each whole record at the start of a log, up to the first that is
    not whole: where tools that inspect or damage a log find its records."""
    with open(path, "rb") as f:
        data = f.read()
    view, pos, spans = memoryview(data), 0, []
    while not isinstance(found := _record_at(view, pos, len(data)), str):
        size = _HEADER.size + len(found[1])
        spans.append((pos, size))
        pos += size
    return spans


class WriteAheadLog:
    """Appends insert frames to `<directory>/replay-wal.log` and fsyncs them on `sync()`."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self.path = directory / WAL_NAME
        self.previous_path = directory / PREVIOUS_WAL_NAME
        self._fd: int | None = None
        self.bytes = 0
        """Bytes in the log now."""
        self.synced_bytes = 0
        """Bytes of the log its last good fsync made durable."""
        self.unsynced = 0
        """Records appended since the last sync."""
        self.failed: OSError | None = None
        """The error of a failed fsync while the file it failed on is not yet set aside."""
        self.sync_failures = 0
        """fsyncs that failed, ever (`GroupCommit` refuses what waited for one)."""

    def open(self, good_bytes: int | None = None) -> int:
        """Open for appending (creating the file and fsyncing the folder where it is new);
        `good_bytes` cuts off what follows the intact prefix. Returns the file descriptor."""
        self.directory.mkdir(parents=True, exist_ok=True)
        created = not self.path.exists()
        fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        try:
            if good_bytes is not None and good_bytes < os.fstat(fd).st_size:
                os.ftruncate(fd, good_bytes)
                os.fsync(fd)
            if created:
                sync_directory(self.directory)
        except OSError:
            os.close(fd)
            raise
        self._fd = fd
        self.bytes = self.synced_bytes = os.fstat(fd).st_size
        self.unsynced = 0
        return fd

    def append(self, frame: bytes, inserted_before: int, sender: str = "") -> None:
        """Write one record (not yet durable: see `sync`) of `frame` from `sender` (the name
        of its key, "" for none); OSError if the disk refuses."""
        if self.failed is not None:
            self.replace_failed()
        fd = self.open() if self._fd is None else self._fd
        name = sender.encode()[:255]
        magic, payload = (_MAGIC_SENDER, bytes([len(name)]) + name + frame) if name else (
            _MAGIC, frame)
        header = _HEADER.pack(magic, len(payload), inserted_before, zlib.crc32(payload))
        written = os.writev(fd, [header, payload])
        if written != len(header) + len(payload):  # a short write: cut it off again
            os.ftruncate(fd, self.bytes)
            raise OSError(f"short write to {self.path.name} ({written} bytes)")
        self.bytes += written
        self.unsynced += 1

    def sync(self) -> None:
        """Make every appended record durable. If the fsync fails, OSError: the descriptor
        is closed and `failed` set until `replace_failed()` sets the file aside."""
        if not self.unsynced or self._fd is None:
            return
        try:
            os.fdatasync(self._fd)
        except OSError as exc:
            self.failed, self.unsynced = exc, 0
            self.sync_failures += 1
            self.close()
            raise
        self.unsynced = 0
        self.synced_bytes = self.bytes

    def replace_failed(self) -> Path:
        """Set the log whose fsync failed aside as a segment (read back up to its last good
        fsync) and start an empty log; the segment's path. OSError if the disk refuses: then
        the next `append` tries again."""
        self.close()
        segment = self._set_aside_current()
        self.open()
        self.failed = None
        return segment

    def _set_aside_current(self) -> Path:
        taken = [int(m[2]) for m in map(_SEGMENT.fullmatch, os.listdir(self.directory))
                 if m and not m[1]]
        number = max(taken, default=0) + 1
        segment = self.directory / f"replay-wal.s{number}-{self.synced_bytes}.log"
        if self.path.exists():
            os.replace(self.path, segment)
        self.synced_bytes = 0
        return segment

    def segments(self, previous: bool = False) -> list[tuple[Path, int]]:
        """(path, durable bytes) of the segments beside the current log (or the previous
        one), oldest first."""
        found = []
        for name in os.listdir(self.directory) if self.directory.is_dir() else ():
            m = _SEGMENT.fullmatch(name)
            if m and bool(m[1]) == previous:
                found.append((int(m[2]), self.directory / name, int(m[3])))
        return [(path, limit) for _, path, limit in sorted(found)]

    def paths(self) -> list[tuple[Path, int | None]]:
        """Every log file in the order its records were written, each with the bytes of it
        to read (None: all): the previous generation, then the current one."""
        return [*self.segments(previous=True), (self.previous_path, None), *self.segments(),
                (self.path, None)]

    def rotate(self) -> None:
        """Keep the records as the previous log (their chunks are in the newest snapshot,
        which may yet turn out damaged) and start an empty log."""
        self.sync()
        self.close()
        if self.failed is not None:
            self._set_aside_current()
        for path, _ in self.segments(previous=True):
            path.unlink()
        for path, _ in self.segments():
            os.replace(path, path.with_name(path.name.replace("replay-wal.", "replay-wal.prev.")))
        if self.path.exists():
            os.replace(self.path, self.previous_path)
        self.open()  # creates the new log and fsyncs the folder: the renames are durable
        self.failed = None

    def close(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            with contextlib.suppress(OSError):  # an error it reports was reported by fsync
                os.close(fd)


def replay_log(
    path: Path, reading: LogReading, skip_below: int,
    store: Callable[[TransitionChunk, str], bool], width: int, limit: int | None = None,
) -> tuple[int, int]:
    """Store each logged chunk whose record's `inserted` count is at least `skip_below` (the
    snapshot's: what came before is in it); (chunks, transitions) stored. A record that does
    not decode and validate as an insert is skipped like a damaged one (`reading`)."""
    chunks = transitions = 0
    if not path.exists():
        return 0, 0
    for inserted, sender, frame in read_records(path, reading, limit):
        if inserted < skip_below:
            continue
        size = _HEADER.size + len(frame) + (1 + len(sender.encode()) if sender else 0)
        try:
            msg = decode_record(frame, width)
        except ProtocolError as exc:
            reading.skip(f"a record that does not decode ({exc})", size)
            continue
        if not isinstance(msg, InsertRequest):
            reading.skip("a record that is not an insert", size)
            continue
        if store(msg.chunk, sender):
            chunks, transitions = chunks + 1, transitions + msg.chunk.n
    return chunks, transitions


class HeldAck(NamedTuple):
    """An acknowledgement waiting for the fsync that covers the record before it."""

    identity: bytes
    rid: int
    payload: bytes
    logged: tuple[tuple[int, int], int] | None = None
    """(chunk id, inserted before) of the record the insert logged, if it logged one."""


class GroupCommit:
    """Acknowledgements held until the log's fsync that covers them: one fsync per receive
    burst, or per `fsync_ms` while input keeps arriving."""

    def __init__(self, wal: WriteAheadLog | None, fsync_ms: float) -> None:
        self.wal = wal
        self.fsync_s = fsync_ms / 1000
        self.held: list[HeldAck] = []
        self.since = 0.0
        self._failures = 0

    def hold(self, ack: HeldAck) -> bool:
        """Keep an acknowledgement for the next commit; False: nothing to wait for, send it."""
        if self.wal is None or (not self.held and not self.wal.unsynced):
            return False
        if not self.held:
            self.since = time.monotonic()
        self.held.append(ack)
        return True

    def wait_ms(self, longest: int) -> int:
        """How long the loop may wait for input before a commit falls due."""
        if not self.held:
            return longest
        left = self.since + self.fsync_s - time.monotonic()
        return max(0, min(longest, int(left * 1000)))

    def due(self, drained: bool) -> bool:
        """A commit is due: input drained (no reason to wait) or the oldest waited fsync_ms."""
        return bool(self.held) and (drained or time.monotonic() >= self.since + self.fsync_s)

    def commit(self) -> tuple[list[HeldAck], OSError | None]:
        """fsync; the held acknowledgements, and the error of any fsync that failed since they
        were held (this one or one in between, e.g. by a rotation): then none may be sent."""
        held, self.held = self.held, []
        if self.wal is None:
            return held, None
        error = None
        try:
            self.wal.sync()
        except OSError as exc:
            error = exc
        if error is None and self.wal.sync_failures != self._failures:
            error = self.wal.failed or OSError("an earlier fsync of the log failed")
        self._failures = self.wal.sync_failures
        return held, error


def decode_record(frame: bytes, width: int) -> Message:
    """A logged frame as a message; one logged under protocol version 2 is read as today's."""
    try:
        return decode_message(frame, width=width)
    except ProtocolError as exc:
        upgraded = _from_version_2(frame) if exc.reason == "bad_version" else None
        if upgraded is None:
            raise
        return decode_message(upgraded, width=width)


def _from_version_2(frame: bytes) -> bytes | None:
    """A version-2 insert frame in today's form (the chunk's `target` is its `goal`), or
    None if the frame is not one. Logged frames were bounded when they arrived."""
    try:
        body = msgpack.unpackb(frame, raw=False)
    except Exception:  # not msgpack at all: decode_message's refusal stands
        return None
    if not isinstance(body, dict) or body.get("v") != 2 or type(body["v"]) is not int:
        return None
    chunk = body.get("chunk")
    fields = chunk.get("fields") if isinstance(chunk, dict) else None
    if body.get("type") != "insert" or not isinstance(chunk, dict) or not isinstance(fields, dict):
        return None
    chunk["fields"] = {("goal" if k == "target" else k): v for k, v in fields.items()}
    body["v"] = PROTOCOL_VERSION
    return msgpack.packb(body, use_bin_type=True)
