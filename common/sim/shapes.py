"""The shapes obstacle maps are made of, and how generators place them.

Every shape is rasterised onto cell centres, in the window of the map that holds it (a
`Patch`; `common.sim.raster`). A `Canvas` places free-standing shapes at least `gap` cells
apart (so corridors stay passable) and counts the obstacle cover; `place_until` adds shapes
from a maker until a count or a cover is reached: the makers of random blobs, blocks, moons,
U-shapes and wedges (`Maker`, and a `Mix` of them) run all their tries in one numba call
(`common.sim.placement`), any other callable try by try. `finish` fills sealed pockets
(free cells outside the largest 4-connected free region, so that no particle can start where
it can never leave) and checks the cover range; `retry` runs a randomised build until it
does.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from colloidnav.common.sim.maps import ObstacleMap, fill_pockets
from colloidnav.common.sim.placement import (
    BLOB,
    BLOCK,
    MOON,
    REENTRANT,
    WEDGE,
    draw_shape,
    paint,
    place,
)
from colloidnav.common.sim.raster import (
    crescent_of,
    ellipse_of,
    overlaps,
    rectangle_of,
    u_shape_of,
    wedge_of,
)

Shape = np.ndarray  # bool (rows, cols) mask of one obstacle
ShapeMaker = Callable[[np.random.Generator, tuple[int, int]], "Patch"]

_MAX_TRIES = 4000


# ---------------------------------------------------------------- shape primitives


@dataclass(frozen=True)
class Patch:
    """One shape as the window of the map that holds it: `window` (bool) at `box` of a map
    of `shape`; the cells outside the window are free."""

    shape: tuple[int, int]
    box: tuple[slice, slice]
    window: np.ndarray

    def mask(self) -> Shape:
        """The shape's full (rows, cols) mask."""
        mask = np.zeros(self.shape, dtype=bool)
        mask[self.box] = self.window
        return mask


def _patch(shape: tuple[int, int],
           drawn: tuple[int, int, int, int, np.ndarray]) -> Patch:
    r0, r1, c0, c1, window = drawn
    return Patch(shape, (slice(r0, r1), slice(c0, c1)), window)


def ellipse_patch(
    shape: tuple[int, int], cx: float, cy: float, a: float, b: float, angle: float = 0.0
) -> Patch:
    """`ellipse` as a Patch."""
    return _patch(shape, ellipse_of(*shape, cx, cy, a, b, angle))


def ellipse(
    shape: tuple[int, int], cx: float, cy: float, a: float, b: float, angle: float = 0.0
) -> Shape:
    """Cells whose centre lies in the ellipse with semi-axes a (along `angle`) and b."""
    return ellipse_patch(shape, cx, cy, a, b, angle).mask()


def rectangle_patch(shape: tuple[int, int], x0: int, y0: int, w: int, h: int) -> Patch:
    """`rectangle` as a Patch."""
    return _patch(shape, rectangle_of(*shape, x0, y0, w, h))


def rectangle(shape: tuple[int, int], x0: int, y0: int, w: int, h: int) -> Shape:
    """Axis-aligned block of w x h cells with lower-left cell (x0, y0), clipped to the map."""
    return rectangle_patch(shape, x0, y0, w, h).mask()


def crescent_patch(
    shape: tuple[int, int],
    cx: float,
    cy: float,
    radius: float,
    angle: float,
    bite: float = 0.8,
    shift: float = 0.45,
) -> Patch:
    """`crescent` as a Patch."""
    return _patch(shape, crescent_of(*shape, cx, cy, radius, angle, bite, shift))


def crescent(
    shape: tuple[int, int],
    cx: float,
    cy: float,
    radius: float,
    angle: float,
    bite: float = 0.8,
    shift: float = 0.45,
) -> Shape:
    """A moon: the disc of `radius` minus a disc of bite*radius shifted by shift*radius
    towards `angle`, leaving a concave trap that opens that way."""
    return crescent_patch(shape, cx, cy, radius, angle, bite, shift).mask()


def u_shape_patch(
    shape: tuple[int, int], x0: int, y0: int, w: int, h: int, thick: int, opening: str
) -> Patch:
    """`u_shape` as a Patch."""
    if opening not in ("N", "S", "E", "W"):
        raise ValueError(f"opening must be N, S, E or W, got {opening!r}")
    return _patch(shape, u_shape_of(*shape, x0, y0, w, h, thick, "NSEW".index(opening)))


def u_shape(
    shape: tuple[int, int], x0: int, y0: int, w: int, h: int, thick: int, opening: str
) -> Shape:
    """A reentrant rectangle: the w x h frame of width `thick` with side `opening`
    ('N', 'S', 'E' or 'W'; N is +y) left open."""
    return u_shape_patch(shape, x0, y0, w, h, thick, opening).mask()


