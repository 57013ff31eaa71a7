"""Sampled batches: what the replay sends a learner, declared once with every field's wire spec.

The replay sends a `PackedBatch` (its stored arrays, images still bit-packed); the learner
receives a `SampleBatch` (images unpacked, counts and actions as int64). Each SampleBatch
field's `column(...)` gives its wire dtype and what a receiver converts it to; every float of
a batch must be finite.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from colloidnav.common.wire.codec import (
    MAX_WIDTH,
    ProtocolError,
    check_planes,
    decode_array,
    encode_array,
    unpack_images,
)
from colloidnav.common.wire.columns import column, columns
from colloidnav.common.wire.fields import Spec

MAX_BATCH_SIZE = 8192
"""Most transitions in one sample request."""


@dataclass(eq=False)
class SampleBatch:
    """B transitions for the learner. `goal_offset` and `next_goal_offset` are the body-frame
    (forward, left) offsets of the (proxy) goal seen from s and s'; `goal` is the world-frame
    goal the transition was sampled for (relabelled or original)."""

    ids: np.ndarray = column("<u8")  # uint64 (B,)
    image: np.ndarray = column("|u1", ("bits",))
    """uint8 (B, W, W): 0/1 obstacle pixels."""
    goal_offset: np.ndarray = column("<f4", (2,), finite=True)  # float32 (B, 2)
    action: np.ndarray = column("|u1", read_as="<i8")  # int64 (B,)
    reward: np.ndarray = column("<f4", finite=True)  # float32 (B,)
    next_image: np.ndarray = column("|u1", ("bits",))  # uint8 (B, W, W)
    next_goal_offset: np.ndarray = column("<f4", (2,), finite=True)  # float32 (B, 2)
    terminated: np.ndarray = column("|b1", read_as="<f4")  # float32 (B,)
    n_steps: np.ndarray = column("|u1", read_as="<i8")  # int64 (B,)
    weights: np.ndarray = column("<f4", finite=True)
    """float32 (B,) importance weights, 1 for uniform sampling."""
    relabelled: np.ndarray = column("|b1")  # bool (B,) goal replaced by hindsight
    weights_version: np.ndarray = column("<i8")  # int64 (B,)
    goal: np.ndarray = column("<f8", (2,), finite=True)  # float64 (B, 2) world frame
    teacher_action: np.ndarray = column("|u1", read_as="<i8")
    """int64 (B,) the teacher's action in s, NO_LABEL if none."""

    def __len__(self) -> int:
        return len(self.ids)


BATCH_COLUMNS = columns(SampleBatch)
BATCH_FIELDS: dict[str, tuple[str, tuple]] = {
    name: (col.dtype, col.trail) for name, col in BATCH_COLUMNS.items()
}
"""Wire schema of a batch: name -> (dtype, trailing shape); "bits": a packed image row."""


@dataclass(eq=False)
class PackedBatch:
    """A batch as the replay stores and sends it: `arrays` follow BATCH_FIELDS (any dtype
    that converts), images of W = `width` bit-packed."""

    arrays: dict[str, np.ndarray]
    width: int


class BatchSpec(Spec):
    """A batch on the wire: {width, n, fields: {name: array}}; a PackedBatch is sent,
    a SampleBatch received."""

    def encode(self, value: PackedBatch) -> dict:
        arrays = value.arrays
        return {
            "width": value.width,
            "n": len(arrays["ids"]),
            "fields": {
                name: encode_array(np.asarray(arrays[name], dtype=col.dtype))
                for name, col in BATCH_COLUMNS.items()
            },
        }

    def decode(self, raw: Any, name: str, got: dict[str, Any], width: int | None) -> SampleBatch:
        if not isinstance(raw, dict):
            raise ProtocolError("bad_schema", "batch is not a map")
        w, n, fields = raw.get("width"), raw.get("n"), raw.get("fields")
        if type(w) is not int or type(n) is not int or not isinstance(fields, dict):
            raise ProtocolError("bad_schema", "batch needs int width, int n and fields")
        if not 1 <= w <= MAX_WIDTH or not 0 <= n <= MAX_BATCH_SIZE:
            raise ProtocolError("bad_value", "batch width or size out of range")
        check_planes(raw)
        if set(fields) != set(BATCH_COLUMNS):
            raise ProtocolError("bad_schema", "batch fields differ from the schema")
        out: dict[str, np.ndarray] = {}
        for key, col in BATCH_COLUMNS.items():
            a = decode_array(fields[key], key, col.dtype, col.shape(n, w))
            if col.finite and not np.isfinite(a).all():
                raise ProtocolError("non_finite", f"batch {key} holds NaN or inf")
            if col.image:
                a = unpack_images(a, w)
            elif col.read_as is not None:
                a = a.astype(col.read_as)
            out[key] = a
        return SampleBatch(**out)


BATCH = BatchSpec()
