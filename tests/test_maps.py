"""ObstacleMap lookups and sampling, file formats, and the named map generators."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from colloidnav.common.sim.mapgen import (
    COVER_RANGES,
    MAP_NAMES,
    PERIODIC_MAPS,
    get_map,
    trap_family_map,
)
from colloidnav.common.sim.maps import (
    FREE_SPACE_BOX,
    MapFormatError,
    ObstacleMap,
    fill_pockets,
    free_components,
    load_map,
    save_map,
)
from colloidnav.common.sim.shapes import wedge

# Row 0 (y in [0, 1)) has an obstacle at col 0 only; row 2 at col 3 only: asymmetric in both.
ASYM = np.array(
    [
        [1, 0, 0, 0],
        [0, 0, 0, 0],
        [0, 0, 0, 1],
    ],
    dtype=bool,
)


# ---------------------------------------------------------------- blocked


def test_blocked_cell_edges_follow_the_half_open_convention() -> None:
    m = ObstacleMap(ASYM)
    pts = np.array(
        [
            [0.0, 0.0],  # corner of the obstacle cell (0, 0): inside
            [0.999, 0.999],  # still cell (0, 0)
            [1.0, 0.5],  # x = 1 belongs to col 1: free
            [0.5, 1.0],  # y = 1 belongs to row 1: free
            [3.5, 2.5],  # cell (row 2, col 3)
            [3.5, 0.5],  # cell (row 0, col 3): free
        ]
    )
    assert m.blocked(pts).tolist() == [True, True, False, False, True, False]


def test_blocked_off_a_bounded_map_and_wraps_on_a_periodic_one() -> None:
    off = np.array([[-0.01, 1.5], [4.0, 1.5], [1.5, -0.5], [1.5, 3.0], [1e9, 1.5]])
    assert ObstacleMap(ASYM).blocked(off).all()
    periodic = ObstacleMap(ASYM, periodic=True)
    # one period (4, 3) away from (0.5, 0.5) and (3.5, 2.5), both obstacle cells
    wrapped = np.array([[4.5, 3.5], [-0.5, -0.5], [-3.5, -2.5], [1.5, 4.5]])
    assert periodic.blocked(wrapped).tolist() == [True, True, True, False]


def test_blocked_respects_cell_size_and_shapes() -> None:
    m = ObstacleMap(ASYM, cell=2.0)
    assert m.width == 8.0 and m.height == 6.0
    assert m.blocked(np.array([[1.9, 1.9], [2.0, 1.0], [7.0, 5.0]])).tolist() == [True, False, True]
    assert m.blocked(np.array([0.5, 0.5])).shape == ()
    assert m.blocked(np.zeros((3, 5, 2))).shape == (3, 5)


def test_free_space_is_never_blocked() -> None:
    fs = ObstacleMap.free_space()
    assert fs.unbounded and not fs.periodic and fs.grid.shape == (1, 1) and not fs.grid.any()
    pts = np.array([[-1e6, 3.0], [0.0, 0.0], [1e7, -1e7]])
    assert not fs.blocked(pts).any()
    assert "FreeSpace" in repr(fs)


def test_repr_names_shape_and_cover() -> None:
    text = repr(ObstacleMap(ASYM, name="asym"))
    assert "asym" in text and "(3, 4)" in text and "16.7%" in text


def test_constructor_rejects_bad_grids() -> None:
    with pytest.raises(ValueError, match="2-D"):
        ObstacleMap(np.zeros(5, dtype=bool))
    with pytest.raises(ValueError, match="non-empty"):
        ObstacleMap(np.zeros((0, 3), dtype=bool))
    with pytest.raises(ValueError, match="0/1"):
        ObstacleMap(np.array([[0, 2]]))


# ---------------------------------------------------------------- sample_free


def _min_obstacle_distance(m: ObstacleMap, pts: np.ndarray) -> np.ndarray:
    """Brute force: distance from each point to the nearest obstacle cell or map edge."""
    rc = np.argwhere(m.grid)
    x0, y0 = rc[:, 1][None, :] * m.cell, rc[:, 0][None, :] * m.cell
    px, py = pts[:, :1], pts[:, 1:]
    gx = np.maximum(np.maximum(x0 - px, px - x0 - m.cell), 0)
    gy = np.maximum(np.maximum(y0 - py, py - y0 - m.cell), 0)
    to_cells = np.hypot(gx, gy).min(axis=1)
    to_edges = np.minimum.reduce([pts[:, 0], pts[:, 1], m.width - pts[:, 0], m.height - pts[:, 1]])
    return np.minimum(to_cells, to_edges)


def test_sample_free_keeps_the_margin_and_is_seeded() -> None:
    grid = np.zeros((30, 40), dtype=bool)
    grid[10:20, 10:15] = True
    grid[5, 20:35] = True
    m = ObstacleMap(grid)
    pts = m.sample_free(np.random.default_rng(3), 500, margin=1.5)
    assert pts.shape == (500, 2)
    assert not m.blocked(pts).any()
    assert _min_obstacle_distance(m, pts).min() >= 1.5
    again = m.sample_free(np.random.default_rng(3), 500, margin=1.5)
    np.testing.assert_array_equal(pts, again)
    other = m.sample_free(np.random.default_rng(4), 500, margin=1.5)
    assert not np.array_equal(pts, other)


def test_sample_free_on_named_map_and_free_space() -> None:
    m = get_map("TrainA")
    pts = m.sample_free(np.random.default_rng(0), 300)
    assert not m.blocked(pts).any() and _min_obstacle_distance(m, pts).min() >= 1.0
    fs = ObstacleMap.free_space().sample_free(np.random.default_rng(0), 1000)
    assert fs.min() >= 0 and fs.max() < FREE_SPACE_BOX and fs.std() > 20


def test_sample_free_errors_clearly_without_free_space() -> None:
    with pytest.raises(ValueError, match="no free cells"):
        ObstacleMap(np.ones((4, 4), dtype=bool)).sample_free(np.random.default_rng(0), 1)
    narrow = np.ones((5, 5), dtype=bool)
    narrow[2, :] = False  # a 1-cell corridor cannot keep a margin of 2
    with pytest.raises(ValueError, match="margin"):
        ObstacleMap(narrow).sample_free(np.random.default_rng(0), 1, margin=2.0)


# ---------------------------------------------------------------- file formats


@pytest.mark.parametrize("ext", [".txt", ".npy", ".png", ".map"])
def test_save_load_round_trip(tmp_path: Path, ext: str) -> None:
    grid = np.random.default_rng(1).random((13, 17)) < 0.3
    path = tmp_path / f"field{ext}"
    save_map(ObstacleMap(grid), path)
    loaded = load_map(path)
    np.testing.assert_array_equal(loaded.grid, grid)
    assert loaded.name == "field"


def test_text_first_line_is_row_zero_with_or_without_spaces(tmp_path: Path) -> None:
    packed = tmp_path / "packed.txt"
    packed.write_text("1000\n0000\n0001\n")
    spaced = tmp_path / "spaced.txt"
    spaced.write_text("\n1 0 0 0   \n\n0 0 0 0\n0\t0 0 1\n\n")
    for path in (packed, spaced):
        m = load_map(path)
        np.testing.assert_array_equal(m.grid, ASYM)
        assert m.blocked(np.array([[0.5, 0.5], [3.5, 2.5], [3.5, 0.5]])).tolist() == [
            True,
            True,
            False,
        ]


def test_npy_accepts_bool_and_int_with_row_zero_first(tmp_path: Path) -> None:
    for dtype in (bool, np.int64, np.uint8):
        path = tmp_path / f"g_{np.dtype(dtype).name}.npy"
        np.save(path, ASYM.astype(dtype))
        np.testing.assert_array_equal(load_map(path).grid, ASYM)


def test_png_dark_is_obstacle_and_top_image_row_is_row_zero(tmp_path: Path) -> None:
    from matplotlib import image as mpimg

    path = tmp_path / "drawn.png"
    rgb = np.ones((3, 4, 3))
    rgb[0, 0] = 0.0  # top-left pixel black
    rgb[2, 3] = (0.2, 0.1, 0.3)  # dark purple
    rgb[1, 1] = (0.9, 0.8, 0.9)  # light: free
    mpimg.imsave(path, rgb)
    np.testing.assert_array_equal(load_map(path).grid, ASYM)


def test_saved_png_is_black_obstacles_on_white(tmp_path: Path) -> None:
    from matplotlib import image as mpimg

    path = tmp_path / "out.png"
    save_map(ObstacleMap(ASYM), path)
    img = mpimg.imread(path)
    assert img.shape[:2] == ASYM.shape
    assert img[0, 0, :3].max() == 0.0 and img[0, 1, :3].min() == 1.0


@pytest.mark.parametrize(
    ("name", "content", "message"),
    [
        ("ragged.txt", "0101\n011\n", "ragged rows: line 2 has 3 cells"),
        ("letters.txt", "0101\n01x1\n", "line 2: characters other than 0/1: 'x'"),
        ("twos.txt", "0120\n", "characters other than 0/1: '2'"),
        ("empty.txt", "\n  \n", "empty map file"),
    ],
)
def test_malformed_text_files_raise_clear_errors(
    tmp_path: Path, name: str, content: str, message: str
) -> None:
    path = tmp_path / name
    path.write_text(content)
    with pytest.raises(MapFormatError, match=message) as info:
        load_map(path)
    assert name in str(info.value)


def test_malformed_binary_files_raise_clear_errors(tmp_path: Path) -> None:
    cube = tmp_path / "cube.npy"
    np.save(cube, np.zeros((2, 2, 2)))
    with pytest.raises(MapFormatError, match=r"cube\.npy.*ndim=3"):
        load_map(cube)
    values = tmp_path / "values.npy"
    np.save(values, np.array([[0, 3]]))
    with pytest.raises(MapFormatError, match=r"values\.npy.*0/1"):
        load_map(values)
    broken = tmp_path / "broken.png"
    broken.write_bytes(b"\x89PNG not really an image")
    with pytest.raises(MapFormatError, match=r"broken\.png.*unreadable image"):
        load_map(broken)
    binary = tmp_path / "binary.txt"
    binary.write_bytes(b"\xff\xfe\x00\x01")
    with pytest.raises(MapFormatError, match=r"binary\.txt"):
        load_map(binary)
    with pytest.raises(FileNotFoundError):
        load_map(tmp_path / "missing.txt")


# ---------------------------------------------------------------- connectivity


def test_fill_pockets_seals_enclosed_free_cells() -> None:
    grid = np.zeros((9, 9), dtype=bool)
    grid[2:7, 2:7] = True
    grid[4, 4] = False  # a sealed pocket
    filled = fill_pockets(grid)
    assert filled[4, 4] and filled.sum() == grid.sum() + 1
    assert free_components(filled)[1] == 1


def test_periodic_components_join_across_edges() -> None:
    grid = np.zeros((6, 6), dtype=bool)
    grid[:, 3] = True  # splits the bounded grid in two; the wrap joins the halves
    assert free_components(grid)[1] == 2
    assert free_components(grid, periodic=True)[1] == 1
    np.testing.assert_array_equal(fill_pockets(grid, periodic=True), grid)


# ---------------------------------------------------------------- named maps


@pytest.mark.parametrize("name", [n for n in MAP_NAMES if n != "FreeSpace"])
def test_named_map_cover_connectivity_and_determinism(name: str) -> None:
    m = get_map(name)
    lo, hi = COVER_RANGES[name]
    assert lo <= m.cover <= hi, f"{name} cover {m.cover:.3f} outside [{lo}, {hi}]"
    assert m.name == name and m.periodic == (name in PERIODIC_MAPS) and not m.unbounded
    assert free_components(m.grid, m.periodic)[1] == 1
    np.testing.assert_array_equal(get_map(name).grid, m.grid)
    rows, cols = m.grid.shape
    side = 250 if name == "LargeTest" else 60
    assert rows >= side and cols >= side and max(rows, cols) <= (256 if side == 250 else 100)


def test_seed_changes_the_map_and_copies_are_independent() -> None:
    a = get_map("Moon")
    assert not np.array_equal(a.grid, get_map("Moon", seed=5).grid)
    a.grid[:] = True
    assert not get_map("Moon").grid.all()


def test_free_space_and_unknown_names() -> None:
    assert get_map("FreeSpace").unbounded
    with pytest.raises(KeyError, match="TrainA"):
        get_map("NoSuchMap")


def test_get_map_loads_a_file_path(tmp_path: Path) -> None:
    path = tmp_path / "mine.txt"
    save_map(ObstacleMap(ASYM), path)
    np.testing.assert_array_equal(get_map(str(path)).grid, ASYM)


def test_periodic_dense_has_open_straight_channels_both_ways() -> None:
    grid = get_map("PeriodicDense").grid
    # no full walls: some row and some column are entirely free, so paths run both ways
    assert (~grid).all(axis=1).any() and (~grid).all(axis=0).any()


def test_wedge_is_two_arms_around_a_pocket_that_opens_the_given_way() -> None:
    shape = (60, 60)
    # pocket opens towards +x: arms run from the vertex (20, 30) back towards +x at +-45 deg
    mask = wedge(shape, 20.0, 30.0, (15.0, 15.0), 0.0, np.radians(90.0), 2.5)
    def at(x: float, y: float) -> bool:
        return bool(mask[int(y), int(x)])
    assert at(20, 30)  # the vertex
    assert at(20 + 7, 30 + 7) and at(20 + 7, 30 - 7)  # on both arms
    assert not at(20 + 8, 30)  # inside the pocket
    assert not at(20 - 5, 30)  # behind the vertex
    assert not at(20 + 14, 30 + 14)  # beyond the arms' length (15 a)


@pytest.mark.parametrize("kind", ["u", "moon"])
def test_trap_family_maps_scale_their_traps(kind: str) -> None:
    small = trap_family_map(3, kind, (8.0, 12.0))
    large = trap_family_map(3, kind, (20.0, 24.0))
    for m in (small, large):
        assert 0.10 <= m.cover <= 0.25 and free_components(m.grid, False)[1] == 1
    # more, smaller obstacles for the same cover
    from scipy import ndimage

    assert ndimage.label(small.grid)[1] > ndimage.label(large.grid)[1]
    with pytest.raises(ValueError, match="kind"):
        trap_family_map(3, "star", (8.0, 12.0))
