"""The proxy target planned on what each particle has seen (env.proxy=seen): round what it
remembers, straight through what it has not seen, forgotten between episodes, planned from
the particle's own images and poses alone, and the same in a user's loop as in evaluation."""

from pathlib import Path

import numpy as np
import pytest

from colloidnav.common.agent.policy import QNetworkPolicy, load_policy
from colloidnav.common.baselines.policies import run_episodes
from colloidnav.common.config import ConfigError, load_config
from colloidnav.common.learning import SamplingConfig
from colloidnav.common.params import PROXY_RADIUS, PhysicsParams
from colloidnav.common.sim import rollout
from colloidnav.common.sim.envs import ColloidNavEnv, ColloidNavVectorEnv
from colloidnav.common.sim.maps import ObstacleMap
from colloidnav.common.sim.proxy import SeenProxy, StraightProxy, make_proxy
from colloidnav.common.sim.sensing import body_frame_goal_offset, render_images
from colloidnav.common.wire.protocol import make_chunk
from colloidnav.services.bench.imitation import save_policy
from colloidnav.services.replay.buffer import ReplayBuffer

GOAL = np.array([[90.0, 40.0]])


def u_trap() -> ObstacleMap:
    """A U 20 a wide and 30 a deep whose closed end (x = 60) faces the target at (90, 40)."""
    grid = np.zeros((80, 100), dtype=bool)
    grid[30:51, 60] = True
    grid[30, 30:61] = True
    grid[50, 30:61] = True
    return ObstacleMap(grid, name="U")


def look(planner: SeenProxy, m: ObstacleMap, x: float, theta: float = 0.0) -> np.ndarray:
    pose = np.array([[x, 40.0, theta]])
    image = render_images(m, pose[:, 0], pose[:, 1], pose[:, 2])
    return planner.points(np.zeros(1, dtype=np.int64), image, pose, GOAL)[0]


def test_the_proxy_goes_straight_through_cells_not_yet_seen() -> None:
    planner = SeenProxy(1)
    planner.reset(np.zeros(1, dtype=np.int64), np.array([[20.0, 40.0, 0.0]]), GOAL)
    m = u_trap()
    # inside the U, before its closed end comes into view: the straight line, as the paper's
    for x in (20.0, 30.0, 40.0):
        np.testing.assert_array_equal(look(planner, m, x), GOAL[0])
    assert planner.plans == 0


def test_the_proxy_goes_round_a_remembered_u() -> None:
    m = u_trap()
    planner = SeenProxy(1)
    planner.reset(np.zeros(1, dtype=np.int64), np.array([[20.0, 40.0, 0.0]]), GOAL)
    look(planner, m, 40.0)
    point = look(planner, m, 50.0)  # the closed end is 10 a ahead: it is remembered now
    assert planner.plans == 1
    assert point[0] < 50.0  # back out of the U ...
    assert np.hypot(*(point - [50.0, 40.0])) <= PROXY_RADIUS + 1e-9
    path = planner.planned_path(0)
    assert np.hypot(*(path[-1] - GOAL[0])) < 1.0
    assert (path[:, 0] < 30.0).any()  # ... out of its mouth ...
    free = ~m.blocked(path)
    assert free.all()  # ... and never through a wall it has seen
    # turned round and back at the mouth, the closed end out of view, it does not go back in
    for x in (40.0, 30.0, 20.0):
        point = look(planner, m, x, np.pi)
        assert point[1] > 50.0 or point[0] < x, (x, point)


def along(path: np.ndarray, start: np.ndarray, length: float) -> np.ndarray:
    """The point `length` along the polyline `path` from its cell nearest to `start`."""
    k = int(np.argmin(np.hypot(*(path - start).T)))
    for a, b in zip(path[k:], path[k + 1 :], strict=False):
        step = float(np.hypot(*(b - a)))
        if step >= length:
            return a + (b - a) * length / step
        length -= step
    return path[-1]


