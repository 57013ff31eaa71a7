"""Gymnasium environments: one particle (`ColloidNavEnv`) and a native batch of N.

Both observe and step through `common.sim.rollout`, the path evaluation and the report take
as well. The vector env steps all N particles in one kernel call per map, not N Python envs;
it is what actors use.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from colloidnav.common.config import ActorConfig, EnvConfig
from colloidnav.common.params import SENSOR_WIDTH, PhysicsParams, physics_preset
from colloidnav.common.sim.mapgen import MAP_FAMILIES, get_map
from colloidnav.common.sim.maps import ObstacleMap, load_map
from colloidnav.common.sim.proxy import DEFAULT_PROXY, make_proxy
from colloidnav.common.sim.render import Window, contains, episode_window, render_frame
from colloidnav.common.sim.reward import compute_reward, reached
from colloidnav.common.sim.rollout import advance, observe
from colloidnav.common.sim.tasks import DEFAULT_DISTANCE_RANGE, FreshMaps, sample_tasks

__all__ = ["ColloidNavEnv", "ColloidNavVectorEnv", "compute_reward", "render_frame"]

RENDER_MODES = ("rgb_array",)
_ENV, _ACTOR = EnvConfig(), ActorConfig()  # the defaults of the settings the envs take


def resolve_map(
    obstacle_map: ObstacleMap | str | None = None, map_path: str | None = None
) -> ObstacleMap:
    if map_path is not None:
        return load_map(map_path)
    if obstacle_map is None:
        return get_map("FreeSpace")
    if isinstance(obstacle_map, str):
        return get_map(obstacle_map)
    return obstacle_map


def resolve_physics(physics: PhysicsParams | str) -> PhysicsParams:
    return physics_preset(physics) if isinstance(physics, str) else physics


def observation_space(sensor_width: int, channel_first: bool) -> spaces.Dict:
    """The space of `common.sim.rollout.observe`'s observations: a 0/1 obstacle image and
    the body-frame goal offset."""
    shape = (1, sensor_width, sensor_width) if channel_first else (sensor_width, sensor_width)
    lim = float(sensor_width)
    return spaces.Dict(
        {
            "image": spaces.Box(0, 1, shape=shape, dtype=np.uint8),
            "goal_offset": spaces.Box(-lim, lim, shape=(2,), dtype=np.float32),
        }
    )


RESET_OPTIONS = ("start", "goal")
"""The options `ColloidNavEnv.reset` takes."""
VECTOR_RESET_OPTIONS = ("map_index", "start", "goal")
"""The options `ColloidNavVectorEnv.reset` takes."""


def checked_options(options: dict[str, Any] | None, known: tuple[str, ...]) -> dict[str, Any]:
    """`options` (None: none), or ValueError naming an unknown one and the known ones (an
    ignored option would give the episode a task the caller did not ask for)."""
    options = options or {}
    unknown = sorted(set(options) - set(known))
    if unknown:
        raise ValueError(f"unknown reset option {unknown[0]!r}; the options are: "
                         f"{', '.join(known)}")
    return options


class ColloidNavEnv(gym.Env):
    """One colloidal robot: actions 0 = OFF, 1 = ON; reward 1 on reaching the goal.

    `reset(options=...)` takes "start" (x, y, theta) and "goal" (x, y) to set the task.
    `proxy` is the proxy target's planner (`common.sim.proxy`): "seen" (default: the
    shortest way through what the particle has seen this episode) or "straight" (the
    paper's); `info["proxy"]` is the world point the observation's goal offset points to.
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 10}

    def __init__(
        self,
        obstacle_map: ObstacleMap | str | None = None,
        *,
        map_path: str | None = None,
        physics: PhysicsParams | str = "default",
        max_episode_steps: int = _ENV.max_episode_steps,
        distance_range: tuple[float, float] = DEFAULT_DISTANCE_RANGE,
        sensor_width: int = SENSOR_WIDTH,
        channel_first: bool = False,
        render_mode: str | None = None,
        proxy: str = DEFAULT_PROXY,
    ) -> None:
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"unknown render_mode {render_mode!r}; allowed: None, "
                             + ", ".join(repr(m) for m in RENDER_MODES))
        self.map = resolve_map(obstacle_map, map_path)
        self.planner = make_proxy(proxy, 1)
        self.proxy = self.planner.mode
        self.params = resolve_physics(physics)
        self.max_episode_steps = int(max_episode_steps)
        self.distance_range = (float(distance_range[0]), float(distance_range[1]))
        self.sensor_width = int(sensor_width)
        self.channel_first = channel_first
        self.render_mode = render_mode
        self.observation_space = observation_space(self.sensor_width, channel_first)
        self.action_space = spaces.Discrete(2)
        self._pose = np.zeros((1, 3))
        self._goal = np.zeros((1, 2))
        self._proxy = np.zeros((1, 2))
        self._steps = 0
        # with render_mode "rgb_array": the positions actions were taken from, and the actions
        self._trail_xy: list[np.ndarray] = []
        self._trail_actions: list[int] = []
        self._window: Window | None = None

    def _observation(self) -> dict[str, np.ndarray]:
        obs = observe(self.map, self._pose, self._goal, self.sensor_width, self.planner)
        self._proxy = obs["proxy"]
        image = obs["image"][0]
        if self.channel_first:
            image = image[None]
        return {"image": image, "goal_offset": obs["goal_offset"][0]}

    def _info(self, collided: bool = False) -> dict[str, Any]:
        position = self._pose[0, :2].copy()
        goal = self._goal[0].copy()
        return {
            "position": position,
            "orientation": float(self._pose[0, 2]),
            "goal": goal,
            "proxy": self._proxy[0].copy(),
            "collided": bool(collided),
            "distance": float(np.hypot(*(goal - position))),
            "is_success": bool(reached(position, goal)),
        }

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        options = checked_options(options, RESET_OPTIONS)
        starts, goals = sample_tasks(self.map, 1, self.np_random, self.distance_range)
        start, goal = starts[0], goals[0]
        if "start" in options:
            start = np.asarray(options["start"], dtype=np.float64).reshape(3)
            if self.map.blocked(start[None, :2])[0]:
                raise ValueError(f"start {tuple(start[:2])} is inside an obstacle or off the map")
        if "goal" in options:
            goal = np.asarray(options["goal"], dtype=np.float64).reshape(2)
        self._pose[0] = start
        self._goal[0] = goal
        self._steps = 0
        self._trail_xy, self._trail_actions, self._window = [], [], None
        self.planner.reset(np.zeros(1, dtype=np.int64), self._pose, self._goal)
        return self._observation(), self._info()

    def step(self, action: int) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]:
        if not self.action_space.contains(action):
            raise ValueError(f"action must be 0 (OFF) or 1 (ON), got {action!r}")
        actions = np.array([int(action)], dtype=np.int64)
        if self.render_mode is not None:
            self._trail_xy.append(self._pose[0, :2].copy())
            self._trail_actions.append(int(action))
        self._pose, collided = advance(self.map, self._pose, actions, self.params,
                                       self.np_random)
        self._steps += 1
        obs = self._observation()
        info = self._info(bool(collided[0]))
        terminated = info["is_success"]
        truncated = not terminated and self._steps >= self.max_episode_steps
        return obs, float(terminated), terminated, truncated, info

    # The reward for relabelling is the module-level `compute_reward` (common.sim.reward), not a
    # method: a `compute_reward` method makes Stable-Baselines3 treat the env as a GoalEnv.

    def render(self) -> np.ndarray | None:
        """With render_mode "rgb_array", an RGB frame (H, W, 3) of the particle, its view box,
        its trail since reset coloured by action, the target and the proxy point
        (`common.sim.render`); None otherwise. A bounded map is shown whole; elsewhere the
        window follows the episode and is refitted only when the particle leaves it."""
        if self.render_mode != "rgb_array":
            return None
        trail_xy = np.array(self._trail_xy).reshape(-1, 2)
        points = np.concatenate([trail_xy, self._pose[:, :2], self._goal, self._proxy])
        fixed = not (self.map.unbounded or self.map.periodic)  # the whole map, always
        room = self.sensor_width / math.sqrt(2)  # the view box's half-diagonal
        if self._window is None or not (fixed or contains(self._window, points, room)):
            self._window = episode_window(self.map, points, view_width=self.sensor_width)
        return render_frame(self.map, self._pose[0], self._goal[0], trail_xy,
                            np.array(self._trail_actions, dtype=np.int64), self._proxy[0],
                            self.sensor_width, self._window)


