"""Wire specs of message fields: how a value travels, and what a received one must satisfy.

A message's dataclass declares each field with `wire(spec)`; encoding turns a field's value
into plain msgpack data with `spec.encode`, decoding checks the received data with
`spec.decode` (raising ProtocolError with the reason a server counts) and returns the value.
A field missing from a received map reads as `spec.missing()` (None: required, refused).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from colloidnav.common.wire.codec import (
    MAX_STATS_ITEMS,
    MAX_TENSORS,
    ProtocolError,
    decode_array,
    decode_tensor,
    encode_array,
)


class Spec:
    """How one field travels; subclasses override `encode` and `decode`."""

    absent: Any = None
    """The value a field missing on the wire reads as (None: it is required)."""

    def missing(self) -> Any:
        """What a field missing from a received map reads as (then decoded as received)."""
        return self.absent

    def encode(self, value: Any) -> Any:
        return value

    def decode(self, raw: Any, name: str, got: dict[str, Any], width: int | None) -> Any:
        """`raw` as received; `got` the fields decoded before this one; `width` the sensor
        width a receiver requires of transition chunks (None: any)."""
        raise NotImplementedError


def wire(spec: Spec, **field_options: Any) -> Any:
    """A dataclass field that travels as `spec` says (options as for dataclasses.field)."""
    return dataclasses.field(metadata={"wire": spec}, **field_options)


def wire_specs(cls: type) -> tuple[tuple[str, Spec], ...]:
    """(name, spec) of every wire field of a dataclass, in declaration order."""
    return tuple(
        (f.name, f.metadata["wire"]) for f in dataclasses.fields(cls) if "wire" in f.metadata
    )


@dataclasses.dataclass(frozen=True)
class Int(Spec):
    """An int in [lo, hi]; a value of another type is bad_schema, one out of range
    `range_reason`."""

    lo: int
    hi: int
    range_reason: str = "bad_schema"
    absent: Any = None

    def encode(self, value: Any) -> int:
        return int(value)

    def decode(self, raw: Any, name: str, got: dict[str, Any], width: int | None) -> int:
        if type(raw) is not int or (
            not self.lo <= raw <= self.hi and self.range_reason == "bad_schema"
        ):
            least = "a non-negative int" if self.lo == 0 else f"an int >= {self.lo}"
            raise ProtocolError("bad_schema", f"{name} must be {least}")
        if not self.lo <= raw <= self.hi:
            raise ProtocolError(self.range_reason, f"{name}={raw} not in [{self.lo}, {self.hi}]")
        return raw


RID = Int(0, 2**63 - 1)
"""A request id: a reply carries its request's."""
INSTANCE = Int(0, 2**63 - 1, absent=0)
"""The replying server process's random id (absent: 0)."""


@dataclasses.dataclass(frozen=True)
class Str(Spec):
    """A string of at most `limit` characters; `keep` shortens what is sent."""

    limit: int = 200
    keep: int | None = None
    absent: Any = None

    def encode(self, value: Any) -> str:
        return str(value)[: self.keep]

    def decode(self, raw: Any, name: str, got: dict[str, Any], width: int | None) -> str:
        if not isinstance(raw, str) or len(raw) > self.limit:
            raise ProtocolError(
                "bad_schema", f"{name} must be a string of at most {self.limit} chars"
            )
        return raw


@dataclasses.dataclass(frozen=True)
class FiniteFloat(Spec):
    """A float (an int is refused), finite."""

    def encode(self, value: Any) -> float:
        return float(value)

    def decode(self, raw: Any, name: str, got: dict[str, Any], width: int | None) -> float:
        if type(raw) is not float:
            raise ProtocolError("bad_schema", f"{name} must be a float")
        if not math.isfinite(raw):
            raise ProtocolError("non_finite", f"{name} is not finite")
        return raw


@dataclasses.dataclass(frozen=True)
class Numbers(Spec):
    """A small map of str -> finite number (stats, counters); `optional`: a missing one
    reads as an empty map."""

    optional: bool = False

    def missing(self) -> Any:
        return {} if self.optional else None

    def encode(self, value: Any) -> dict:
        return value or {}

    def decode(self, raw: Any, name: str, got: dict[str, Any], width: int | None) -> dict:
        if not isinstance(raw, dict) or len(raw) > MAX_STATS_ITEMS:
            raise ProtocolError("bad_schema", f"{name} must be a small map")
        for k, v in raw.items():
            if not isinstance(k, str) or type(v) not in (int, float):
                raise ProtocolError("bad_schema", f"{name} map str -> number")
            if type(v) is float and not math.isfinite(v):
                raise ProtocolError("non_finite", f"{name}[{k[:40]!r}] is not finite")
        return raw


@dataclasses.dataclass(frozen=True)
class InfoMap(Spec):
    """str -> scalar, or (one level down) a list of such maps (e.g. the actors heard from)."""

    def decode(self, raw: Any, name: str, got: dict[str, Any], width: int | None) -> dict:
        return _info_map(raw, 0)


def _info_map(obj: Any, depth: int) -> dict:
    if not isinstance(obj, dict) or len(obj) > MAX_STATS_ITEMS:
        raise ProtocolError("bad_schema", "info must be a small map")
    for k, v in obj.items():
        if not isinstance(k, str):
            raise ProtocolError("bad_schema", "info keys are strings")
        if isinstance(v, list) and depth == 0 and len(v) <= 4096:
            for item in v:
                _info_map(item, depth + 1)
        elif type(v) not in (int, float, str, bool):
            raise ProtocolError("bad_schema", "info maps str -> scalar")
    return obj


@dataclasses.dataclass(frozen=True)
class Vector(Spec):
    """A 1-d array of one dtype, of at most `max_len` elements or exactly as long as the
    field `length_of`; `finite` and `at_least` bound its values."""

    dtype: str
    max_len: int = 0
    length_of: str = ""
    finite: bool = False
    at_least: float | None = None

    def encode(self, value: Any) -> list:
        return encode_array(np.asarray(value, dtype=self.dtype))

    def decode(self, raw: Any, name: str, got: dict[str, Any], width: int | None) -> np.ndarray:
        if self.length_of:
            n = len(got[self.length_of])
        else:
            if not isinstance(raw, list) or len(raw) != 3 or not isinstance(raw[1], list):
                raise ProtocolError("bad_schema", f"{name} must be an array")
            n = raw[1][0] if len(raw[1]) == 1 else -1
            if type(n) is not int or not 0 <= n <= self.max_len:
                raise ProtocolError("bad_shape", f"{name}: length out of range")
        a = decode_array(raw, name, self.dtype, (n,))
        if self.finite and not np.isfinite(a).all():
            raise ProtocolError("non_finite", f"{name} hold NaN or inf")
        if self.at_least is not None and n and a.min() < self.at_least:
            raise ProtocolError("bad_value", f"{name}: a value below {self.at_least:g}")
        return a


@dataclasses.dataclass(frozen=True)
class Tensors(Spec):
    """Named arrays of free shape (weights): [[name, dtype, shape, bytes], ...]."""

    def encode(self, value: Any) -> list:
        return [[name, *encode_array(np.asarray(t))] for name, t in value.items()]

    def decode(self, raw: Any, name: str, got: dict[str, Any], width: int | None) -> dict:
        if not isinstance(raw, list) or len(raw) > MAX_TENSORS:
            raise ProtocolError("bad_schema", f"{name} must be a list")
        out = dict(decode_tensor(t) for t in raw)
        if len(out) != len(raw):
            raise ProtocolError("bad_schema", "duplicate tensor names")
        return out