def test_the_proxy_points_where_the_particle_can_go_straight() -> None:
    m = u_trap()
    planner = SeenProxy(1)
    planner.reset(np.zeros(1, dtype=np.int64), np.array([[20.0, 40.0, 0.0]]), GOAL)
    look(planner, m, 40.0)
    look(planner, m, 50.0)
    here = np.array([40.0, 40.0])
    point = look(planner, m, 40.0, np.pi)
    # back in the U, the plan's point 30 a along lies behind its upper arm ...
    behind = along(planner.planned_path(0), here, PROXY_RADIUS)
    assert m.blocked(np.linspace(here, behind, 50)).any()
    # ... the proxy lies the same distance away, in a direction with no wall before it
    assert np.hypot(*(point - here)) == pytest.approx(PROXY_RADIUS, abs=1e-6)
    assert not m.blocked(np.linspace(here, here + 0.35 * (point - here), 50)).any()
    assert point[0] < here[0]  # towards the mouth


def test_the_memory_is_empty_at_the_start_of_each_episode() -> None:
    m = u_trap()
    env = ColloidNavVectorEnv(1, m, proxy="seen", max_episode_steps=1000)
    inside = {"start": np.array([[50.0, 40.0, 0.0]]), "goal": GOAL}
    env.reset(seed=0, options=inside)
    assert env.planner.canvas.any()
    assert not np.allclose(env.proxy_point, GOAL)  # it saw the closed end: a detour
    # a new episode from the U's mouth facing away: nothing remembered, the straight line
    env.reset(options={"start": np.array([[20.0, 40.0, np.pi]]), "goal": GOAL})
    np.testing.assert_array_equal(env.proxy_point, GOAL)
    assert (env.planner.remembered(0)[:, 0] < 40.0).all()  # only what this view showed


class _Forbidden:
    """A map whose every read raises, unless `open` (the sensor and the physics read it)."""

    def __init__(self, m: ObstacleMap) -> None:
        object.__setattr__(self, "_map", m)
        object.__setattr__(self, "open", False)

    def __getattr__(self, name: str):
        if not object.__getattribute__(self, "open"):
            raise AssertionError(f"the planner read the map's {name!r}")
        return getattr(object.__getattribute__(self, "_map"), name)


def test_the_planner_reads_only_its_own_images_and_poses(monkeypatch) -> None:
    guarded = _Forbidden(u_trap())
    real_render = rollout.render_images

    def render(m, *args, **kw):
        object.__setattr__(m, "open", True)
        try:
            return real_render(m, *args, **kw)
        finally:
            object.__setattr__(m, "open", False)

    monkeypatch.setattr(rollout, "render_images", render)
    planner = SeenProxy(1)
    planner.reset(np.zeros(1, dtype=np.int64), np.array([[20.0, 40.0, 0.0]]), GOAL)
    points = []
    for x in (20.0, 40.0, 50.0, 40.0):
        pose = np.array([[x, 40.0, 0.0]])
        obs = rollout.observe(guarded, pose, GOAL, planner=planner)  # type: ignore[arg-type]
        points.append(obs["proxy"][0])
    assert planner.plans >= 1 and not np.allclose(points[-1], GOAL[0])


def test_the_straight_proxy_is_the_papers() -> None:
    pose = np.array([[0.0, 0.0, 0.3], [5.0, 5.0, -1.0]])
    goal = np.array([[100.0, 0.0], [10.0, 5.0]])
    planner = make_proxy("straight", 2)
    assert isinstance(planner, StraightProxy)
    obs = rollout.observe(ObstacleMap.free_space(), pose, goal, None, planner)
    np.testing.assert_array_equal(
        obs["goal_offset"],
        body_frame_goal_offset(pose[:, 0], pose[:, 1], pose[:, 2], goal[:, 0], goal[:, 1]))
    with pytest.raises(ValueError, match="proxy mode"):
        make_proxy("curved", 1)


def test_env_proxy_is_a_setting() -> None:
    assert load_config(None, ["env.proxy=straight"]).env.proxy == "straight"
    assert load_config(None, []).env.proxy == "seen"
    with pytest.raises(ConfigError, match=r"env\.proxy"):
        load_config(None, ["env.proxy=curved"])