def wedge_patch(
    shape: tuple[int, int],
    cx: float,
    cy: float,
    arms: tuple[float, float],
    direction: float,
    opening: float,
    thick: float,
) -> Patch:
    """`wedge` as a Patch."""
    return _patch(shape, wedge_of(*shape, cx, cy, arms[0], arms[1], direction, opening, thick))


def wedge(
    shape: tuple[int, int],
    cx: float,
    cy: float,
    arms: tuple[float, float],
    direction: float,
    opening: float,
    thick: float,
) -> Shape:
    """A V/L-shaped trap: two bars of width `thick` and lengths `arms` joined at the vertex
    (cx, cy), `opening` radians apart, the pocket between them facing `direction`."""
    return wedge_patch(shape, cx, cy, arms, direction, opening, thick).mask()


def wall_band(
    rng: np.random.Generator, shape: tuple[int, int], thick: int = 2, reach: float = 0.55
) -> Shape:
    """A wall from a random map edge reaching `reach` of the span across, with perpendicular
    teeth (notches and dead-end bays) and an L-shaped hook at its free end."""
    rows, cols = shape
    vertical = bool(rng.integers(2))
    span, across = (rows, cols) if vertical else (cols, rows)
    length = int(reach * span)
    pos = int(rng.integers(across // 5, across - across // 5 - thick))
    from_low = bool(rng.integers(2))
    # built as a horizontal band along +x from x=0, then flipped/transposed into place
    canvas = np.zeros((across, span), dtype=bool)
    canvas[pos : pos + thick, :length] = True
    x = int(rng.integers(6, 10))
    while x < length - 6:
        tooth = int(rng.integers(6, 12))  # deep enough to make dead-end bays
        side = 1 if rng.random() < 0.5 else -1
        y_lo = pos + thick if side > 0 else pos - tooth
        canvas[max(y_lo, 0) : max(y_lo + tooth, 0), x : x + thick] = True
        x += int(rng.integers(8, 13))
    hook = int(rng.integers(8, 13))
    side = 1 if rng.random() < 0.5 else -1
    y_lo = pos + thick if side > 0 else pos - hook
    canvas[max(y_lo, 0) : max(y_lo + hook, 0), length - thick : length] = True
    if not from_low:
        canvas = canvas[:, ::-1]
    return canvas.T if vertical else canvas


# ---------------------------------------------------------------- placement and makers


@dataclass
class Canvas:
    """An obstacle grid plus the cells a new free-standing shape may not touch."""

    grid: np.ndarray
    gap: int
    edge_gap: int

    def __post_init__(self) -> None:
        self.forbid = np.zeros_like(self.grid)
        if self.edge_gap > 0:
            e = self.edge_gap
            self.forbid[:e, :] = self.forbid[-e:, :] = True
            self.forbid[:, :e] = self.forbid[:, -e:] = True
        self._disc = _disc(self.gap)
        self._filled = int(self.grid.sum())

    @property
    def cover(self) -> float:
        return self._filled / self.grid.size  # == grid.mean(), kept count by count

    def add(self, mask: Shape) -> None:
        """Paint a shape unconditionally (walls attached to the map edge)."""
        self.grid |= mask
        self._filled = int(self.grid.sum())
        rows, cols = np.nonzero(mask.any(axis=1))[0], np.nonzero(mask.any(axis=0))[0]
        if len(rows) == 0:
            return
        # dilate only the shape's bounding box, padded by the gap
        r0, r1 = max(rows[0] - self.gap, 0), rows[-1] + self.gap + 1
        c0, c1 = max(cols[0] - self.gap, 0), cols[-1] + self.gap + 1
        window = ndimage.binary_dilation(mask[r0:r1, c0:c1], structure=self._disc)
        self.forbid[r0:r1, c0:c1] |= window

    def try_place(self, shape: Shape | Patch) -> bool:
        """Paint a free-standing shape if it keeps `gap` cells from everything else."""
        if isinstance(shape, Patch):
            rows, cols = shape.box
            if not shape.window.any() or overlaps(shape.window, self.forbid, rows.start,
                                                  cols.start):
                return False
            self._filled += paint(self.grid, self.forbid, self._disc, rows.start, cols.start,
                                  shape.window)
            return True
        if not shape.any() or (shape & self.forbid).any():
            return False
        self.add(shape)
        return True


def _disc(radius: int) -> np.ndarray:
    if radius <= 0:
        return np.ones((1, 1), dtype=bool)
    yy, xx = np.mgrid[-radius : radius + 1, -radius : radius + 1]
    return np.hypot(xx, yy) <= radius + 0.5


@dataclass(frozen=True)
class Maker:
    """A shape maker of one of `common.sim.placement`'s kinds: called with a generator and
    the map's (rows, cols), it draws one shape; `place_until` runs its tries in numba."""

    kind: int
    params: tuple[float, float, float, float]

    def __call__(self, rng: np.random.Generator, shape: tuple[int, int]) -> Patch:
        return _patch(shape, draw_shape(rng, self.kind, np.array(self.params), *shape))


@dataclass(frozen=True)
class Mix:
    """A shape maker that picks one of `makers` by the weights `p` (a uniform number drawn
    first, as `rng.choice(len(makers), p=p)` draws it), then draws its shape."""

    makers: tuple[Maker, ...]
    p: np.ndarray

    @property
    def cdf(self) -> np.ndarray:
        cdf = np.cumsum(self.p)
        return cdf / cdf[-1]

    def __call__(self, rng: np.random.Generator, shape: tuple[int, int]) -> Patch:
        maker = self.makers[int(self.cdf.searchsorted(rng.random(), side="right"))]
        return maker(rng, shape)


def place_until(
    canvas: Canvas,
    rng: np.random.Generator,
    maker: ShapeMaker,
    count: int | None = None,
    cover: float | None = None,
) -> int:
    """Place shapes from `maker` until `count` are placed or the cover reaches `cover`
    (at most _MAX_TRIES tries); a Maker's or a Mix's tries run in one numba call."""
    if isinstance(maker, Maker | Mix):
        makers = maker.makers if isinstance(maker, Mix) else (maker,)
        cdf = maker.cdf if isinstance(maker, Mix) else np.zeros(0)
        placed, canvas._filled = place(
            canvas.grid, canvas.forbid, canvas._filled, canvas._disc, rng,
            np.array([m.kind for m in makers], dtype=np.int64),
            np.array([m.params for m in makers], dtype=np.float64), cdf,
            -1 if count is None else count, -1.0 if cover is None else cover, _MAX_TRIES)
        return placed
    placed = 0
    for _ in range(_MAX_TRIES):
        if count is not None and placed >= count:
            break
        if cover is not None and canvas.cover >= cover:
            break
        if canvas.try_place(maker(rng, canvas.grid.shape)):
            placed += 1
    return placed


def blobs(size: tuple[float, float]) -> Maker:
    """Ellipses of long axis in `size` (a), aspect 0.6-1, in any orientation."""
    return Maker(BLOB, (size[0], size[1], 0.0, 0.0))


def blocks(size: tuple[int, int]) -> Maker:
    """Axis-aligned rectangles of sides in `size` (cells)."""
    return Maker(BLOCK, (size[0], size[1], 0.0, 0.0))


def moons(radius: tuple[float, float]) -> Maker:
    """Crescents of radius in `radius` (a), in any orientation."""
    return Maker(MOON, (radius[0], radius[1], 0.0, 0.0))


def reentrants(size: tuple[int, int], thick: tuple[int, int]) -> Maker:
    """U-shaped rectangles of sides in `size` and wall thickness in `thick` (cells), open to
    one of the four sides."""
    return Maker(REENTRANT, (size[0], size[1], thick[0], thick[1]))


def wedges(arm: tuple[float, float], opening: tuple[float, float]) -> Maker:
    """V/L-shaped wedges of arms in `arm` (a), opening in `opening` (degrees) and bars
    2-3.2 a thick."""
    return Maker(WEDGE, (arm[0], arm[1], opening[0], opening[1]))


def aim(cover: tuple[float, float]) -> float:
    """The cover to fill up to: 40% into the range, so one more shape rarely overshoots."""
    return cover[0] + 0.4 * (cover[1] - cover[0])


def finish(
    grid: np.ndarray, name: str, cover: tuple[float, float], periodic: bool = False
) -> ObstacleMap | None:
    """The map of `grid` with its sealed pockets filled, or None if its cover is out of range."""
    grid = fill_pockets(grid, periodic)
    if not cover[0] <= grid.mean() <= cover[1]:
        return None
    return ObstacleMap(grid, periodic=periodic, name=name)


def retry(build: Callable[[np.random.Generator], ObstacleMap | None], seed: int) -> ObstacleMap:
    """Run a randomised build until it meets its cover range; deterministic in `seed`."""
    rng = np.random.default_rng(seed)
    for _ in range(50):
        m = build(rng)
        if m is not None:
            return m
    raise RuntimeError(f"map generator failed to meet its cover range (seed {seed})")
