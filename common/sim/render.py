"""One RGB frame of a single-particle episode: obstacles, the particle's view box, its trail
coloured by action, the target and its proxy point, and the particle with its heading.

A `Window` fixes the world rectangle a frame shows and its scale (pixels per a); the same
window for every frame of an episode keeps the picture still. World y goes up: the image's
row 0 is the window's top edge (largest y).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from colloidnav.common.params import SENSOR_WIDTH, TARGET_RADIUS
from colloidnav.common.sim.maps import ObstacleMap

if TYPE_CHECKING:
    from PIL import Image, ImageFont

PARTICLE_RADIUS = 1.0
"""The particle's radius: the unit of length a."""
DEFAULT_LONG_SIDE = 512
"""Pixels along the long side of a window's picture."""
SUPERSAMPLE = 2
"""Shapes are drawn at this multiple of the frame's size and averaged down (anti-aliasing)."""

FREE = (248, 247, 242)
OBSTACLE = (62, 66, 76)
OFF_MAP = (205, 205, 210)
ON = (240, 128, 20)
OFF = (45, 115, 225)
PARTICLE = (214, 32, 64)
HEADING = (15, 15, 15)
VIEW_FILL = (255, 196, 0, 48)
VIEW_EDGE = (150, 115, 0, 220)
TARGET_FILL = (40, 170, 70, 150)
TARGET_EDGE = (20, 110, 40, 255)
PROXY = (180, 0, 170)
CAPTION_BACKGROUND = (255, 255, 255)
CAPTION_TEXT = (30, 30, 30)
Colour = tuple[int, ...] | None


@dataclass(frozen=True)
class Window:
    """The world rectangle [x0, x0 + width) x [y0, y0 + height) (in a) drawn at `scale`
    pixels per a; its picture is `shape` = (rows, cols) pixels (both even in the windows
    `episode_windows` makes)."""

    x0: float
    y0: float
    width: float
    height: float
    scale: float

    @property
    def shape(self) -> tuple[int, int]:
        return round(self.height * self.scale), round(self.width * self.scale)

    def to_pixels(self, xy: np.ndarray) -> np.ndarray:
        """(..., 2) world points -> (..., 2) continuous (col, row) image coordinates; pixel
        (c, r) covers [c, c + 1) x [r, r + 1)."""
        p = np.asarray(xy, dtype=np.float64)
        col = (p[..., 0] - self.x0) * self.scale
        row = (self.y0 + self.height - p[..., 1]) * self.scale
        return np.stack([col, row], axis=-1)

    def to_world(self, colrow: np.ndarray) -> np.ndarray:
        """The inverse of `to_pixels`."""
        c = np.asarray(colrow, dtype=np.float64)
        x = self.x0 + c[..., 0] / self.scale
        y = self.y0 + self.height - c[..., 1] / self.scale
        return np.stack([x, y], axis=-1)


def _fitted(x0: float, y0: float, width: float, height: float, long_side: int) -> Window:
    """A window from (x0, y0) at least width x height, scaled to `long_side` pixels, grown
    to whole even pixel counts."""
    scale = long_side / max(width, height)
    cols = 2 * math.ceil(width * scale / 2 - 1e-9)
    rows = 2 * math.ceil(height * scale / 2 - 1e-9)
    return Window(x0, y0, cols / scale, rows / scale, scale)


def episode_windows(
    obstacle_map: ObstacleMap,
    point_sets: Sequence[np.ndarray],
    long_side: int = DEFAULT_LONG_SIDE,
    view_width: float = SENSOR_WIDTH,
) -> list[Window]:
    """One window per episode, all of one size and scale, each showing all of its points
    (N, 2) (positions, target, proxy points) with room for the view box around them.

    A bounded map shows the whole map; so does a periodic one whose points all lie on its
    first tile. Otherwise (free space, or a periodic map's particle off the first tile) each
    window is centred on its episode's points.
    """
    if long_side < 16:
        raise ValueError(f"long_side must be at least 16 pixels, got {long_side}")
    sets = [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in point_sets]
    if not obstacle_map.unbounded:
        w, h = obstacle_map.width, obstacle_map.height
        on_tile = all(((p >= 0) & (p < (w, h))).all() for p in sets)
        if not obstacle_map.periodic or on_tile:
            return [_fitted(0.0, 0.0, w, h, long_side)] * len(sets)
    margin = view_width / math.sqrt(2) + 2 * PARTICLE_RADIUS
    lows = [p.min(axis=0) if len(p) else np.zeros(2) for p in sets]
    highs = [p.max(axis=0) if len(p) else np.zeros(2) for p in sets]
    size = np.max([hi - lo for lo, hi in zip(lows, highs, strict=True)], axis=0) + 2 * margin
    template = _fitted(0.0, 0.0, float(size[0]), float(size[1]), long_side)
    out = []
    for lo, hi in zip(lows, highs, strict=True):
        cx, cy = (lo + hi) / 2
        out.append(Window(float(cx - template.width / 2), float(cy - template.height / 2),
                          template.width, template.height, template.scale))
    return out