def test_a_loaded_policy_in_a_users_own_loop_acts_as_the_evaluators(tmp_path: Path) -> None:
    save_policy(QNetworkPolicy.untrained("goal-overlay", seed=3, proxy="seen"),
                tmp_path / "ckpt-00000001.pt", 1)
    policy = load_policy(tmp_path)
    assert policy.proxy == "seen"
    m = u_trap()
    start, goal = np.array([25.0, 40.0, 0.2]), GOAL[0]
    params = PhysicsParams()
    ref = run_episodes(policy, m, start[None], goal[None], params, np.random.default_rng(7),
                       max_steps=120, record=True)
    # the user's loop: an env made with the policy's proxy, one observation at a time
    env = ColloidNavEnv(m, proxy=policy.proxy, max_episode_steps=120)
    obs, info = env.reset(seed=0, options={"start": start, "goal": goal})
    env.np_random = np.random.default_rng(7)  # the generator run_episodes was given
    actions, proxies = [], [info["proxy"]]
    for _ in range(120):
        actions.append(policy.act(obs))
        obs, _, terminated, truncated, info = env.step(actions[-1])
        proxies.append(info["proxy"])
        if terminated or truncated:
            break
    n = len(actions)
    np.testing.assert_array_equal(np.array(actions), ref["actions"][:n, 0])
    np.testing.assert_allclose(env._pose[0], ref["trajectories"][n, 0])
    assert not np.allclose(np.array(proxies), goal)  # the planner did plan on the way


def test_an_old_checkpoint_acts_on_the_straight_proxy(tmp_path: Path) -> None:
    policy = QNetworkPolicy.untrained("goal-overlay", proxy="straight")
    save_policy(policy, tmp_path / "ckpt-00000001.pt", 1)
    import torch

    payload = torch.load(tmp_path / "ckpt-00000001.pt", weights_only=True)
    payload["config"] = {}  # written before env.proxy existed
    torch.save(payload, tmp_path / "ckpt-00000001.pt")
    assert load_policy(tmp_path).proxy == "straight"


def test_the_replay_uses_the_planned_proxy_for_its_goal_and_the_line_for_relabelled() -> None:
    n = 40
    rng = np.random.default_rng(0)
    xy = 10.0 + np.cumsum(rng.normal(0, 1.0, (n + 1, 2)), axis=0)
    pose = np.c_[xy, rng.uniform(-np.pi, np.pi, n + 1)]
    goal = np.tile([80.0, 10.0], (n, 1))
    proxy = pose[:, :2] + [0.0, 20.0]  # a detour the straight line would never give
    chunk = make_chunk(
        ids=np.arange(n), actor_id=1, episode_id=5, step=np.arange(n), weights_version=0,
        image=np.zeros((n, 30, 30), np.uint8), next_image=np.zeros((n, 30, 30), np.uint8),
        pose=pose[:-1],
        next_pose=pose[1:], goal=goal, action=np.ones(n), reward=np.zeros(n),
        terminated=np.zeros(n, bool), truncated=np.zeros(n, bool),
        proxy=proxy[:-1], next_proxy=proxy[1:],
    )
    buffer = ReplayBuffer(100, sampling=SamplingConfig(prioritized=False, her_k=1.0, n_step=1),
                          seed=0)
    buffer.insert(chunk)
    batch = buffer.sample(400)
    own, relabelled = ~batch["relabelled"], batch["relabelled"]
    assert own.any() and relabelled.any()
    slots = buffer.slots_of(batch["ids"])
    p = buffer.data["pose"][slots]
    planned = body_frame_goal_offset(p[:, 0], p[:, 1], p[:, 2], buffer.data["proxy"][slots, 0],
                                     buffer.data["proxy"][slots, 1])
    np.testing.assert_allclose(batch["goal_offset"][own], planned[own], atol=1e-5)
    g = batch["goal"][relabelled]
    line = body_frame_goal_offset(p[relabelled, 0], p[relabelled, 1], p[relabelled, 2],
                                  g[:, 0], g[:, 1])
    np.testing.assert_allclose(batch["goal_offset"][relabelled], line, atol=1e-5)
    # a sender without proxies: the straight line to its own goal
    plain = ReplayBuffer(100, sampling=SamplingConfig(prioritized=False, her_k=0.0), seed=0)
    fields = {k: v for k, v in chunk.arrays().items() if k not in ("proxy", "next_proxy")}
    plain.insert(make_chunk(ids=fields.pop("id"), **{
        k: (chunk.images() if k == "image" else chunk.next_images() if k == "next_image" else v)
        for k, v in fields.items()}))
    b = plain.sample(50)
    q = plain.data["pose"][plain.slots_of(b["ids"])]
    np.testing.assert_allclose(
        b["goal_offset"], body_frame_goal_offset(q[:, 0], q[:, 1], q[:, 2], 80.0, 10.0),
        atol=1e-5)
