"""The wire's building blocks: refusals, frame limits, arrays, packed images, object counts.

Arrays travel as [dtype string, shape, raw bytes] and are checked against an exact dtype and
shape before anything uses them; images travel bit-packed (np.packbits, row-major over the
W*W pixels), one bit plane per bit of the pixel values. Nothing is ever unpickled. A frame is
bounded before it is unpacked: by bytes (per message type) and, for a large one, by the number
of msgpack objects its headers announce (`count_objects`). The same header walk reads a
message's type and request id (`peek_fields`) without unpacking its body, so that a request
can be refused for its type before its body costs anything.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

MAX_FRAME_BYTES = 64 * 1024 * 1024
"""Hard limit for any frame (weights are the largest messages)."""
SMALL_FRAME_BYTES = 64 * 1024
"""Frame cap of every message type not listed in TYPE_MAX_FRAME_BYTES."""
TYPE_MAX_FRAME_BYTES: dict[str, int] = {
    "insert": MAX_FRAME_BYTES,
    "batch": MAX_FRAME_BYTES,
    "weights": MAX_FRAME_BYTES,
    "info_reply": 8 * 1024 * 1024,
    "priorities": 2 * 1024 * 1024,
    "heartbeat": 256 * 1024,
    "stats": 256 * 1024,
}
"""Largest frame of each message type (never above the receiver's max_frame_bytes)."""
MAX_OBJECTS = 1 << 17
"""Most msgpack objects (containers and scalars) in one frame: bounds what unpacking builds,
whatever the frame's size (a legitimate info reply about 1000 actors holds ~72k)."""
MAX_STATS_ITEMS = 256
MAX_TENSORS = 1024
MAX_ARRAY_LEN = 4096
"""Longest msgpack array of any message (the actors of an info reply; tensors: 1024)."""
MAX_MAP_LEN = MAX_STATS_ITEMS
"""Largest msgpack map of any message (a stats map)."""
MAX_WIDTH = 1024
"""Largest sensor width W of an image on the wire."""

# Rejection reasons, the label values of `..._rejected_messages_total{reason=...}`.
REASONS = (
    "oversized",
    "bad_frames",
    "not_msgpack",
    "bad_version",
    "unknown_type",
    "bad_schema",
    "bad_dtype",
    "bad_shape",
    "non_finite",
    "bad_value",
    "queue_full",
    "rate_limited",
)


class ProtocolError(ValueError):
    """A message that does not fit the schema; `reason` is one of REASONS."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail
        self.rid: int | None = None
        """Request id of the rejected message when it had a valid one (to send an error)."""


# ---------------------------------------------------------------- packed images


def packed_len(width: int) -> int:
    """Bytes of one bit-packed W x W image."""
    return (width * width + 7) // 8


def pack_images(images: np.ndarray) -> np.ndarray:
    """(n, W, W) of 0/1 obstacle pixels -> (n, ceil(W*W/8)) uint8. Raises ProtocolError for
    any other pixel value, which one bit cannot hold."""
    flat = np.asarray(images).reshape(len(images), -1)
    if flat.dtype == bool:
        flat = flat.view(np.uint8)
    if flat.dtype.kind not in "iu":
        raise ProtocolError("bad_dtype", f"images must be integers or bools, not {flat.dtype}")
    if flat.size and (int(flat.max()) > 1 or int(flat.min()) < 0):
        raise ProtocolError("bad_value", f"pixel value {int(flat.max())} is not 0 or 1")
    return np.packbits(flat, axis=1)


def unpack_images(bits: np.ndarray, width: int) -> np.ndarray:
    """(n, ceil(W*W/8)) uint8 -> (n, W, W) uint8, the inverse of `pack_images`."""
    return np.unpackbits(bits, axis=1, count=width * width).reshape(len(bits), width, width)


def check_planes(raw: dict) -> None:
    """Images are one bit plane: a message may say so ("planes": 1) or say nothing."""
    if raw.get("planes", 1) != 1:
        raise ProtocolError("bad_value", "images have one bit plane (\"planes\": 1)")


# ---------------------------------------------------------------- arrays


def encode_array(a: np.ndarray) -> list:
    a = np.ascontiguousarray(a)
    return [a.dtype.str, list(a.shape), a.tobytes()]


def decode_array(obj: Any, name: str, dtype: str, shape: tuple[int, ...]) -> np.ndarray:
    """[dtype, shape, bytes] of exactly this dtype and shape -> a read-only array view."""
    if not isinstance(obj, list) or len(obj) != 3:
        raise ProtocolError("bad_schema", f"{name}: expected [dtype, shape, bytes]")
    got_dtype, got_shape, raw = obj
    if got_dtype != dtype:
        raise ProtocolError("bad_dtype", f"{name}: dtype {str(got_dtype)[:16]!r} != {dtype!r}")
    if (
        not isinstance(got_shape, list)
        or len(got_shape) != len(shape)
        or any(type(d) is not int for d in got_shape)
        or tuple(got_shape) != shape
    ):
        raise ProtocolError("bad_shape", f"{name}: shape {str(got_shape)[:40]} != {shape}")
    if not isinstance(raw, bytes):
        raise ProtocolError("bad_schema", f"{name}: data is not bytes")
    dt = np.dtype(dtype)
    if len(raw) != math.prod(shape) * dt.itemsize:
        raise ProtocolError("bad_shape", f"{name}: {len(raw)} bytes do not fill {shape}")
    return np.frombuffer(raw, dtype=dt).reshape(shape)


TENSOR_DTYPES = {np.dtype(t).str for t in ("f8", "f4", "f2", "i8", "i4", "i2", "u1", "i1", "?")}


def decode_tensor(obj: Any) -> tuple[str, np.ndarray]:
    """[name, dtype, shape, bytes] with a free shape (weights)."""
    if not isinstance(obj, list) or len(obj) != 4 or not isinstance(obj[0], str):
        raise ProtocolError("bad_schema", "tensor: expected [name, dtype, shape, bytes]")
    name, dtype, shape, raw = obj
    if dtype not in TENSOR_DTYPES:
        raise ProtocolError("bad_dtype", f"tensor {name[:40]}: dtype {str(dtype)[:16]!r}")
    if (
        not isinstance(shape, list)
        or len(shape) > 8
        or any(type(d) is not int or d < 0 for d in shape)
    ):
        raise ProtocolError("bad_shape", f"tensor {name[:40]}: bad shape")
    a = decode_array([dtype, shape, raw], f"tensor {name[:40]}", dtype, tuple(shape))
    if a.dtype.kind == "f" and not np.isfinite(a).all():
        raise ProtocolError("non_finite", f"tensor {name[:40]} holds NaN or inf")
    return name, a


# ---------------------------------------------------------------- object counts


# msgpack's first byte -> (bytes of the length that follows, bytes per unit of length,
# fixed payload bytes, container kind); see the msgpack spec.
def _msgpack_layout() -> list[tuple[int, int, int, str]]:
    table: list[tuple[int, int, int, str]] = [(0, 0, 0, "")] * 256
    for b in range(0x80):
        table[b] = (0, 0, 0, "")  # positive fixint
    for b in range(0xE0, 0x100):
        table[b] = (0, 0, 0, "")  # negative fixint
    for b in range(0x80, 0x90):
        table[b] = (0, 0, b & 0x0F, "map")  # fixmap: the count is in the byte
    for b in range(0x90, 0xA0):
        table[b] = (0, 0, b & 0x0F, "array")
    for b in range(0xA0, 0xC0):
        table[b] = (0, 0, b & 0x1F, "")  # fixstr: its length in the byte
    table[0xC1] = (-1, 0, 0, "")  # never used
    for b, n in ((0xC4, 1), (0xC5, 2), (0xC6, 4), (0xD9, 1), (0xDA, 2), (0xDB, 4)):
        table[b] = (n, 1, 0, "")  # bin and str 8/16/32
    for b, n in ((0xC7, 1), (0xC8, 2), (0xC9, 4)):
        table[b] = (n, 1, 1, "")  # ext 8/16/32: length, type byte, data
    for b, n in ((0xCA, 4), (0xCB, 8), (0xCC, 1), (0xCD, 2), (0xCE, 4), (0xCF, 8)):
        table[b] = (0, 0, n, "")  # float 32/64, uint 8..64
    for b, n in ((0xD0, 1), (0xD1, 2), (0xD2, 4), (0xD3, 8)):
        table[b] = (0, 0, n, "")  # int 8..64
    for b, n in ((0xD4, 2), (0xD5, 3), (0xD6, 5), (0xD7, 9), (0xD8, 17)):
        table[b] = (0, 0, n, "")  # fixext: type byte and data
    for b, n, kind in ((0xDC, 2, "array"), (0xDD, 4, "array"), (0xDE, 2, "map"), (0xDF, 4, "map")):
        table[b] = (n, 0, 0, kind)
    return table


_LAYOUT = _msgpack_layout()


def _skip(view: memoryview, pos: int, todo: int, limit: int) -> tuple[int, int]:
    """Walk `todo` msgpack objects (with everything inside them) from `pos` by their headers;
    (the position after them, the objects walked). ProtocolError (oversized) past `limit`
    objects, not_msgpack where the headers do not fit."""
    end, count = len(view), 0
    while todo:
        if pos >= end:
            raise ProtocolError("not_msgpack", "frame ends inside an object")
        todo -= 1
        count += 1
        if count > limit:
            raise ProtocolError("oversized", f"more than {limit} msgpack objects")
        length_bytes, unit, fixed, kind = _LAYOUT[view[pos]]
        pos += 1
        if length_bytes < 0:
            raise ProtocolError("not_msgpack", "reserved byte 0xc1")
        if kind:
            n = fixed
            if length_bytes:
                n = int.from_bytes(view[pos : pos + length_bytes], "big")
                pos += length_bytes
            todo += 2 * n if kind == "map" else n
            continue
        n = 0
        if length_bytes:
            n = int.from_bytes(view[pos : pos + length_bytes], "big")
            pos += length_bytes
        pos += fixed + unit * n
    if pos > end:
        raise ProtocolError("not_msgpack", "frame ends inside an object")
    return pos, count


def count_objects(frame: bytes, limit: int = MAX_OBJECTS) -> int:
    """The number of msgpack objects in `frame`, read from its headers without building any;
    raise ProtocolError (oversized) past `limit`, not_msgpack if the headers do not fit.

    msgpack's own limits bound each container's length, not their number: without this a
    1 MiB frame of empty maps unpacks to some 70 MB of Python objects."""
    return _skip(memoryview(frame), 0, 1, limit)[1]


_STR_LENGTH_BYTES = {0xD9: 1, 0xDA: 2, 0xDB: 4}
_UINT_BYTES = {0xCC: 1, 0xCD: 2, 0xCE: 4, 0xCF: 8}
PEEK_STR_LEN = 64
"""Longest string value `peek_fields` reads (message type names are short)."""


def _scalar(view: memoryview, pos: int) -> str | int | None:
    """The str (up to PEEK_STR_LEN bytes) or non-negative int at `pos`, else None."""
    first = view[pos]
    if first < 0x80:
        return first
    if first in _UINT_BYTES:
        n = _UINT_BYTES[first]
        return int.from_bytes(view[pos + 1 : pos + 1 + n], "big") if pos + n < len(view) else None
    if 0xA0 <= first < 0xC0:
        start, n = pos + 1, first & 0x1F
    elif first in _STR_LENGTH_BYTES:
        k = _STR_LENGTH_BYTES[first]
        start, n = pos + 1 + k, int.from_bytes(view[pos + 1 : pos + 1 + k], "big")
    else:
        return None
    if n > PEEK_STR_LEN or start + n > len(view):
        return None
    try:
        return bytes(view[start : start + n]).decode()
    except UnicodeDecodeError:
        return None


def peek_fields(frame: bytes, names: tuple[str, ...], limit: int = MAX_OBJECTS) -> dict:
    """The top-level entries `names` of a msgpack map whose values are a short str or a
    non-negative int, read from the headers without unpacking anything: nothing is built and
    no value is copied, so the cost is the number of top-level entries walked (an encoder's
    "v" and "type" come first) and at most `limit` msgpack objects skipped. The first entry
    of a repeated key counts; {} for a frame that is not a map or whose headers do not fit."""
    view = memoryview(frame)
    found: dict[str, str | int] = {}
    seen: set[str] = set()
    try:
        if not view:
            return found
        length_bytes, _unit, fixed, kind = _LAYOUT[view[0]]
        if kind != "map":
            return found
        pos, n = 1 + length_bytes, fixed
        if length_bytes:
            n = int.from_bytes(view[1:pos], "big")
        for _ in range(n):
            if len(seen) == len(names):
                break
            key = _scalar(view, pos)
            pos, walked = _skip(view, pos, 1, limit)
            limit -= walked
            if isinstance(key, str) and key in names and key not in seen:
                seen.add(key)
                value = _scalar(view, pos)
                if value is not None:
                    found[key] = value
            pos, walked = _skip(view, pos, 1, limit)
            limit -= walked
    except (ProtocolError, IndexError):
        return {}
    return found