class ColloidNavVectorEnv(VectorEnv):
    """N particles stepped in one kernel call per map, with same-step autoreset.

    Each episode draws its map from `maps` with `map_weights` (the actor's mix of free space
    and training maps). When an episode ends, the returned observation is already the new
    episode's; the final one is in `info["final_obs"]` (mask `info["_final_obs"]`).
    `info["position"]`, `["orientation"]` and `["goal"]` always describe the state reached
    by this step (before any reset); `self.pose` and `self.goal` are the current (post-reset)
    state. `reset(options=...)` takes "map_index", "start" and "goal" for every particle.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self,
        num_envs: int,
        maps: Sequence[ObstacleMap | str] | ObstacleMap | str = "FreeSpace",
        *,
        obstacle_map: ObstacleMap | str | None = None,
        map_weights: Sequence[float] | None = None,
        physics: PhysicsParams | str = "default",
        max_episode_steps: int = _ENV.max_episode_steps,
        distance_range: tuple[float, float] = DEFAULT_DISTANCE_RANGE,
        sensor_width: int = SENSOR_WIDTH,
        channel_first: bool = False,
        fresh_map_slots: int = _ACTOR.fresh_map_slots,
        episodes_per_map: int = _ACTOR.episodes_per_map,
        proxy: str = DEFAULT_PROXY,
    ) -> None:
        if obstacle_map is not None:  # the keyword gymnasium.make_vec passes from the registry
            maps = obstacle_map
        if isinstance(maps, ObstacleMap | str):
            maps = [maps]
        weights = np.ones(len(maps)) if map_weights is None else np.asarray(map_weights)
        if weights.shape != (len(maps),) or (weights < 0).any() or weights.sum() <= 0:
            raise ValueError("map_weights must be non-negative, one per map, not all zero")
        self.map_weights = weights / weights.sum()
        self._rng = np.random.default_rng()
        # A family name (common.sim.mapgen.MAP_FAMILIES) stands for fresh maps: `fresh_map_slots`
        # of them in `self.maps` at a time, each replaced after `episodes_per_map` episodes.
        self.maps: list[ObstacleMap] = []
        self._choices: list[FreshMaps | int] = []  # per entry of `maps`: a family or an index
        for m in maps:
            if isinstance(m, str) and m in MAP_FAMILIES:
                self._choices.append(FreshMaps(self.maps, MAP_FAMILIES[m], fresh_map_slots,
                                               episodes_per_map))
            else:
                self._choices.append(len(self.maps))
                self.maps.append(resolve_map(m))
        self.num_envs = int(num_envs)
        self.params = resolve_physics(physics)
        self.max_episode_steps = int(max_episode_steps)
        self.distance_range = (float(distance_range[0]), float(distance_range[1]))
        self.sensor_width = int(sensor_width)
        self.channel_first = channel_first
        self.single_observation_space = observation_space(self.sensor_width, channel_first)
        self.single_action_space = spaces.Discrete(2)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        n = self.num_envs
        self.pose = np.zeros((n, 3))
        self.goal = np.zeros((n, 2))
        self.planner = make_proxy(proxy, n)
        self.proxy = self.planner.mode
        self.proxy_point = np.zeros((n, 2))
        self.map_index = np.zeros(n, dtype=np.int64)
        self.steps = np.zeros(n, dtype=np.int64)
        self.episode_ids = np.zeros(n, dtype=np.int64)
        self._episodes_started = 0

    def _new_episodes(self, idx: np.ndarray, options: dict[str, Any] | None = None) -> None:
        options = checked_options(options, VECTOR_RESET_OPTIONS)
        if "map_index" in options:
            self.map_index[idx] = np.broadcast_to(options["map_index"], idx.shape)
        else:
            picks = self._rng.choice(len(self._choices), idx.size, p=self.map_weights)
            for k, choice in enumerate(self._choices):
                sel = idx[picks == k]
                if sel.size:
                    self.map_index[sel] = (choice if isinstance(choice, int)
                                           else choice.draw(sel, self._rng, self.map_index))
        for m in np.unique(self.map_index[idx]):
            sel = idx[self.map_index[idx] == m]
            starts, goals = sample_tasks(
                self.maps[m], sel.size, self._rng, self.distance_range
            )
            self.pose[sel] = starts
            self.goal[sel] = goals
        if "start" in options:
            self.pose[idx] = np.broadcast_to(np.asarray(options["start"], float), (idx.size, 3))
        if "goal" in options:
            self.goal[idx] = np.broadcast_to(np.asarray(options["goal"], float), (idx.size, 2))
        self.steps[idx] = 0
        self.planner.reset(idx, self.pose[idx], self.goal[idx])
        self.episode_ids[idx] = self._episodes_started + np.arange(idx.size)
        self._episodes_started += idx.size

    def _observe(self, idx: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Observations of particles `idx` (default: all) in their current state."""
        idx = np.arange(self.num_envs) if idx is None else idx
        pose, goal, map_index = self.pose[idx], self.goal[idx], self.map_index[idx]
        w = self.sensor_width
        image = np.empty((idx.size, w, w), dtype=np.uint8)
        offset = np.empty((idx.size, 2), dtype=np.float32)
        for m in np.unique(map_index):
            sel = np.flatnonzero(map_index == m)
            obs = observe(self.maps[m], pose[sel], goal[sel], w, self.planner, idx[sel])
            image[sel], offset[sel] = obs["image"], obs["goal_offset"]
            self.proxy_point[idx[sel]] = obs["proxy"]
        if self.channel_first:
            image = image[:, None]
        return {"image": image, "goal_offset": offset}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
            for choice in self._choices:
                if isinstance(choice, FreshMaps):
                    choice.restart()
        self._new_episodes(np.arange(self.num_envs), options)
        return self._observe(), {"episode_id": self.episode_ids.copy()}

    def step(
        self, actions: np.ndarray
    ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        actions = np.asarray(actions, dtype=np.int64).reshape(self.num_envs)
        if ((actions != 0) & (actions != 1)).any():
            raise ValueError("actions must be 0 (OFF) or 1 (ON)")
        collided = np.zeros(self.num_envs, dtype=bool)
        pose = self.pose.copy()
        for m in np.unique(self.map_index):
            sel = np.flatnonzero(self.map_index == m)
            pose[sel], collided[sel] = advance(
                self.maps[m], pose[sel], actions[sel], self.params, self._rng
            )
        self.pose = pose
        self.steps += 1
        position = self.pose[:, :2].copy()
        terminated = reached(position, self.goal)
        truncated = ~terminated & (self.steps >= self.max_episode_steps)
        done = terminated | truncated
        info: dict[str, Any] = {
            "position": position,
            "orientation": self.pose[:, 2].copy(),
            "goal": self.goal.copy(),
            "collided": collided,
            "distance": np.hypot(*(self.goal - position).T),
            "episode_id": self.episode_ids.copy(),
            "episode_step": self.steps.copy(),
            "map_index": self.map_index.copy(),
        }
        obs = self._observe()
        info["proxy"] = self.proxy_point.copy()
        if done.any():
            # Render once: the reached states are the final observations; only the particles
            # that start a new episode need a fresh one.
            info["final_obs"] = {k: v.copy() for k, v in obs.items()}
            info["_final_obs"] = done
            ended = np.flatnonzero(done)
            self._new_episodes(ended)
            for k, v in self._observe(ended).items():
                obs[k][ended] = v
        return obs, terminated.astype(np.float32), terminated, truncated, info

    def set_distance_range(self, distance_range: tuple[float, float]) -> None:
        """Change the start-goal distance of the next episodes (curriculum)."""
        self.distance_range = (float(distance_range[0]), float(distance_range[1]))

    def compute_reward(
        self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: object = None
    ) -> np.ndarray:
        return compute_reward(achieved_goal, desired_goal, info)


def make_custom_env(map_path: str | None = None, **kwargs: Any) -> ColloidNavEnv:
    """Entry point of `ColloidNav/Custom-v0`: a map file is required."""
    if map_path is None:
        raise ValueError("ColloidNav/Custom-v0 needs map_path= (a .txt, .npy or .png map file)")
    return ColloidNavEnv(map_path=map_path, **kwargs)


def make_custom_vector_env(
    num_envs: int, map_path: str | None = None, **kwargs: Any
) -> ColloidNavVectorEnv:
    if map_path is None:
        raise ValueError("ColloidNav/Custom-v0 needs map_path= (a .txt, .npy or .png map file)")
    return ColloidNavVectorEnv(num_envs, load_map(map_path), **kwargs)
