"""The replay's write-ahead log: every stored insert frame, appended before it is acknowledged.

A record is a header (magic, frame length, the buffer's `inserted` count before the chunk,
CRC-32 of the frame) and the insert frame as it arrived. Appends go to the file at once;
`sync()` fsyncs them, and the server acknowledges the chunks a sync covers only after it
(group commit: the chunks of one receive burst, or of `fsync_ms`, share one fsync). A
snapshot holds everything logged before it, so the server empties the log after each one.

Reading back: a record whose `inserted` count is below the snapshot's was already in it
(a crash between the snapshot and the emptying), a torn last record (cut short by a crash
mid-append) ends the log quietly and is cut off, and a whole record that fails its CRC ends
the log with an error: the file is set aside as `<name>.bad` (`common.files.set_aside`).
"""

from __future__ import annotations

import logging
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from common.files import set_aside

log = logging.getLogger("colloidnav.replay")

WAL_NAME = "replay-wal.log"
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
        self._fd: int | None = None
        self.bytes = 0
        """Bytes in the log now."""
        self.unsynced = 0
        """Records appended since the last sync."""

    def open(self, good_bytes: int | None = None) -> None:
        """Open for appending; `good_bytes` cuts off what follows the intact prefix."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        if good_bytes is not None and good_bytes < os.fstat(self._fd).st_size:
            os.ftruncate(self._fd, good_bytes)
            os.fsync(self._fd)
        self.bytes = os.fstat(self._fd).st_size

    def append(self, frame: bytes, inserted_before: int) -> None:
        """Write one record (not yet durable: see `sync`); OSError if the disk refuses."""
        if self._fd is None:
            self.open()
        header = _HEADER.pack(_MAGIC, len(frame), inserted_before, zlib.crc32(frame))
        written = os.writev(self._fd, [header, frame])
        if written != len(header) + len(frame):  # a short write: cut it off again
            os.ftruncate(self._fd, self.bytes)
            raise OSError(f"short write to {self.path.name} ({written} bytes)")
        self.bytes += written
        self.unsynced += 1

    def sync(self) -> None:
        """Make every appended record durable."""
        if self.unsynced and self._fd is not None:
            os.fdatasync(self._fd)
            self.unsynced = 0

    def empty(self) -> None:
        """Drop every record (their chunks are in a snapshot now)."""
        if self._fd is None:
            self.open()
        os.ftruncate(self._fd, 0)
        os.fsync(self._fd)
        self.bytes = 0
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
