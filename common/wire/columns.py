"""Array columns of chunks and batches: each field's wire dtype, trailing shape and bounds.

A column is declared once, on its dataclass field (`column(...)`); encoding, decoding and
validation read it from there (`columns(cls)`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from colloidnav.common.wire.codec import ProtocolError, packed_len

Check = Callable[[str, np.ndarray], None]
"""Raises ProtocolError unless the named array's values are acceptable."""


@dataclasses.dataclass(frozen=True)
class Column:
    dtype: str
    """numpy dtype string on the wire (and, for chunks, in memory)."""
    trail: tuple = ()
    """Trailing shape after the row count; "bits" stands for a packed image row."""
    finite: bool = False
    """No NaN or inf anywhere (checked before the `checks`)."""
    checks: tuple[Check, ...] = ()
    default: Any = None
    """What `make_chunk` fills in when the field is not given (None: required)."""
    optional: bool = False
    """May be absent on the wire: it then reads as `default` in every row."""
    read_as: str | None = None
    """numpy dtype a receiver converts the decoded array to (None: kept as it travels)."""

    @property
    def image(self) -> bool:
        return self.trail == ("bits",)

    def shape(self, n: int, width: int) -> tuple[int, ...]:
        return (n, *(packed_len(width) if d == "bits" else d for d in self.trail))


def column(dtype: str, trail: tuple = (), **spec: Any) -> Any:
    """A dataclass field holding an array column (options as `Column`'s)."""
    return dataclasses.field(metadata={"column": Column(dtype, trail, **spec)})


def columns(cls: type) -> dict[str, Column]:
    """name -> Column of every array field of a dataclass, in declaration order."""
    return {
        f.name: f.metadata["column"] for f in dataclasses.fields(cls) if "column" in f.metadata
    }


# ---------------------------------------------------------------- value checks


def abs_at_most(limit: float, detail: str, cols: Any = Ellipsis) -> Check:
    """|a[:, cols]| <= limit (all of a without `cols`); "{name}" in `detail` names the array."""

    def check(name: str, a: np.ndarray) -> None:
        if np.abs(a if cols is Ellipsis else a[:, cols]).max() > limit:
            raise ProtocolError("bad_value", detail.replace("{name}", name))

    return check


def at_most(limit: int, detail: str) -> Check:
    def check(name: str, a: np.ndarray) -> None:
        if a.max() > limit:
            raise ProtocolError("bad_value", detail.replace("{name}", name))

    return check


def at_least(limit: int, detail: str) -> Check:
    def check(name: str, a: np.ndarray) -> None:
        if a.min() < limit:
            raise ProtocolError("bad_value", detail.replace("{name}", name))

    return check


def zero_or_one(name: str, a: np.ndarray) -> None:
    """A bool column whose bytes are 0 or 1 (numpy reads any other byte as True)."""
    if a.view(np.uint8).max() > 1:
        raise ProtocolError("bad_value", f"{name} is not a 0/1 bool")


def nan_or_within(lo: float, hi: float, detail: str) -> Check:
    """NaN (unknown) or a value in [lo, hi]."""

    def check(name: str, a: np.ndarray) -> None:
        if not (np.isnan(a) | ((a >= lo) & (a <= hi))).all():
            raise ProtocolError("bad_value", detail.replace("{name}", name))

    return check


def check_columns(cols: dict[str, Column], arrays: dict[str, Any], n: int, width: int) -> None:
    """Every column's dtype and shape, then finiteness, then its value checks."""
    for name, col in cols.items():
        a = arrays[name]
        if not isinstance(a, np.ndarray) or a.dtype.str != col.dtype:
            got = getattr(a, "dtype", type(a))
            raise ProtocolError("bad_dtype", f"{name}: {got} is not {col.dtype}")
        if a.shape != col.shape(n, width):
            raise ProtocolError("bad_shape", f"{name}: shape {a.shape}")
    check_values(cols, arrays)


def check_values(cols: dict[str, Column], arrays: dict[str, np.ndarray]) -> None:
    """Finiteness of every finite column first, then each column's checks in turn."""
    for name, col in cols.items():
        if col.finite and not np.isfinite(arrays[name]).all():
            raise ProtocolError("non_finite", f"{name} holds NaN or inf")
    for name, col in cols.items():
        for check in col.checks:
            check(name, arrays[name])
