"""`colloidnav render`: a trained agent's greedy episodes on one map, written as a GIF or MP4.

Each episode runs to its end first (on `ColloidNavEnv` with the checkpoint's proxy planner),
then is drawn frame by frame (`common.sim.render`) in one window that all episodes share, so
the picture keeps its scale. Episode i draws its task from seed + i: one episode of a longer
run is reproduced by its own seed.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from colloidnav.common.cliutil import UsageError
from colloidnav.common.config import EnvConfig
from colloidnav.common.params import PRESETS
from colloidnav.common.sim.tasks import DEFAULT_DISTANCE_RANGE

FORMATS = (".gif", ".mp4")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", required=True, metavar="RUN",
                        help="run folder, checkpoint folder or checkpoint file (ckpt-*.pt)")
    parser.add_argument("--map", default="FreeSpace",
                        help="map name (e.g. Moon, TrainTraps) or map file (.txt, .npy, .png)")
    parser.add_argument("--episodes", type=int, default=1, metavar="K",
                        help="episodes, one after another")
    parser.add_argument("--seed", type=int, default=0, metavar="S",
                        help="the k-th episode (from 0) draws its task and noise from S + k")
    parser.add_argument("--distance", type=float, nargs=2, default=list(DEFAULT_DISTANCE_RANGE),
                        metavar=("MIN", "MAX"), help="start-target distance range (a)")
    parser.add_argument("--max-steps", type=int, default=EnvConfig().max_episode_steps,
                        metavar="N",
                        help="control steps before an episode is cut off")
    parser.add_argument("--physics", default=None, choices=sorted(PRESETS),
                        help="physics preset (default: the run's, else 'default')")
    parser.add_argument("--out", required=True, metavar="FILE",
                        help="output file: FILE.gif or FILE.mp4 (replaced)")
    parser.add_argument("--fps", type=float, default=10.0, metavar="F",
                        help="frames per second (a GIF's frames last whole 1/100 s)")
    parser.add_argument("--every", type=int, default=1, metavar="N",
                        help="draw every Nth step (and each episode's last): fewer frames")
    parser.add_argument("--hold", type=float, default=0.0, metavar="SECONDS",
                        help="seconds to hold each episode's last frame")
    parser.add_argument("--size", type=int, default=512, metavar="PX",
                        help="pixels along the long side of the map's picture")


@dataclass
class Episode:
    """One played episode: poses (T + 1, 3) and proxy points (T + 1, 2) before and after
    each of the T actions (T,)."""

    poses: np.ndarray
    proxies: np.ndarray
    actions: np.ndarray
    goal: np.ndarray
    arrived: bool

    @property
    def steps(self) -> int:
        return len(self.actions)

    def points(self) -> np.ndarray:
        """Every point a frame of this episode shows."""
        return np.concatenate([self.poses[:, :2], self.proxies, self.goal[None]])


def play(env: Any, policy: Any, seed: int) -> Episode:
    """Run one greedy episode of `policy` (a `QNetworkPolicy`) on `env` (a `ColloidNavEnv`)."""
    obs, info = env.reset(seed=seed)
    poses = [np.r_[info["position"], info["orientation"]]]
    proxies, actions = [info["proxy"]], []
    done = False
    while not done:
        batch = {"image": obs["image"][None], "goal_offset": obs["goal_offset"][None]}
        action = int(policy(batch, poses[-1][None], info["goal"][None])[0])
        obs, _, terminated, truncated, info = env.step(action)
        actions.append(action)
        poses.append(np.r_[info["position"], info["orientation"]])
        proxies.append(info["proxy"])
        done = terminated or truncated
    return Episode(np.array(poses), np.array(proxies), np.array(actions, dtype=np.int64),
                   np.asarray(info["goal"], dtype=np.float64), bool(info["is_success"]))


def frame_steps(steps: int, every: int) -> list[int]:
    """The steps drawn of an episode of `steps` actions: 0, every, 2 every, ... and the last."""
    drawn = list(range(0, steps + 1, every))
    return drawn if drawn[-1] == steps else [*drawn, steps]


def even(frame: np.ndarray) -> np.ndarray:
    """`frame` padded with white to even height and width (H.264 in yuv420p needs them)."""
    rows, cols = frame.shape[:2]
    return np.pad(frame, ((0, rows % 2), (0, cols % 2), (0, 0)), constant_values=255)


class FrameWriter:
    """RGB frames to a GIF (pillow) or an MP4 (ffmpeg, H.264), one at a time."""

    def __init__(self, path: Path, fps: float) -> None:
        import imageio.v2 as iio2
        import imageio.v3 as iio

        self.path, self.fps, self.frames = path, fps, 0
        self.shape = (0, 0)
        self.gif = path.suffix.lower() == ".gif"
        self._durations: list[int] = []
        if self.gif:
            self._writer: Any = iio.imopen(path, "w", plugin="pillow")
        else:
            self._writer = iio2.get_writer(path, format="FFMPEG", fps=fps, codec="libx264",
                                           pixelformat="yuv420p", macro_block_size=1,
                                           ffmpeg_log_level="error")

    def add(self, frame: np.ndarray, hold_s: float = 0.0) -> None:
        """Append `frame`, shown for one frame's time plus `hold_s` seconds (a GIF holds it
        as one longer frame, an MP4 repeats it)."""
        frame = even(frame)
        self.shape = frame.shape[:2]
        if self.gif:
            # a GIF counts time in hundredths of a second
            self._durations.append(10 * max(1, round(100 * (1 / self.fps + hold_s))))
            # the plugin saves at close with the last write's arguments: all durations so far
            self._writer.write(frame, duration=list(self._durations), loop=0)
            self.frames += 1
            return
        copies = 1 + round(hold_s * self.fps)
        for _ in range(copies):
            self._writer.append_data(frame)
        self.frames += copies

    def close(self) -> None:
        self._writer.close()

    def __enter__(self) -> FrameWriter:
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()


def _check(args: argparse.Namespace) -> Path:
    out = Path(args.out)
    if out.suffix.lower() not in FORMATS:
        raise UsageError(f"--out must end in .gif or .mp4, got {out.name!r}")
    for flag, least in (("episodes", 1), ("every", 1), ("max_steps", 1), ("size", 16)):
        if getattr(args, flag) < least:
            raise UsageError(f"--{flag.replace('_', '-')} must be at least {least}")
    if args.fps <= 0 or args.hold < 0:
        raise UsageError("--fps must be positive and --hold not negative")
    if not 0 < args.distance[0] <= args.distance[1]:
        raise UsageError(f"--distance needs 0 < MIN <= MAX, got {args.distance}")
    return out


def run(args: argparse.Namespace) -> int:
    out = _check(args)
    import torch

    from colloidnav.common.agent.policy import (
        find_checkpoint,
        load_checkpoint_payload,
        load_policy,
    )
    from colloidnav.common.sim.envs import ColloidNavEnv, resolve_map
    from colloidnav.common.sim.render import episode_windows, render_frame

    torch.set_num_threads(1)
    try:
        path = find_checkpoint(args.checkpoint)
        config = load_checkpoint_payload(path).get("config") or {}
        policy = load_policy(path)
    except ValueError as e:  # not a checkpoint; torch's reasons run to many lines
        raise UsageError(str(e).splitlines()[0]) from None
    physics = args.physics or (config.get("env") or {}).get("physics") or "default"
    try:
        obstacle_map = resolve_map(args.map)
    except KeyError as e:  # an unknown map name
        raise UsageError(e.args[0]) from None
    env = ColloidNavEnv(obstacle_map, physics=physics, max_episode_steps=args.max_steps,
                        distance_range=tuple(args.distance), sensor_width=policy.sensor_width,
                        proxy=policy.proxy)
    tc = env.params.control_interval
    episodes = []
    for i in range(args.episodes):
        ep = play(env, policy, args.seed + i)
        episodes.append(ep)
        outcome = "arrived" if ep.arrived else "did not arrive"
        print(f"episode {i + 1}/{args.episodes} (seed {args.seed + i}): {outcome}, "
              f"{ep.steps} steps, t = {ep.steps * tc:.1f} tau", flush=True)
    windows = episode_windows(obstacle_map, [ep.points() for ep in episodes], args.size,
                              policy.sensor_width)
    out.parent.mkdir(parents=True, exist_ok=True)
    with FrameWriter(out, args.fps) as writer:
        for i, (ep, window) in enumerate(zip(episodes, windows, strict=True)):
            drawn = frame_steps(ep.steps, args.every)
            for k in drawn:
                state = ("ON" if ep.actions[k] else "OFF") if k < ep.steps else (
                    "arrived" if ep.arrived else "cut off")
                caption = (f"{obstacle_map.name}  episode {i + 1}/{args.episodes}  "
                           f"t = {k * tc:4.1f} tau  {state}")
                frame = render_frame(obstacle_map, ep.poses[k], ep.goal, ep.poses[:k, :2],
                                     ep.actions[:k], ep.proxies[k], policy.sensor_width,
                                     window, caption)
                writer.add(frame, args.hold if k == drawn[-1] else 0.0)
    rows, cols = writer.shape
    print(f"wrote {out}: {writer.frames} frames of {cols} x {rows} px at {args.fps:g} fps")
    return 0
