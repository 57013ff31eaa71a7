"""Transition chunks: what an actor inserts, declared once with every field's wire spec.

`TransitionChunk` holds one array per field; each field's `column(...)` gives its dtype, its
trailing shape and the bounds its values must keep (poses, goals, radius, reward, distances).
One validator, `validate_chunk`, checks a chunk however it was made: by `make_chunk`, from
the wire (`CHUNK`, the wire spec of the insert message's chunk) or from a write-ahead log.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from colloidnav.common.params import PROXY_RADIUS, SENSOR_WIDTH
from colloidnav.common.wire.codec import (
    MAX_WIDTH,
    ProtocolError,
    check_planes,
    decode_array,
    encode_array,
    pack_images,
    unpack_images,
)
from colloidnav.common.wire.columns import (
    abs_at_most,
    at_least,
    at_most,
    check_columns,
    column,
    columns,
    nan_or_within,
    zero_or_one,
)
from colloidnav.common.wire.fields import Spec

NO_LABEL = 2
"""`teacher_action` of a transition no teacher labelled (free space, relabelled goals)."""
MAX_CHUNK_LEN = 8192
"""Most transitions in one insert message."""
MAX_POSITION = 1e6
"""Largest |x|, |y| of a pose or goal, in a (maps have no size on the wire: a generous bound)."""
MAX_ANGLE = 1e6
"""Largest |theta| of a pose (orientations are not wrapped, they diffuse)."""
MAX_RADIUS = 1e3
"""Largest proxy-target radius of a chunk, in a."""
MAX_REWARD = 1e3
"""Largest |reward| of a transition (an n-step sum included)."""

_XY = abs_at_most(MAX_POSITION, f"{{name}}: |x| or |y| > {MAX_POSITION:g}", slice(0, 2))
_THETA = abs_at_most(MAX_ANGLE, f"{{name}}: |theta| > {MAX_ANGLE:g}", 2)
_PROXY = nan_or_within(
    -MAX_POSITION, MAX_POSITION, f"{{name}}: NaN or |x|, |y| <= {MAX_POSITION:g}")


@dataclass(eq=False)
class TransitionChunk:
    """n transitions as one array per field; construction validates every array.

    `image` and `next_image` hold the bit-packed images (n, ceil(W*W/8)); use
    `make_chunk` to build a chunk from (n, W, W) images and loosely typed arrays.
    `goal` is the episode's world-frame goal (x, y).
    `terminated` means the goal was reached (no bootstrap); `truncated` means the time
    limit ended the episode (bootstrap). With `n_steps > 1` the reward is the discounted
    n-step sum and next_* is s_{t+n}. `goal_distance` / `next_goal_distance` are the
    geodesic distances of pose / next_pose to the goal (NaN: unknown), for reward shaping;
    they are optional on the wire and read NaN where absent.
    `teacher_action` is the action a map-aware teacher would take in `pose` (0, 1), or
    NO_LABEL where no teacher knows the map; the agent's network never reads it.
    `proxy` / `next_proxy` are the world points the observations of pose / next_pose point
    to for the episode's goal (`common.sim.proxy`); NaN (or absent on the wire): the goal,
    clipped to `radius` along the straight line.
    `stream` and `seq` are the chunk's identity: its sender's random 64-bit stream id and the
    chunk's number in that stream (from 1). The replay stores a chunk id once and
    acknowledges repeats without storing them, so a sender may resend what it has not seen
    acknowledged; seq 0 (no identity, e.g. an older sender) is never deduplicated.
    """

    id: np.ndarray = column("<u8")
    actor_id: np.ndarray = column("<u4")
    episode_id: np.ndarray = column("<u8")
    step: np.ndarray = column("<u4")
    weights_version: np.ndarray = column("<i8")
    image: np.ndarray = column("|u1", ("bits",))
    next_image: np.ndarray = column("|u1", ("bits",))
    pose: np.ndarray = column("<f8", (3,), finite=True, checks=(_XY, _THETA))
    next_pose: np.ndarray = column("<f8", (3,), finite=True, checks=(_XY, _THETA))
    goal: np.ndarray = column("<f8", (2,), finite=True, checks=(_XY,))
    action: np.ndarray = column("|u1", checks=(at_most(1, "action not in {0, 1}"),))
    reward: np.ndarray = column("<f4", finite=True, checks=(abs_at_most(
        MAX_REWARD, f"reward outside [-{MAX_REWARD:g}, {MAX_REWARD:g}]"),))
    terminated: np.ndarray = column("|b1", checks=(zero_or_one,))
    truncated: np.ndarray = column("|b1", checks=(zero_or_one,))
    n_steps: np.ndarray = column("|u1", checks=(at_least(1, "n_steps < 1"),), default=1)
    teacher_action: np.ndarray = column("|u1", checks=(at_most(
        NO_LABEL, f"teacher_action not in {{0, 1, {NO_LABEL} (none)}}"),), default=NO_LABEL)
    proxy: np.ndarray = column("<f8", (2,), checks=(_PROXY,), default=np.nan, optional=True)
    next_proxy: np.ndarray = column(
        "<f8", (2,), checks=(_PROXY,), default=np.nan, optional=True)
    width: int = SENSOR_WIDTH
    radius: float = PROXY_RADIUS
    stream: int = 0
    seq: int = 0

    def __post_init__(self) -> None:
        validate_chunk(self)

    @property
    def n(self) -> int:
        return len(self.id)

    def images(self) -> np.ndarray:
        return unpack_images(self.image, self.width)

    def next_images(self) -> np.ndarray:
        return unpack_images(self.next_image, self.width)

    def arrays(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name) for name in CHUNK_COLUMNS}


CHUNK_COLUMNS = columns(TransitionChunk)
CHUNK_FIELDS: dict[str, tuple[str, tuple]] = {
    name: (col.dtype, col.trail) for name, col in CHUNK_COLUMNS.items()
}
"""name -> (dtype, trailing shape) of every chunk array; "bits": the packed image length."""
OPTIONAL_FIELDS = tuple(name for name, col in CHUNK_COLUMNS.items() if col.optional)
"""May be absent on the wire: they then read NaN (`proxy`, `next_proxy`: the straight line)."""


def check_layout(width: Any, n: int, required_width: int | None = None) -> None:
    """The sizes every array shape follows from: sensor width and row count."""
    if type(width) is not int or not 1 <= width <= MAX_WIDTH:
        raise ProtocolError("bad_value", "width out of range")
    if required_width is not None and width != required_width:
        raise ProtocolError("bad_value", f"sensor width {width} != {required_width}")
    if not 1 <= n <= MAX_CHUNK_LEN:
        raise ProtocolError("bad_shape", f"chunk length {n} not in [1, {MAX_CHUNK_LEN}]")


def validate_chunk(chunk: TransitionChunk, width: int | None = None) -> None:
    """Raise ProtocolError unless every field has its dtype, shape and a sane value."""
    n = len(chunk.id) if isinstance(chunk.id, np.ndarray) else -1
    check_layout(chunk.width, n, width)
    if not isinstance(chunk.radius, float) or not math.isfinite(chunk.radius):
        raise ProtocolError("non_finite", "radius is not a finite float")
    if chunk.radius <= 0:
        raise ProtocolError("bad_value", "radius must be positive")
    if chunk.radius > MAX_RADIUS:
        raise ProtocolError("bad_value", f"radius {chunk.radius:.3g} > {MAX_RADIUS:g}")
    for name in ("stream", "seq"):
        value = getattr(chunk, name)
        if type(value) is not int or not 0 <= value < 2**64:
            raise ProtocolError("bad_schema", f"chunk {name} must be an int in [0, 2**64)")
    arrays = {name: getattr(chunk, name) for name in CHUNK_COLUMNS}
    check_columns(CHUNK_COLUMNS, arrays, n, chunk.width)


def make_chunk(
    *,
    ids: np.ndarray,
    width: int = SENSOR_WIDTH,
    radius: float | None = None,
    **fields: Any,
) -> TransitionChunk:
    """Build a chunk from (n, W, W) images and arrays of any numeric dtype (scalars broadcast
    over the rows); the keywords are the chunk's fields (`ids` for `id`), those with a default
    may be left out."""
    ids = np.asarray(ids, dtype="<u8").reshape(-1)
    n = len(ids)
    unknown = set(fields) - set(CHUNK_COLUMNS) | ({"id"} & set(fields))
    if unknown:
        raise TypeError(f"make_chunk() got unexpected fields {sorted(unknown)}")
    missing = [name for name, col in CHUNK_COLUMNS.items()
               if name != "id" and name not in fields and col.default is None]
    if missing:
        raise TypeError(f"make_chunk() lacks fields {missing}")
    for name in ("image", "next_image"):
        fields[name] = np.asarray(fields[name])
        if fields[name].shape != (n, width, width):
            raise ProtocolError("bad_shape", f"images must be ({n}, {width}, {width})")
    arrays: dict[str, Any] = {"id": ids}
    for name, col in CHUNK_COLUMNS.items():
        if name == "id":
            continue
        value = fields.get(name, col.default)
        if col.image:
            arrays[name] = pack_images(value)
        elif col.trail:
            value = np.asarray(value, dtype=col.dtype)
            if value.ndim == 0:  # a default: every row
                value = np.broadcast_to(value, (n, *col.trail))
            arrays[name] = np.ascontiguousarray(value)
        else:  # one value per row; a scalar broadcasts
            arrays[name] = np.empty(n, dtype=col.dtype)
            arrays[name][...] = value
    return TransitionChunk(
        **arrays, width=int(width), radius=float(PROXY_RADIUS if radius is None else radius),
    )


class ChunkSpec(Spec):
    """A chunk on the wire: {width, radius, n, stream, seq, fields: {name: array}}. A chunk
    without stream and seq (0) is never deduplicated; "planes", if sent, must be 1."""

    def encode(self, value: TransitionChunk) -> dict:
        return {
            "width": value.width,
            "radius": value.radius,
            "n": value.n,
            "stream": value.stream,
            "seq": value.seq,
            "fields": {name: encode_array(a) for name, a in value.arrays().items()},
        }

    def decode(
        self, raw: Any, name: str, got: dict[str, Any], width: int | None
    ) -> TransitionChunk:
        if not isinstance(raw, dict):
            raise ProtocolError("bad_schema", "chunk is not a map")
        w, radius, n, fields = (raw.get(k) for k in ("width", "radius", "n", "fields"))
        if type(w) is not int or type(n) is not int or not isinstance(fields, dict):
            raise ProtocolError("bad_schema", "chunk needs int width, int n and fields")
        if type(radius) is not float:
            raise ProtocolError("bad_schema", "chunk radius is not a float")
        check_planes(raw)
        check_layout(w, n, width)
        if not set(CHUNK_FIELDS) - set(OPTIONAL_FIELDS) <= set(fields) <= set(CHUNK_FIELDS):
            raise ProtocolError("bad_schema", "chunk fields differ from the schema")
        arrays = {
            key: decode_array(fields[key], key, col.dtype, col.shape(n, w))
            if key in fields
            else np.full(col.shape(n, w), col.default, dtype=col.dtype)
            for key, col in CHUNK_COLUMNS.items()
        }
        return TransitionChunk(
            **arrays, width=w, radius=radius, stream=raw.get("stream", 0), seq=raw.get("seq", 0),
        )


CHUNK = ChunkSpec()
