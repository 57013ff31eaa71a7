"""Every message the services exchange, encoded with msgpack and validated on receipt: the
one module services import messages from.

A message is one msgpack map {"v": PROTOCOL_VERSION, "type": ..., ...}, declared once as a
dataclass whose fields carry their wire spec (`common.wire.messages`); chunks and batches
declare each array column's dtype, shape and bounds on their fields (`common.wire.chunks`,
`common.wire.batches`); arrays travel as [dtype string, shape, raw bytes] and the binary
obstacle images bit-packed (`common.wire.codec`).
Nothing is ever unpickled: msgpack carries only plain data, and a frame that does not fit
the schema raises `ProtocolError` with a short `reason` that servers count in their
rejection metrics. Input is bounded before it is used: each message type has a frame cap
(TYPE_MAX_FRAME_BYTES), a large frame's msgpack objects are counted from their headers
before anything is unpacked (MAX_OBJECTS), every chunk field has a magnitude bound (poses,
goals, radius, reward) and every float of a batch must be finite.
"""

from __future__ import annotations

import msgpack

from colloidnav.common.wire.batches import BATCH_FIELDS, MAX_BATCH_SIZE, PackedBatch, SampleBatch
from colloidnav.common.wire.chunks import (
    CHUNK_FIELDS,
    MAX_ANGLE,
    MAX_CHUNK_LEN,
    MAX_POSITION,
    MAX_RADIUS,
    MAX_REWARD,
    NO_LABEL,
    OPTIONAL_FIELDS,
    TransitionChunk,
    make_chunk,
    validate_chunk,
)
from colloidnav.common.wire.codec import (
    MAX_ARRAY_LEN,
    MAX_FRAME_BYTES,
    MAX_MAP_LEN,
    MAX_OBJECTS,
    MAX_STATS_ITEMS,
    MAX_TENSORS,
    MAX_WIDTH,
    REASONS,
    SMALL_FRAME_BYTES,
    TYPE_MAX_FRAME_BYTES,
    ProtocolError,
    count_objects,
    encode_array,
    pack_images,
    packed_len,
    unpack_images,
)
from colloidnav.common.wire.messages import (
    MESSAGE_TYPES,
    PROTOCOL_VERSION,
    Ack,
    BatchReply,
    ErrorReply,
    Heartbeat,
    InfoReply,
    InfoRequest,
    InsertRequest,
    Message,
    Ping,
    Pong,
    PriorityUpdate,
    SampleRequest,
    SnapshotRequest,
    Stats,
    Weights,
    decode_message,
    decode_weights,
    encode,
)

__all__ = [
    "BATCH_FIELDS", "CHUNK_FIELDS", "MAX_ANGLE", "MAX_ARRAY_LEN", "MAX_BATCH_SIZE",
    "MAX_CHUNK_LEN", "MAX_FRAME_BYTES", "MAX_MAP_LEN", "MAX_OBJECTS",
    "MAX_POSITION", "MAX_RADIUS", "MAX_REWARD", "MAX_STATS_ITEMS", "MAX_TENSORS",
    "MAX_WIDTH", "MESSAGE_TYPES", "NO_LABEL", "OPTIONAL_FIELDS", "PROTOCOL_VERSION", "REASONS",
    "SMALL_FRAME_BYTES", "TYPE_MAX_FRAME_BYTES", "Ack", "BatchReply", "ErrorReply",
    "Heartbeat", "InfoReply", "InfoRequest", "InsertRequest", "Message", "PackedBatch", "Ping",
    "Pong", "PriorityUpdate", "ProtocolError", "SampleBatch", "SampleRequest",
    "SnapshotRequest", "Stats", "TransitionChunk", "Weights", "count_objects",
    "decode_message", "decode_weights", "encode", "encode_array", "make_chunk", "msgpack",
    "pack_images", "packed_len", "unpack_images", "validate_chunk",
]
