"""Seeded, parameterised obstacle-map generators and the registry of named maps.

Each generator builds its map from the shapes of `common.sim.shapes`: shapes are placed at
least `gap` cells apart until the obstacle cover reaches its range, and sealed pockets are
filled. The same seed always gives the same map.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import lru_cache
from pathlib import Path

import numpy as np

from colloidnav.common.sim.maps import ObstacleMap, load_map
from colloidnav.common.sim.shapes import (
    Canvas,
    Mix,
    ShapeMaker,
    aim,
    blobs,
    blocks,
    ellipse,
    finish,
    moons,
    place_until,
    rectangle,
    reentrants,
    retry,
    wall_band,
    wedges,
)

# ---------------------------------------------------------------- generators


def training_map(
    seed: int,
    cols: int = 76,
    rows: int = 69,
    cover: tuple[float, float] = (0.15, 0.20),
    n_bands: int = 2,
    n_blobs: int = 6,
    n_blocks: int = 3,
    gap: int = 4,
    name: str = "Train",
) -> ObstacleMap:
    """Fig. 1(b)-like training map: wall bands with teeth and hooks from the edges, ~6
    blob/ellipse obstacles of 8-10 a and a few 6-12 a blocks, topped up to the cover range."""

    def build(rng: np.random.Generator) -> ObstacleMap | None:
        canvas = Canvas(np.zeros((rows, cols), dtype=bool), gap=gap, edge_gap=3)
        for _ in range(n_bands):
            band = wall_band(rng, (rows, cols), int(rng.integers(2, 4)), rng.uniform(0.4, 0.6))
            if (band & canvas.forbid & ~canvas.grid).sum() > 0.5 * band.sum():
                continue  # overlaps the previous band too much; fewer bands this time
            canvas.add(band)
        place_until(canvas, rng, blobs((8, 10)), count=n_blobs)
        place_until(canvas, rng, blocks((6, 12)), count=n_blocks)
        mixed = [blobs((8, 10)), blocks((6, 12))]
        place_until(canvas, rng, lambda r, s: mixed[int(r.integers(2))](r, s), cover=aim(cover))
        return finish(canvas.grid, name, cover)

    return retry(build, seed)


def trap_training_map(
    seed: int,
    cols: int = 76,
    rows: int = 69,
    cover: tuple[float, float] = (0.12, 0.20),
    n_wedges: int = 7,
    gap: int = 4,
    name: str = "TrainTraps",
) -> ObstacleMap:
    """A training map of concave traps the particle must back out of: V- and L-shaped wedges
    (arms 10-20 a, 70-140 degrees open) in random orientations, among a few blobs. Not the
    test maps' U-shaped rectangles or moons, so those stay unseen shapes."""

    def build(rng: np.random.Generator) -> ObstacleMap | None:
        canvas = Canvas(np.zeros((rows, cols), dtype=bool), gap=gap, edge_gap=3)
        place_until(canvas, rng, wedges((10, 20), (70, 140)), count=n_wedges)
        place_until(canvas, rng, blobs((6, 10)), count=3)
        place_until(canvas, rng, wedges((8, 16), (70, 140)), cover=aim(cover))
        return finish(canvas.grid, name, cover)

    return retry(build, seed)


