"""Watchable episodes: frames that show the particle where it is and turned as it is, the
env's rgb_array mode, and `colloidnav render` writing every frame to a GIF or an MP4."""

from __future__ import annotations

import re
from pathlib import Path

import gymnasium as gym
import imageio.v2 as iio2
import imageio.v3 as iio
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from colloidnav.common.agent.policy import QNetworkPolicy
from colloidnav.common.sim import render
from colloidnav.common.sim.envs import ColloidNavEnv
from colloidnav.common.sim.maps import ObstacleMap
from colloidnav.common.sim.render import Window, episode_window, episode_windows, render_frame

from conftest import cli, wall_map


def pixels_of(frame: np.ndarray, colour: tuple[int, ...]) -> np.ndarray:
    """(N, 2) continuous (col, row) centres of the pixels that are exactly `colour`."""
    rows, cols = np.nonzero((frame == np.array(colour, dtype=np.uint8)).all(axis=-1))
    return np.c_[cols + 0.5, rows + 0.5]


def colour_at(frame: np.ndarray, window: Window, xy: tuple[float, float]) -> np.ndarray:
    col, row = window.to_pixels(np.array(xy)).astype(int)
    return frame[row, col].astype(int)


def test_the_particle_is_drawn_where_its_pose_says() -> None:
    m = wall_map((40, 60), (slice(5, 35), 45))  # 60 a wide, 40 a high, a wall at x = 45
    env = ColloidNavEnv(m, render_mode="rgb_array")
    window = episode_window(m, np.zeros((0, 2)))  # a bounded map: the whole map
    assert (window.x0, window.y0, window.width) == (0.0, 0.0, 60.0)
    assert 40.0 <= window.height < 40.0 + 2 / window.scale  # whole even pixels
    for start in ((12.0, 8.0, 0.3), (30.0, 31.0, -2.0)):
        env.reset(seed=0, options={"start": start, "goal": (52.0, 20.0)})
        frame = env.render()
        assert frame is not None and frame.dtype == np.uint8
        assert frame.shape == (*window.shape, 3)
        found = pixels_of(frame, render.PARTICLE)
        assert len(found) > 20  # a disc of radius 1 a, several pixels across
        centre = window.to_world(found.mean(axis=0))
        np.testing.assert_allclose(centre, start[:2], atol=0.75)
        # the wall: its cells' colour at x = 45.5, none at x = 40
        assert (colour_at(frame, window, (45.5, 20.0)) == render.OBSTACLE).all()
        assert (colour_at(frame, window, (40.0, 2.0)) == render.FREE).all()


@pytest.mark.parametrize("theta", [0.0, np.pi / 4, 2.0])
def test_the_heading_and_the_view_box_turn_with_theta(theta: float) -> None:
    free = ObstacleMap.free_space()
    x, y = 50.0, 50.0
    goal = (50.0, 20.0)
    window = episode_window(free, np.array([[x, y], goal]))
    frame = render_frame(free, (x, y, theta), goal, np.zeros((0, 2)), np.zeros(0), window=window)

    # a ring of radius 17 a: inside the view box towards its corners, outside towards its sides
    checked = 0
    for angle in np.linspace(0, 2 * np.pi, 72, endpoint=False):
        px, py = x + 17 * np.cos(angle), y + 17 * np.sin(angle)
        forward = (px - x) * np.cos(theta) + (py - y) * np.sin(theta)
        left = -(px - x) * np.sin(theta) + (py - y) * np.cos(theta)
        edge = max(abs(forward), abs(left))
        if abs(edge - 15.0) < 1.0:  # too near the box's outline
            continue
        tinted = not (colour_at(frame, window, (px, py)) == render.FREE).all()
        assert tinted == (edge < 15.0), (angle, px, py)
        checked += 1
    assert checked > 30
    ahead = (x + 1.7 * np.cos(theta), y + 1.7 * np.sin(theta))
    behind = (x - 1.7 * np.cos(theta), y - 1.7 * np.sin(theta))
    assert colour_at(frame, window, ahead).sum() < 350  # the heading line, dark
    assert colour_at(frame, window, behind).sum() > 500  # the view box's light tint


