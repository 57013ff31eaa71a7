"""Statistics of Fig. 5: which arrows of a value field descend the geodesic distance to the
target (overall and by distance from it), and how well each axis of an embedding, or its
best-aligned direction, follows a state variable."""

from __future__ import annotations

from itertools import pairwise
from typing import Any

import numpy as np
from scipy import ndimage

from colloidnav.services.report.context import finite_or_none

# geodesic distance bins (a) of the coherence table; PROXY_RADIUS (30 a) is an edge
DISTANCE_EDGES = (0.0, 10.0, 20.0, 30.0, 45.0, 60.0, 90.0, float("inf"))
COHERENT = 0.8
"""a distance bin is coherent where at least this share of its arrows descend."""


def filled(field: np.ndarray) -> np.ndarray:
    """The field with each NaN point (obstacle, unreachable) given its nearest finite value,
    so that gradients across obstacle edges stay defined."""
    missing = ~np.isfinite(field)
    if missing.all():
        return np.full_like(field, np.nan, dtype=float)
    nearest = ndimage.distance_transform_edt(missing, return_distances=False,
                                             return_indices=True)
    return np.asarray(field, dtype=float)[tuple(nearest)]


def unit_gradient(field: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """(u, w): the unit vector of steepest ascent of a (rows = y, cols = x) field; NaN where
    the field is NaN or flat."""
    gy, gx = np.gradient(filled(field), step)
    norm = np.hypot(gx, gy)
    ok = np.isfinite(field) & (norm > 0)
    safe = np.where(ok, norm, 1.0)
    return np.where(ok, gx / safe, np.nan), np.where(ok, gy / safe, np.nan)


def descending(u: np.ndarray, w: np.ndarray, geodesic: np.ndarray, step: float) -> np.ndarray:
    """True where the arrow (u, w) points down the geodesic distance (a positive component
    along its -gradient); False elsewhere, NaN arrows included."""
    gdy, gdx = np.gradient(filled(geodesic), step)
    with np.errstate(invalid="ignore"):
        return np.nan_to_num(-(u * gdx + w * gdy), nan=0.0) > 0


def share_by_distance(down: np.ndarray, geodesic: np.ndarray, arrows: np.ndarray,
                      edges: tuple[float, ...] = DISTANCE_EDGES) -> list[dict[str, Any]]:
    """Per geodesic-distance bin [lo, hi): how many arrows (where `arrows`) and the share of
    them that descend."""
    out = []
    for lo, hi in pairwise(edges):
        sel = arrows & np.isfinite(geodesic) & (geodesic >= lo) & (geodesic < hi)
        n = int(sel.sum())
        out.append({"from_a": lo, "to_a": hi if np.isfinite(hi) else None, "arrows": n,
                    "share": float(down[sel].mean()) if n else None,
                    "max_a": float(geodesic[sel].max()) if n else None})
    return out


def coherent_up_to(bins: list[dict[str, Any]], level: float = COHERENT) -> float | None:
    """The geodesic distance (a) up to which every bin from the target on has at least
    `level` of its arrows descending: the last such bin's upper edge, or the farthest arrow
    where every bin is coherent (None: not even the first)."""
    reach = None
    for b in bins:
        if b["arrows"] == 0:
            continue
        if b["share"] < level:
            return reach
        reach = b["to_a"] if b["to_a"] is not None else b["max_a"]
    # coherent everywhere: as far as the farthest arrow
    return max((b["max_a"] for b in bins if b["arrows"]), default=None)


def arrow_shares(field: np.ndarray, geodesic: np.ndarray, step: float, arrows: np.ndarray,
                 proxy_radius: float) -> dict[str, Any]:
    """The descending share of a field's arrows where `arrows`: overall, within and beyond
    the proxy radius (geodesic), by distance bin, and how far from the target it stays
    coherent."""
    u, w = unit_gradient(field, step)
    down = descending(u, w, geodesic, step)
    sel = arrows & np.isfinite(u)
    near = sel & (geodesic <= proxy_radius)
    far = sel & np.isfinite(geodesic) & (geodesic > proxy_radius)
    bins = share_by_distance(down, geodesic, sel)
    return {"arrows": int(sel.sum()),
            "share": float(down[sel].mean()) if sel.any() else None,
            "share_within_proxy": float(down[near].mean()) if near.any() else None,
            "share_beyond_proxy": float(down[far].mean()) if far.any() else None,
            "by_distance": bins, "coherent_up_to_a": coherent_up_to(bins)}


def _corr(a: np.ndarray, b: np.ndarray) -> float | None:
    if len(a) < 3 or np.std(a) == 0 or np.std(b) == 0:
        return None
    return finite_or_none(np.corrcoef(a, b)[0, 1])


def axis_correlations(embedding: np.ndarray, y: np.ndarray) -> dict[str, Any]:
    """Pearson r of each embedding axis with y, and of the best-aligned direction (the
    least-squares fit of y on both axes: its r is the multiple correlation, its angle is
    counter-clockwise from axis 1, in degrees)."""
    x = embedding - embedding.mean(axis=0)
    yc = y - y.mean()
    coef, *_ = np.linalg.lstsq(x, yc, rcond=None)
    norm = float(np.hypot(*coef))
    best = _corr(x @ (coef / norm), yc) if norm > 0 else None
    return {"axis_1": _corr(x[:, 0], yc), "axis_2": _corr(x[:, 1], yc), "best": best,
            "best_angle_deg": float(np.degrees(np.arctan2(coef[1], coef[0])))
            if norm > 0 else None}


def angle_to_target(states: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """|alpha| (radians, 0 = facing the target, pi = facing away) of poses (N, 3)."""
    d = goal[None] - states[:, :2]
    alpha = np.arctan2(d[:, 1], d[:, 0]) - states[:, 2]
    return np.abs((alpha + np.pi) % (2 * np.pi) - np.pi)
