"""Every message the services exchange, each declared once: a dataclass whose fields carry
their wire spec (`wire(...)`), registered under its type name (`@message("...")`).

A message travels as one msgpack map {"v": PROTOCOL_VERSION, "type": ..., field: ...};
`encode` builds it from the specs, `decode_message` bounds the frame (its type's frame cap,
the msgpack object count of a large frame before anything is unpacked), unpacks it with
msgpack's own length limits and decodes each field through its spec.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar

import msgpack
import numpy as np

from colloidnav.common.wire.batches import BATCH, MAX_BATCH_SIZE, PackedBatch, SampleBatch
from colloidnav.common.wire.chunks import CHUNK, TransitionChunk
from colloidnav.common.wire.codec import (
    MAX_ARRAY_LEN,
    MAX_FRAME_BYTES,
    MAX_MAP_LEN,
    MAX_OBJECTS,
    SMALL_FRAME_BYTES,
    TYPE_MAX_FRAME_BYTES,
    ProtocolError,
    count_objects,
)
from colloidnav.common.wire.fields import (
    INSTANCE,
    RID,
    FiniteFloat,
    InfoMap,
    Int,
    Numbers,
    Spec,
    Str,
    Tensors,
    Vector,
    wire,
    wire_specs,
)

PROTOCOL_VERSION = 3
"""3: chunks carry the world-frame `goal`, batches the body-frame `goal_offset` and
`next_goal_offset`; a sender of another version is refused (bad_version)."""


class Message:
    """A wire message; `@message(type)` fills in TYPE and SPECS."""

    TYPE: ClassVar[str]
    SPECS: ClassVar[tuple[tuple[str, Spec], ...]]


M = TypeVar("M", bound=type[Message])
MESSAGE_TYPES: dict[str, type[Message]] = {}
"""Type name on the wire -> message class."""


def message(type_name: str) -> Callable[[M], M]:
    """Register a message dataclass under `type_name`."""

    def register(cls: M) -> M:
        cls.TYPE = type_name
        cls.SPECS = wire_specs(cls)
        MESSAGE_TYPES[type_name] = cls
        return cls

    return register


# ---------------------------------------------------------------- requests to the replay


@message("insert")
@dataclass
class InsertRequest(Message):
    """A chunk to store; its identity (stream, seq) travels inside it."""

    rid: int = wire(RID)
    chunk: TransitionChunk = wire(CHUNK)


@message("sample")
@dataclass
class SampleRequest(Message):
    rid: int = wire(RID)
    batch_size: int = wire(Int(1, MAX_BATCH_SIZE, "bad_value"))


@message("priorities")
@dataclass
class PriorityUpdate(Message):
    """New priorities by transition id; no reply."""

    ids: np.ndarray = wire(Vector("<u8", max_len=MAX_BATCH_SIZE * 4))  # uint64 (n,)
    priorities: np.ndarray = wire(Vector("<f8", length_of="ids", finite=True, at_least=0.0))
    """float64 (n,), >= 0 (e.g. |TD error|)."""


MIN_PRIORITY = 1e-6
"""Smallest priority a learner sends (the replay adds its own epsilon on top)."""
MAX_PRIORITY = 1e3
"""Largest priority a learner sends and a replay stores: ten times the largest return of
the 0/1 reward at gamma 0.99, so one runaway TD error cannot take over prioritised sampling
(nor, as the replay's max priority, the priority of every new transition)."""


def clamp_priorities(
    priorities: np.ndarray, floor: float = MIN_PRIORITY, cap: float = MAX_PRIORITY
) -> np.ndarray:
    """A float64 copy of `priorities` within [floor, cap]: NaN and -inf read `floor`, +inf
    reads `cap` (a NaN says nothing about a transition; it is sampled least)."""
    out = np.nan_to_num(np.asarray(priorities, dtype=np.float64), nan=floor, posinf=cap,
                        neginf=floor)
    return np.clip(out, floor, cap, out=out)


@dataclass
class BareRequest(Message):
    """A request that carries nothing but its request id."""

    rid: int = wire(RID)


@message("info")
@dataclass
class InfoRequest(BareRequest):
    """The replay's counters and settings, answered by an info reply."""


@message("ping")
@dataclass
class Ping(BareRequest):
    """Whether the replay is there, answered by a pong."""


@message("snapshot")
@dataclass
class SnapshotRequest(BareRequest):
    """A snapshot now, answered by an info reply once it is written."""


# ---------------------------------------------------------------- replies of the replay


@message("ack")
@dataclass
class Ack(Message):
    rid: int = wire(RID)
    n: int = wire(Int(0, 2**62, "bad_value"))
    size: int = wire(Int(0, 2**62, "bad_value"))
    instance: int = wire(INSTANCE, default=0)
    """The server process's random id: a change tells clients the server restarted."""


@message("batch")
@dataclass
class BatchReply(Message):
    """Sent with a PackedBatch, received with a SampleBatch."""

    rid: int = wire(RID)
    batch: SampleBatch | PackedBatch = wire(BATCH)
    instance: int = wire(INSTANCE, default=0)


@message("info_reply")
@dataclass
class InfoReply(Message):
    rid: int = wire(RID)
    info: dict = wire(InfoMap())


@message("pong")
@dataclass
class Pong(Message):
    rid: int = wire(RID)
    instance: int = wire(INSTANCE, default=0)


@message("error")
@dataclass
class ErrorReply(Message):
    rid: int = wire(RID)
    reason: str = wire(Str(40))
    detail: str = wire(Str(400, keep=200))


# ---------------------------------------------------------------- broadcasts


@message("weights")
@dataclass
class Weights(Message):
    """The learner's broadcast: versioned named tensors (numpy in, numpy out)."""

    version: int = wire(Int(-1, 2**63 - 1))
    arch: str = wire(Str())
    tensors: dict[str, np.ndarray] = wire(Tensors(), default_factory=dict)
    meta: dict[str, float] = wire(Numbers(optional=True), default_factory=dict)
    """Learner counters at publication (updates, env_steps, time): for lag and eval logs."""


@dataclass
class Report(Message):
    """Who sends it (role, name), when, and its counters."""

    role: str = wire(Str(40))
    sender: str = wire(Str())
    time: float = wire(FiniteFloat())
    stats: dict[str, float] = wire(Numbers(), default_factory=dict)


@message("stats")
@dataclass
class Stats(Report):
    """A process's counters."""


@message("heartbeat")
@dataclass
class Heartbeat(Report):
    """A process's counters and where it serves them."""

    metrics_address: str = wire(Str(absent=""), default="")
    """host:port of the sender's /metrics, so a launcher can find processes started by hand."""


# ---------------------------------------------------------------- frames


def encode(msg: Message) -> bytes:
    """One frame: {"v", "type", then each field as its spec encodes it}."""
    body: dict[str, Any] = {"v": PROTOCOL_VERSION, "type": msg.TYPE}
    for name, spec in msg.SPECS:
        body[name] = spec.encode(getattr(msg, name))
    return msgpack.packb(body, use_bin_type=True)


def decode_message(
    frame: bytes, *, max_frame_bytes: int = MAX_FRAME_BYTES, width: int | None = None
) -> Message:
    """Parse and validate one frame; raise ProtocolError (never anything else) if malformed.

    `width`, when given, is the sensor width a transition chunk must have.
    """
    if len(frame) > max_frame_bytes:
        raise ProtocolError("oversized", f"{len(frame)} bytes > {max_frame_bytes}")
    if len(frame) > SMALL_FRAME_BYTES:  # a smaller frame cannot unpack to much
        count_objects(frame, MAX_OBJECTS)
    try:
        body = msgpack.unpackb(
            frame,
            raw=False,
            strict_map_key=True,
            max_bin_len=max_frame_bytes,
            max_str_len=1 << 16,
            max_array_len=MAX_ARRAY_LEN,
            max_map_len=MAX_MAP_LEN,
            max_ext_len=0,
        )
    except Exception as exc:  # msgpack raises several types (ExtraData, ValueError, ...)
        raise ProtocolError("not_msgpack", type(exc).__name__) from None
    if not isinstance(body, dict):
        raise ProtocolError("bad_schema", "message is not a map")
    if body.get("v") != PROTOCOL_VERSION or type(body.get("v")) is not int:
        raise ProtocolError("bad_version", f"protocol version {str(body.get('v'))[:20]}")
    type_name = body.get("type")
    cls = MESSAGE_TYPES.get(type_name) if isinstance(type_name, str) else None
    if cls is None:
        raise ProtocolError("unknown_type", f"message type {str(body.get('type'))[:40]!r}")
    cap = TYPE_MAX_FRAME_BYTES.get(body["type"], SMALL_FRAME_BYTES)
    if len(frame) > cap:
        error = ProtocolError("oversized", f"{body['type']}: {len(frame)} bytes > {cap}")
        error.rid = _valid_rid(body)
        raise error
    try:
        got: dict[str, Any] = {}
        for name, spec in cls.SPECS:
            raw = body[name] if name in body else spec.missing()
            got[name] = spec.decode(raw, name, got, width)
        return cls(**got)
    except ProtocolError as exc:
        exc.rid = _valid_rid(body)
        raise
    except Exception as exc:  # a schema gap must never crash a service
        error = ProtocolError("bad_schema", f"{type(exc).__name__}: {exc}"[:200])
        error.rid = _valid_rid(body)
        raise error from None


def decode_weights(frame: bytes) -> Weights:
    msg = decode_message(frame)
    if not isinstance(msg, Weights):
        raise ProtocolError("unknown_type", "not a weights message")
    return msg


def _valid_rid(body: dict) -> int | None:
    rid = body.get("rid")
    return rid if type(rid) is int and 0 <= rid < 2**63 else None