def rectangles_map(
    seed: int,
    size: int = 80,
    cover: tuple[float, float] = (0.15, 0.28),
    lattice: int = 3,
    gap: int = 4,
    name: str = "Rectangles",
) -> ObstacleMap:
    """Regular rectangles blocking straight paths on a jittered lattice, plus blocks that
    stick out of the walls to form obstacle-wall traps."""

    def build(rng: np.random.Generator) -> ObstacleMap | None:
        shape = (size, size)
        canvas = Canvas(np.zeros(shape, dtype=bool), gap=gap, edge_gap=0)
        for edge in range(4):  # one block out of each wall
            depth, width = int(rng.integers(10, 18)), int(rng.integers(3, 6))
            at = int(rng.integers(size // 4, 3 * size // 4))
            x0, y0, w, h = [
                (at, 0, width, depth),
                (at, size - depth, width, depth),
                (0, at, depth, width),
                (size - depth, at, depth, width),
            ][edge]
            canvas.try_place(rectangle(shape, x0, y0, w, h))
        pitch = size / lattice
        for i in range(lattice):
            for j in range(lattice):
                w, h = int(rng.integers(6, 13)), int(rng.integers(10, 19))
                if rng.random() < 0.5:
                    w, h = h, w
                cx = (i + 0.5) * pitch + rng.uniform(-3, 3)
                cy = (j + 0.5) * pitch + rng.uniform(-3, 3)
                canvas.try_place(rectangle(shape, int(cx - w / 2), int(cy - h / 2), w, h))
        place_until(canvas, rng, blocks((6, 12)), cover=aim(cover))
        return finish(canvas.grid, name, cover)

    return retry(build, seed)


def reentrant_map(
    seed: int,
    size: int = 80,
    cover: tuple[float, float] = (0.12, 0.25),
    n_shapes: int = 8,
    gap: int = 4,
    name: str = "Reentrant",
) -> ObstacleMap:
    """U/C-shaped reentrant rectangles in all orientations, and bays built against the walls
    (two arms out of a wall with a lip), which form dead ends."""

    def build(rng: np.random.Generator) -> ObstacleMap | None:
        shape = (size, size)
        canvas = Canvas(np.zeros(shape, dtype=bool), gap=gap, edge_gap=0)
        for edge in rng.permutation(4)[:2]:  # two wall bays
            depth, mouth, t = int(rng.integers(10, 16)), int(rng.integers(8, 13)), 2
            at = int(rng.integers(size // 5, 4 * size // 5 - mouth))
            # built against the low-y wall, then rotated onto `edge`
            bay = np.zeros(shape, dtype=bool)
            bay |= rectangle(shape, at, 0, t, depth)
            bay |= rectangle(shape, at + mouth + t, 0, t, depth)
            bay |= rectangle(shape, at, depth - t, mouth // 2 + t, t)  # lip, half the mouth
            canvas.try_place(np.rot90(bay, int(edge)))
        place_until(canvas, rng, reentrants((12, 20), (2, 3)), count=n_shapes)
        place_until(canvas, rng, reentrants((10, 16), (2, 3)), cover=aim(cover))
        return finish(canvas.grid, name, cover)

    return retry(build, seed)


def moon_map(
    seed: int,
    size: int = 80,
    cover: tuple[float, float] = (0.12, 0.25),
    radius: tuple[float, float] = (6.0, 11.0),
    gap: int = 4,
    name: str = "Moon",
) -> ObstacleMap:
    """Moon/crescent obstacles in random orientations: concave traps in the obstacles."""

    def build(rng: np.random.Generator) -> ObstacleMap | None:
        canvas = Canvas(np.zeros((size, size), dtype=bool), gap=gap, edge_gap=2)
        place_until(canvas, rng, moons(radius), cover=aim(cover))
        return finish(canvas.grid, name, cover)

    return retry(build, seed)


def trap_family_map(
    seed: int,
    kind: str,
    size: tuple[float, float],
    side: int = 80,
    cover: tuple[float, float] = (0.10, 0.25),
    gap: int = 4,
) -> ObstacleMap:
    """One trap family at one size: U-shaped rectangles ('u', sides in `size` a) or moons
    ('moon', diameters in `size` a), free-standing, to about 16% cover. For measuring how
    success depends on how big a trap is next to the 30 a view."""
    if kind == "u":
        maker = reentrants((int(size[0]), int(size[1])), (2, 3))
    elif kind == "moon":
        maker = moons((size[0] / 2, size[1] / 2))
    else:
        raise ValueError(f"kind must be 'u' or 'moon', got {kind!r}")
    name = f"{'U' if kind == 'u' else 'Moon'}{size[0]:g}-{size[1]:g}"

    def build(rng: np.random.Generator) -> ObstacleMap | None:
        canvas = Canvas(np.zeros((side, side), dtype=bool), gap=gap, edge_gap=2)
        place_until(canvas, rng, maker, cover=0.16)
        return finish(canvas.grid, name, cover)

    return retry(build, seed)


PROCEDURAL_COVER = (0.10, 0.25)
"""Obstacle cover range of the procedural training family."""


def procedural_map(
    seed: int,
    size: int = 80,
    cover: tuple[float, float] = PROCEDURAL_COVER,
    shape_size: tuple[float, float] = (8.0, 24.0),
    gap: int = 4,
    name: str = "Procedural",
) -> ObstacleMap:
    """A fresh training map for every few episodes: notched walls from the edges, and a
    random mix of blocks, U-shapes, wedges, crescents and blobs of `shape_size` a, up to a
    cover drawn in `cover`. None of the named test maps' generators is used."""
    lo, hi = shape_size
    makers = (
        blocks((int(lo), int(hi))),
        reentrants((int(lo), int(hi)), (2, 3)),
        wedges((lo, hi), (60, 140)),
        moons((lo / 2, hi / 2)),
        blobs((lo, hi)),
    )

    def build(rng: np.random.Generator) -> ObstacleMap | None:
        shape = (size, size)
        canvas = Canvas(np.zeros(shape, dtype=bool), gap=gap, edge_gap=2)
        for _ in range(int(rng.integers(0, 3))):
            canvas.add(wall_band(rng, shape, int(rng.integers(2, 4)), rng.uniform(0.3, 0.6)))
        mix = rng.dirichlet(np.ones(len(makers)))
        aim = rng.uniform(cover[0], cover[0] + 0.8 * (cover[1] - cover[0]))
        place_until(canvas, rng, Mix(makers, mix), cover=aim)
        return finish(canvas.grid, name, cover)

    return retry(build, seed)


MAP_FAMILIES: dict[str, Callable[[int], ObstacleMap]] = {"Procedural": procedural_map}
"""Training-map families: a fresh map is drawn from one every few episodes (actor.maps)."""


def large_test_map(
    seed: int,
    size: int = 256,
    cover: tuple[float, float] = (0.15, 0.25),
    gap: int = 4,
    name: str = "LargeTest",
) -> ObstacleMap:
    """Fig. 3(a)-like large map with mixed shapes: wall bands, blobs, blocks, U-shapes, moons."""
    makers: list[ShapeMaker] = [
        blobs((8, 20)),
        blocks((6, 20)),
        reentrants((12, 24), (2, 3)),
        moons((6, 14)),
    ]

    def build(rng: np.random.Generator) -> ObstacleMap | None:
        shape = (size, size)
        canvas = Canvas(np.zeros(shape, dtype=bool), gap=gap, edge_gap=3)
        for _ in range(4):
            canvas.add(wall_band(rng, shape, int(rng.integers(2, 4)), rng.uniform(0.15, 0.3)))
        place_until(
            canvas, rng, lambda r, s: makers[int(r.integers(len(makers)))](r, s), cover=aim(cover)
        )
        return finish(canvas.grid, name, cover)

    return retry(build, seed)


def periodic_lattice_map(
    seed: int,
    dense: bool,
    unit: int = 20,
    tiles: int = 4,
    jitter: float = 1.5,
    name: str | None = None,
) -> ObstacleMap:
    """A periodic square lattice (unit cell `unit` a, tiles x tiles unit cells per period).

    Sparse: one disc of radius ~3.3 per unit cell (~8% cover). Dense: a checkerboard of discs
    (radius ~6.5) and square blocks (side ~10), ~29% cover; channels of >= 5 a stay open
    along both axes and around every obstacle, so there are no full walls.
    """
    cover = (0.25, 0.35) if dense else (0.05, 0.10)
    label = name or ("PeriodicDense" if dense else "PeriodicSparse")

    def build(rng: np.random.Generator) -> ObstacleMap | None:
        n = unit * tiles
        shape = (n, n)
        grid = np.zeros(shape, dtype=bool)
        for i in range(tiles):
            for j in range(tiles):
                cx = (i + 0.5) * unit + rng.uniform(-jitter, jitter)
                cy = (j + 0.5) * unit + rng.uniform(-jitter, jitter)
                if dense and (i + j) % 2:
                    side = int(rng.integers(9, 12))
                    grid |= rectangle(shape, round(cx - side / 2), round(cy - side / 2), side, side)
                else:
                    r = rng.uniform(6.0, 7.0) if dense else rng.uniform(3.0, 3.6)
                    grid |= ellipse(shape, cx, cy, r, r)
        return finish(grid, label, cover, periodic=True)

    return retry(build, seed)


# ---------------------------------------------------------------- registry

_GENERATORS: dict[str, tuple[Callable[[int], ObstacleMap], int]] = {
    "TrainA": (lambda s: training_map(s, name="TrainA"), 11),
    "TrainB": (lambda s: training_map(s, name="TrainB"), 12),
    "TrainTraps": (lambda s: trap_training_map(s), 13),
    "Rectangles": (lambda s: rectangles_map(s), 21),
    "Reentrant": (lambda s: reentrant_map(s), 22),
    "Moon": (lambda s: moon_map(s), 23),
    "LargeTest": (lambda s: large_test_map(s), 31),
    "PeriodicSparse": (lambda s: periodic_lattice_map(s, dense=False), 41),
    "PeriodicDense": (lambda s: periodic_lattice_map(s, dense=True), 42),
}

MAP_NAMES: tuple[str, ...] = ("FreeSpace", *_GENERATORS)
TRAINING_MAPS: tuple[str, ...] = ("TrainA", "TrainB", "TrainTraps")
TEST_MAPS: tuple[str, ...] = ("Rectangles", "Reentrant", "Moon", "LargeTest")
PERIODIC_MAPS: tuple[str, ...] = ("PeriodicSparse", "PeriodicDense")

COVER_RANGES: dict[str, tuple[float, float]] = {
    "FreeSpace": (0.0, 0.0),
    "TrainA": (0.15, 0.20),
    "TrainB": (0.15, 0.20),
    "TrainTraps": (0.12, 0.20),
    "Rectangles": (0.15, 0.28),
    "Reentrant": (0.12, 0.25),
    "Moon": (0.12, 0.25),
    "LargeTest": (0.15, 0.25),
    "PeriodicSparse": (0.05, 0.10),
    "PeriodicDense": (0.25, 0.35),
}
"""The obstacle cover each named map's generator guarantees."""


def check_training_maps(names: list[str]) -> None:
    """Raise ValueError if a training-map list names a held-out test map (or a file that
    holds one): the agent is scored on those, so it never trains on them."""
    held_out = {n.lower() for n in TEST_MAPS}
    for name in names:
        stem = Path(name).stem.lower()
        if name.lower() in held_out or stem in held_out:
            raise ValueError(f"{name!r} is a held-out test map ({', '.join(TEST_MAPS)}); "
                             "training maps are named maps such as TrainA or a family "
                             f"({', '.join(MAP_FAMILIES)})")


@lru_cache(maxsize=32)
def _cached(name: str, seed: int) -> ObstacleMap:
    build, _ = _GENERATORS[name]
    return build(seed)


def get_map(name: str, seed: int | None = None) -> ObstacleMap:
    """A named map (see MAP_NAMES); `seed` None uses the name's fixed default seed.

    A name that is a path to an existing map file (.txt, .npy, .png) loads that file.
    Each call returns its own copy of the grid.
    """
    if name == "FreeSpace":
        return ObstacleMap.free_space()
    if name not in _GENERATORS:
        if Path(name).is_file():
            return load_map(name)
        raise KeyError(f"unknown map {name!r}; known maps: {', '.join(MAP_NAMES)}")
    m = _cached(name, _GENERATORS[name][1] if seed is None else int(seed))
    return ObstacleMap(m.grid.copy(), cell=m.cell, periodic=m.periodic, name=m.name)
