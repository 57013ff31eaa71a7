"""The replay's write-ahead log: every stored insert frame, appended before it is acknowledged.

A record is a header (magic, frame length, the buffer's `inserted` count before the chunk,
CRC-32 of the frame) and the insert frame as it arrived. Appends go to the file at once;
`sync()` fsyncs them, and the server acknowledges the chunks a sync covers only after it
(group commit: the chunks of one receive burst, or of `fsync_ms`, share one fsync). A
snapshot holds everything logged before it, so after each one the server rotates the log:
the current log becomes `replay-wal.prev.log` (replacing the one before) and a new log
starts. The previous log covers what lies between the previous snapshot and the newest, so a
newest snapshot found damaged on restore falls back to the previous snapshot plus both logs,
and still loses nothing acknowledged.

Reading back: a record whose `inserted` count is below the snapshot's was already in it
(a crash between the snapshot and the rotation, or the previous log beside a good newest
snapshot), a torn last record (cut short by a crash
mid-append) ends the log quietly and is cut off, and a whole record that fails its CRC ends
the log with an error: the file is set aside as `<name>.bad` (`common.files.set_aside`).
A record logged under protocol version 2 (whose chunks named the goal `target`) reads as
today's insert.
"""

from __future__ import annotations

import logging
import os
import struct
import time
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import msgpack

from colloidnav.common.files import set_aside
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
_MAGIC = b"CNW1"
_HEADER = struct.Struct("<4sIQI")  # magic, frame bytes, inserted before, crc32
MAX_RECORD_BYTES = 256 * 1024 * 1024
"""A header announcing more is damage, not a record."""


@dataclass
class LogReading:
    """What `read_log` found past the records it yielded."""

    good_bytes: int = 0
    """Length of the log's intact prefix."""
    torn: bool = False
    """The last record was cut short (a crash mid-append): harmless, never acknowledged."""
    damaged: str = ""
    """Why a whole record was refused ("" if none): the rest of the log is unusable."""


def read_log(path: Path, reading: LogReading) -> Iterator[tuple[int, bytes]]:
    """(inserted before, insert frame) of each intact record, in order; `reading` tells how
    the log ended."""
    with open(path, "rb") as f:
        data = f.read()
    pos, end = 0, len(data)
    while pos < end:
        if end - pos < _HEADER.size:
            reading.torn = True
            break
        magic, length, inserted, crc = _HEADER.unpack_from(data, pos)
        body = pos + _HEADER.size
        if magic != _MAGIC or length > MAX_RECORD_BYTES:
            reading.damaged = f"bad record header at byte {pos}"
            break
        if body + length > end:
            reading.torn = True
            break
        frame = data[body : body + length]
        if zlib.crc32(frame) != crc:
            if body + length == end:  # the last record: a crash mid-append left it unwritten
                reading.torn = True
            else:
                reading.damaged = f"record at byte {pos} fails its CRC"
            break
        pos = body + length
        reading.good_bytes = pos
        yield inserted, frame


class WriteAheadLog:
    """Appends insert frames to `<directory>/replay-wal.log` and fsyncs them on `sync()`."""

    def __init__(self, directory: Path) -> None:
        self.path = directory / WAL_NAME
        self.previous_path = directory / PREVIOUS_WAL_NAME
        self._fd: int | None = None
        self.bytes = 0
        """Bytes in the log now."""
        self.unsynced = 0
        """Records appended since the last sync."""

    def open(self, good_bytes: int | None = None) -> int:
        """Open for appending; `good_bytes` cuts off what follows the intact prefix.
        Returns the file descriptor."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        if good_bytes is not None and good_bytes < os.fstat(fd).st_size:
            os.ftruncate(fd, good_bytes)
            os.fsync(fd)
        self.bytes = os.fstat(fd).st_size
        return fd

    def append(self, frame: bytes, inserted_before: int) -> None:
        """Write one record (not yet durable: see `sync`); OSError if the disk refuses."""
        fd = self.open() if self._fd is None else self._fd
        header = _HEADER.pack(_MAGIC, len(frame), inserted_before, zlib.crc32(frame))
        written = os.writev(fd, [header, frame])
        if written != len(header) + len(frame):  # a short write: cut it off again
            os.ftruncate(fd, self.bytes)
            raise OSError(f"short write to {self.path.name} ({written} bytes)")
        self.bytes += written
        self.unsynced += 1

    def sync(self) -> None:
        """Make every appended record durable."""
        if self.unsynced and self._fd is not None:
            os.fdatasync(self._fd)
            self.unsynced = 0

    def rotate(self) -> None:
        """Keep the records as the previous log (their chunks are in the newest snapshot,
        which may yet turn out damaged) and start an empty log."""
        self.sync()
        self.close()
        if self.path.exists():
            os.replace(self.path, self.previous_path)
        self.open()
        dir_fd = os.open(self.path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)  # the rename and the new file are durable
        finally:
            os.close(dir_fd)
        self.unsynced = 0

    def set_aside(self) -> Path | None:
        """Rename a damaged log to `<name>.bad` and start an empty one."""
        self.close()
        bad = set_aside(self.path)
        self.open()
        return bad

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def replay_log(
    path: Path, reading: LogReading, skip_below: int, store: Callable[[TransitionChunk], bool],
    width: int,
) -> tuple[int, int]:
    """Store each logged chunk whose record's `inserted` count is at least `skip_below` (the
    snapshot's: what came before is in it); (chunks, transitions) stored. A record that does
    not decode as an insert marks `reading` damaged and ends the replay."""
    chunks = transitions = 0
    if not path.exists():
        return 0, 0
    for inserted, frame in read_log(path, reading):
        if inserted < skip_below:
            continue
        try:
            msg = decode_record(frame, width)
        except ProtocolError as exc:
            reading.damaged = f"undecodable record ({exc})"
            break
        if not isinstance(msg, InsertRequest):
            reading.damaged = "a record that is not an insert"
            break
        if store(msg.chunk):
            chunks, transitions = chunks + 1, transitions + msg.chunk.n
    return chunks, transitions


class GroupCommit:
    """Acknowledgements held until the log's fsync that covers them: one fsync per receive
    burst, or per `fsync_ms` while input keeps arriving."""

    def __init__(self, wal: WriteAheadLog | None, fsync_ms: float) -> None:
        self.wal = wal
        self.fsync_s = fsync_ms / 1000
        self.held: list[tuple[bytes, bytes]] = []  # (identity, acknowledgement)
        self.since = 0.0

    def hold(self, identity: bytes, payload: bytes) -> bool:
        """Keep an acknowledgement for the next commit; False: nothing to wait for, send it."""
        if self.wal is None or (not self.held and not self.wal.unsynced):
            return False
        if not self.held:
            self.since = time.monotonic()
        self.held.append((identity, payload))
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

    def commit(self) -> tuple[list[tuple[bytes, bytes]], OSError | None]:
        """fsync; the acknowledgements now free to go, and the fsync's error if it failed
        (they go anyway: the buffer holds their chunks)."""
        held, self.held = self.held, []
        error = None
        if self.wal is not None and self.wal.unsynced:
            try:
                self.wal.sync()
            except OSError as exc:
                self.wal.unsynced = 0
                error = exc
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