def episode_window(
    obstacle_map: ObstacleMap,
    points: np.ndarray,
    long_side: int = DEFAULT_LONG_SIDE,
    view_width: float = SENSOR_WIDTH,
) -> Window:
    """`episode_windows` of one episode's points (N, 2)."""
    return episode_windows(obstacle_map, [points], long_side, view_width)[0]


def contains(window: Window, points: np.ndarray, margin: float = 0.0) -> bool:
    """Whether every point (N, 2) lies inside the window, at least `margin` from its edges."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    lo = np.array([window.x0, window.y0]) + margin
    hi = np.array([window.x0 + window.width, window.y0 + window.height]) - margin
    return bool(((p >= lo) & (p <= hi)).all())


def obstacle_image(obstacle_map: ObstacleMap, window: Window, supersample: int = 1) -> np.ndarray:
    """The window's obstacles as RGB uint8 (rows, cols, 3) times `supersample` each way;
    off a bounded map is drawn as OFF_MAP, a periodic map repeats."""
    rows, cols = window.shape
    rows, cols = rows * supersample, cols * supersample
    if obstacle_map.unbounded:
        return np.broadcast_to(np.array(FREE, dtype=np.uint8), (rows, cols, 3)).copy()
    step = 1.0 / (window.scale * supersample)
    col = np.floor((window.x0 + (np.arange(cols) + 0.5) * step) / obstacle_map.cell)
    row = np.floor((window.y0 + window.height - (np.arange(rows) + 0.5) * step)
                   / obstacle_map.cell)
    col, row = col.astype(np.int64), row.astype(np.int64)
    grid = obstacle_map.grid.view(np.uint8)
    if obstacle_map.periodic:
        code = grid[(row % obstacle_map.rows)[:, None], (col % obstacle_map.cols)[None, :]]
    else:
        in_col = (col >= 0) & (col < obstacle_map.cols)
        in_row = (row >= 0) & (row < obstacle_map.rows)
        code = grid[np.where(in_row, row, 0)[:, None], np.where(in_col, col, 0)[None, :]]
        code = np.where(in_row[:, None] & in_col[None, :], code, np.uint8(2))
    return _PALETTE[code]


_PALETTE = np.array([FREE, OBSTACLE, OFF_MAP], dtype=np.uint8)


@lru_cache(maxsize=4)
def _background(key: tuple[object, ...], obstacle_map: ObstacleMap, window: Window,
                supersample: int) -> Image.Image:
    """`obstacle_image` as a PIL image, kept for the frames that follow (`key` is the map's
    content, so that a changed grid is drawn afresh)."""
    from PIL import Image

    return Image.fromarray(obstacle_image(obstacle_map, window, supersample))


def _map_key(obstacle_map: ObstacleMap) -> tuple[object, ...]:
    m = obstacle_map
    return (m.unbounded, m.periodic, m.cell, m.grid.shape, m.grid.tobytes())


def render_frame(
    obstacle_map: ObstacleMap,
    pose: np.ndarray,
    goal: np.ndarray,
    trail_xy: np.ndarray,
    trail_actions: np.ndarray,
    proxy: np.ndarray | None = None,
    view_width: float = SENSOR_WIDTH,
    window: Window | None = None,
    caption: str | None = None,
) -> np.ndarray:
    """An RGB uint8 frame (H, W, 3) of the particle at `pose` (x, y, theta) heading for
    `goal` (x, y).

    `trail_xy` (T, 2) are the positions from which actions `trail_actions` (T,) (1 ON, 0 OFF)
    were taken, in order; each is joined to the next (the last to `pose`) in its action's
    colour. `proxy` (x, y) is marked when given. `window` defaults to `episode_window` of
    these points. With a `caption`, a strip of text (and a legend of the trail's colours)
    sits above the window's picture, which then starts at row `caption_rows(window)`.
    """
    from PIL import ImageDraw

    pose = np.asarray(pose, dtype=np.float64).reshape(3)
    goal = np.asarray(goal, dtype=np.float64).reshape(2)
    trail_xy = np.asarray(trail_xy, dtype=np.float64).reshape(-1, 2)
    trail_actions = np.asarray(trail_actions).reshape(-1)
    if len(trail_actions) != len(trail_xy):
        raise ValueError(f"{len(trail_xy)} trail positions but {len(trail_actions)} actions")
    if window is None:
        shown = [trail_xy, pose[None, :2], goal[None]]
        if proxy is not None:
            shown.append(np.reshape(proxy, (1, 2)))
        window = episode_window(obstacle_map, np.concatenate(shown), view_width=view_width)
    ss = SUPERSAMPLE
    px_per_a = window.scale * ss

    def pixels(xy: np.ndarray) -> list[tuple[float, float]]:
        # PIL centres pixel i on coordinate i
        colrow = window.to_pixels(np.reshape(xy, (-1, 2))) * ss - 0.5
        return [(float(c), float(r)) for c, r in colrow]

    def disc(centre: np.ndarray, radius_px: float, fill: Colour, outline: Colour,
             width: int) -> None:
        (c, r), = pixels(centre)
        draw.ellipse((c - radius_px, r - radius_px, c + radius_px, r + radius_px), fill=fill,
                     outline=outline, width=width)

    image = _background(_map_key(obstacle_map), obstacle_map, window, ss).copy()
    draw = ImageDraw.Draw(image, "RGBA")
    # the body-frame view box, rotated with the heading
    x, y, theta = pose
    half = view_width / 2
    cos, sin = math.cos(theta), math.sin(theta)
    corners = [(x + f * cos - s * sin, y + f * sin + s * cos)
               for f, s in ((half, half), (-half, half), (-half, -half), (half, -half))]
    draw.polygon(pixels(np.array(corners)), fill=VIEW_FILL, outline=VIEW_EDGE, width=ss)
    # the trail: runs of one action as one line each
    path = np.concatenate([trail_xy, pose[None, :2]])
    line_px = max(1.5 * ss, 0.3 * px_per_a)
    start = 0
    for k in range(1, len(trail_actions) + 1):
        if k == len(trail_actions) or trail_actions[k] != trail_actions[start]:
            colour = ON if trail_actions[start] == 1 else OFF
            draw.line(pixels(path[start : k + 1]), fill=colour, width=round(line_px),
                      joint="curve")
            start = k
    disc(goal, TARGET_RADIUS * px_per_a, fill=TARGET_FILL, outline=TARGET_EDGE, width=ss)
    if proxy is not None:
        disc(np.asarray(proxy), max(3.0 * ss, 0.6 * px_per_a), fill=None, outline=PROXY,
             width=ss * 2)
    radius = max(3.0 * ss, PARTICLE_RADIUS * px_per_a)
    disc(pose[:2], radius, fill=PARTICLE, outline=HEADING, width=max(1, ss // 2))
    tip = pose[:2] + 2.2 * max(1.0, radius / px_per_a) * np.array([cos, sin])
    draw.line(pixels(np.array([pose[:2], tip])), fill=HEADING, width=round(line_px))
    frame = np.asarray(image.reduce(ss))
    return frame if caption is None else np.concatenate([caption_strip(window, caption), frame])


def _font_size(window: Window) -> int:
    return max(10, round(max(window.shape) / 34))


def caption_rows(window: Window) -> int:
    """Rows of the caption strip above a captioned frame of this window (even)."""
    return 2 * round(_font_size(window) * 0.9)


@lru_cache(maxsize=16)
def _font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    from PIL import ImageFont

    return ImageFont.load_default(size=size)  # Pillow's own font: no font files needed


def caption_strip(window: Window, text: str) -> np.ndarray:
    """The strip (caption_rows, cols, 3): `text` on the left (smaller where it is too long
    for the frame) and, where there is room, a legend of the trail's colours on the right."""
    from PIL import Image, ImageDraw

    rows, cols = caption_rows(window), window.shape[1]
    size = _font_size(window)
    while size > 7 and _font(size).getlength(text) > cols - size:
        size -= 1
    font = _font(size)
    strip = Image.new("RGB", (cols, rows), CAPTION_BACKGROUND)
    draw = ImageDraw.Draw(strip)

    def write(x: float, label: str) -> None:
        top, bottom = draw.textbbox((0, 0), label, font=font)[1::2]
        draw.text((x, (rows - top - bottom) / 2), label, fill=CAPTION_TEXT, font=font)

    write(size / 2, text)
    text_end = size / 2 + draw.textlength(text, font=font)
    right = cols - size / 2
    legend = [(label, colour, draw.textlength(label, font=font))
              for label, colour in (("OFF", OFF), ("ON", ON))]
    if right - sum(length + size * 1.9 for *_, length in legend) < text_end + size:
        return np.asarray(strip)  # no room for the legend
    for label, colour, length in legend:
        right -= length
        write(right, label)
        right -= size * 0.3
        draw.line((right - size * 1.2, rows / 2, right, rows / 2), fill=colour,
                  width=max(2, size // 5))
        right -= size * 1.9
    return np.asarray(strip)
