"""Reference policies and a batched rollout helper, usable wherever a trained agent is.

A policy maps what N particles see, plus their world pose and goal, to int actions (N,) in
{0 = OFF, 1 = ON}. Learned agents (DRL) see only the observation; reference policies may use
the pose and goal (the rule needs the true goal offset, the MDP needs the cell it is in).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np

from colloidnav.common.config import EnvConfig
from colloidnav.common.params import SENSOR_WIDTH, PhysicsParams
from colloidnav.common.sim import rollout
from colloidnav.common.sim.physics import GridMap
from colloidnav.common.sim.proxy import ProxyPlanner, make_proxy
from colloidnav.common.sim.reward import reached
from colloidnav.common.sim.sensing import body_frame_goal_offset


class Policy(Protocol):
    """What evaluation, figures and benchmarks call.

    observation: that of `common.sim.rollout.observe` ("goal_offset" float32 (N, 2), the
    body-frame (forward, left) proxy goal, and "image" uint8 (N, W, W) only when
    `needs_image` is true); pose: float64 (N, 3) world (x, y, theta); goal: float64 (N, 2)
    world goal. Returns int actions (N,).
    """

    needs_image: bool

    def __call__(
        self, observation: dict[str, np.ndarray], pose: np.ndarray, goal: np.ndarray
    ) -> np.ndarray: ...


@runtime_checkable
class EpisodicPolicy(Policy, Protocol):
    """A policy with memory of each episode (the explorer, a network that reads the obstacle
    memory): `run_episodes` calls `start(n)` before the first step of n episodes and
    `focus(rows)` before each call, naming the episodes its particles belong to."""

    def start(self, n: int) -> None: ...

    def focus(self, rows: np.ndarray) -> None: ...


class RandomPolicy:
    """ON or OFF with probability 1/2 each, independently per particle and step."""

    needs_image = False

    def __init__(self, seed: int | None = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def __call__(
        self, observation: dict[str, np.ndarray], pose: np.ndarray, goal: np.ndarray
    ) -> np.ndarray:
        return self.rng.integers(0, 2, size=len(pose), dtype=np.int64)


class AlwaysOnPolicy:
    """Propulsion always ON: a persistent random walk that ignores the goal."""

    needs_image = False

    def __call__(
        self, observation: dict[str, np.ndarray], pose: np.ndarray, goal: np.ndarray
    ) -> np.ndarray:
        return np.ones(len(pose), dtype=np.int64)


class RulePolicy:
    """The paper's fitted free-space rule, Eq. (3).

    ON if d_n >= d_c, or if d_n < d_c and |alpha_n| <= alpha_c; OFF otherwise. d_n is the
    projection of the particle-to-goal vector on the heading (its forward component) and
    alpha_n the angle between them. Defaults d_c = 0.4 vmax tau = 8 a, alpha_c = 30 degrees.

    The offset is the TRUE one, from pose and goal, not the proxy goal clipped to the sensor
    radius that a learned agent sees: with the true offset a far goal turns the particle ON
    for |alpha_n| up to nearly 90 degrees. Pass `proxy_radius` (e.g. SENSOR_WIDTH) to apply
    the rule to the clipped proxy instead (then d_n >= d_c means |alpha_n| <= acos(d_c / R)).
    """

    needs_image = False

    def __init__(
        self,
        d_c: float = 0.4 * PhysicsParams().vmax,
        alpha_c: float = math.radians(30.0),
        proxy_radius: float | None = None,
    ) -> None:
        self.d_c = float(d_c)
        self.alpha_c = float(alpha_c)
        self.proxy_radius = proxy_radius

    def __call__(
        self, observation: dict[str, np.ndarray], pose: np.ndarray, goal: np.ndarray
    ) -> np.ndarray:
        pose = np.asarray(pose, dtype=np.float64)
        goal = np.asarray(goal, dtype=np.float64)
        radius = math.inf if self.proxy_radius is None else self.proxy_radius
        offset = body_frame_goal_offset(
            pose[:, 0], pose[:, 1], pose[:, 2], goal[:, 0], goal[:, 1], radius
        ).astype(np.float64)
        d_n = offset[:, 0]
        alpha_n = np.arctan2(offset[:, 1], offset[:, 0])
        on = (d_n >= self.d_c) | (np.abs(alpha_n) <= self.alpha_c)
        return on.astype(np.int64)


# Registry: name -> factory(**kw) -> Policy. Other parts add theirs ("drl") with
# `register_policy`; "mdp" is imported lazily so that this module stays light.
POLICIES: dict[str, Callable[..., Policy]] = {}


def register_policy(name: str, factory: Callable[..., Policy]) -> None:
    POLICIES[name] = factory


def make_policy(name: str, **kw: Any) -> Policy:
    """Build a registered policy: "random", "always-on", "rule", "mdp" (path=FILE), ..."""
    try:
        factory = POLICIES[name]
    except KeyError:
        raise ValueError(f"unknown policy {name!r}; choose one of {sorted(POLICIES)}") from None
    return factory(**kw)


def _mdp_policy(path: str) -> Policy:
    from colloidnav.common.baselines.mdp import MDPPolicy

    return MDPPolicy.load(path)


register_policy("random", RandomPolicy)
register_policy("always-on", AlwaysOnPolicy)
register_policy("rule", RulePolicy)
register_policy("mdp", _mdp_policy)


def proxy_mode(policy: Policy) -> str:
    """The proxy planner a policy acts on (`common.sim.proxy`): its `proxy` attribute, else
    "straight" (reference policies read the pose and goal themselves)."""
    return str(getattr(policy, "proxy", "straight"))


def observe(
    policy: Policy, obstacle_map: GridMap, pose: np.ndarray, goal: np.ndarray,
    planner: ProxyPlanner | None = None, rows: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """The observation `common.sim.rollout.observe` gives `policy`: images (of the policy's
    `sensor_width`, default SENSOR_WIDTH) only if the policy needs them; the proxy of
    `planner` (particles `rows` of its batch) where one is given."""
    width = getattr(policy, "sensor_width", SENSOR_WIDTH) if policy.needs_image else None
    return rollout.observe(obstacle_map, pose, goal, width, planner, rows)


def run_episodes(
    policy: Policy,
    obstacle_map: GridMap,
    starts: np.ndarray,
    goals: np.ndarray,
    params: PhysicsParams,
    rng: np.random.Generator,
    max_steps: int = EnvConfig().max_episode_steps,
    record: bool = False,
) -> dict[str, np.ndarray]:
    """Run N episodes side by side until each particle reaches its goal or max_steps pass.

    Each control step observes and advances the particles not done through
    `common.sim.rollout`, as the environments do. A particle is done (frozen) once its centre
    is within TARGET_RADIUS of its goal at the end of a control step. An `EpisodicPolicy` is
    told `start(N)` once and `focus(rows)` before each step, the rows of the particles it is
    about to act for. The observations' proxy targets are planned by the policy's
    `proxy_mode`, one planner per call, as the environments plan them.
    Returns success bool
    (N,), arrival_time float (N,) in tau (nan if not reached), path_length (N,) in a (the
    paper's L: sum of Euclidean step lengths between control updates, up to arrival or the
    cap), steps int (N,), and with record=True also trajectories float64 (max_steps + 1, N, 3)
    (frozen particles repeat their last pose) and actions int8 (max_steps, N) (-1 once done).
    """
    pose = np.array(starts, dtype=np.float64, copy=True).reshape(-1, 3)
    goals = np.asarray(goals, dtype=np.float64).reshape(-1, 2)
    n = len(pose)
    done = reached(pose[:, :2], goals)
    steps = np.zeros(n, dtype=np.int64)
    path_length = np.zeros(n)
    episodic = policy if isinstance(policy, EpisodicPolicy) else None
    if episodic is not None:
        episodic.start(n)
    planner = make_proxy(proxy_mode(policy), n)
    planner.reset(np.arange(n), pose, goals)
    if record:
        trajectories = np.empty((max_steps + 1, n, 3))
        trajectories[0] = pose
        actions_log = np.full((max_steps, n), -1, dtype=np.int8)
    for t in range(max_steps):
        active = np.flatnonzero(~done)
        if active.size == 0:
            if record:
                trajectories[t + 1 :] = pose
            break
        sub_pose, sub_goal = pose[active], goals[active]
        if episodic is not None:
            episodic.focus(active)
        obs = observe(policy, obstacle_map, sub_pose, sub_goal, planner, active)
        actions = np.asarray(policy(obs, sub_pose, sub_goal))
        moved, _ = rollout.advance(obstacle_map, sub_pose, actions, params, rng)
        path_length[active] += np.hypot(moved[:, 0] - sub_pose[:, 0],
                                        moved[:, 1] - sub_pose[:, 1])
        pose[active] = moved
        steps[active] += 1
        done[active] = reached(pose[active, :2], sub_goal)
        if record:
            trajectories[t + 1] = pose
            actions_log[t, active] = actions
    success = reached(pose[:, :2], goals)
    arrival = np.where(success, steps * params.control_interval, np.nan)
    out = {"success": success, "arrival_time": arrival, "path_length": path_length,
           "steps": steps}
    if record:
        out["trajectories"] = trajectories
        out["actions"] = actions_log
    return out


def censored_mean_time(result: dict[str, np.ndarray], max_steps: int, tc: float) -> float:
    """Mean arrival time in tau, counting a particle that never arrived as the cap."""
    t = np.where(result["success"], result["arrival_time"], max_steps * tc)
    return float(np.mean(t))


__all__ = [
    "POLICIES",
    "AlwaysOnPolicy",
    "Policy",
    "RandomPolicy",
    "RulePolicy",
    "censored_mean_time",
    "make_policy",
    "observe",
    "proxy_mode",
    "register_policy",
    "run_episodes",
]