def test_the_trail_takes_each_actions_colour() -> None:
    env = ColloidNavEnv("FreeSpace", render_mode="rgb_array")
    env.reset(seed=3, options={"start": (50.0, 50.0, 0.0), "goal": (90.0, 50.0)})
    first = env.render()
    assert len(pixels_of(first, render.ON)) == len(pixels_of(first, render.OFF)) == 0
    for action in [0] * 8 + [1] * 8:
        env.step(action)
    frame = env.render()
    assert len(pixels_of(frame, render.ON)) > 20 and len(pixels_of(frame, render.OFF)) > 5
    env.reset(seed=3)
    assert len(pixels_of(env.render(), render.ON)) == 0  # a new episode, a new trail


def test_episode_windows_share_one_size_and_hold_their_points() -> None:
    free = ObstacleMap.free_space()
    near = np.array([[10.0, 10.0], [20.0, 15.0]])
    far = np.array([[60.0, 0.0], [120.0, 40.0], [90.0, 70.0]])
    windows = episode_windows(free, [near, far], long_side=300)
    assert windows[0].shape == windows[1].shape and max(windows[0].shape) == 300
    assert all(s % 2 == 0 for s in windows[0].shape)
    for w, points in zip(windows, (near, far), strict=True):
        assert render.contains(w, points, margin=15.0 * np.sqrt(2))


def test_render_mode_none_draws_nothing_and_an_unknown_mode_is_refused() -> None:
    env = ColloidNavEnv("Moon")
    env.reset(seed=0)
    env.step(1)
    assert env.render() is None
    with pytest.raises(ValueError, match="rgb_array"):
        ColloidNavEnv("Moon", render_mode="human")
    assert ColloidNavEnv.metadata["render_fps"] > 0
    # Gymnasium's own render checks, which make the env anew through its registration
    check_env(gym.make("ColloidNav/Moon-v0", render_mode="rgb_array").unwrapped)


@pytest.fixture
def untrained_run(tmp_path: Path) -> Path:
    """A run folder holding one untrained goal-overlay checkpoint."""
    from colloidnav.services.bench.imitation import save_policy

    run = tmp_path / "run"
    save_policy(QNetworkPolicy.untrained("goal-overlay", seed=0, proxy="seen"),
                run / "checkpoints" / "ckpt-00000001.pt", 1)
    return run


def render_command(*args: str, capsys: pytest.CaptureFixture[str]) -> tuple[list[int], str]:
    """`colloidnav render ARGS...` in this process: each episode's steps, and the output."""
    from colloidnav.services import render_cmd
    from colloidnav.services.cli import build_parser

    assert render_cmd.run(build_parser("render").parse_args(["render", *args])) == 0
    out = capsys.readouterr().out
    return [int(s) for s in re.findall(r"(\d+) steps", out)], out


def test_render_writes_every_frame_to_a_gif_and_an_mp4(
    untrained_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    common = ["--checkpoint", str(untrained_run), "--map", "Moon", "--episodes", "2",
              "--max-steps", "20", "--size", "128"]
    gif = tmp_path / "out" / "episodes.gif"
    steps, out = render_command(*common, "--out", str(gif), capsys=capsys)
    assert len(steps) == 2 and all(0 < s <= 20 for s in steps)
    expected = sum(s + 1 for s in steps)
    assert f"wrote {gif}: {expected} frames" in out
    frames = iio.imread(gif, index=None)
    assert frames.shape[0] == expected
    assert frames.shape[2] == 128 and frames.shape[1] > 128  # the map and a caption strip

    mp4 = tmp_path / "episodes.mp4"
    steps, out = render_command(*common, "--out", str(mp4), "--every", "3", capsys=capsys)
    expected = sum(len(range(0, s + 1, 3)) + (s % 3 != 0) for s in steps)
    assert f"wrote {mp4}: {expected} frames" in out
    with iio2.get_reader(mp4, format="FFMPEG") as reader:
        shapes = [frame.shape for frame in reader]
    assert len(shapes) == expected and shapes[0][1] == 128


def test_a_wrong_output_suffix_is_one_line_and_exit_2(tmp_path: Path) -> None:
    done = cli("render", "--checkpoint", str(tmp_path), "--out", str(tmp_path / "x.avi"))
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and ".gif" in lines[0] and "x.avi" in lines[0], done.stderr
    assert not (tmp_path / "x.avi").exists()
