"""The learner service: replay server in a thread on loopback, learner in this process;
and a wider view through learner, checkpoint and policy."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from colloidnav.common.agent.network import DEFAULT_NETWORK
from colloidnav.common.agent.policy import load_policy
from colloidnav.common.config import LearnerConfig
from colloidnav.common.learning.dqn import DoubleDQN
from colloidnav.common.params import SENSOR_WIDTH
from colloidnav.services.learner.checkpoint import load_checkpoint, save_checkpoint

torch.set_num_threads(1)
W = SENSOR_WIDTH


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def replay_server():
    import threading

    from colloidnav.common.learning import SamplingConfig
    from colloidnav.common.wire.protocol import make_chunk
    from colloidnav.common.wire.replay_client import ReplayClient
    from colloidnav.services.replay.server import ReplayServer, ServerConfig

    server = ReplayServer(ServerConfig(
        bind="tcp://127.0.0.1:*", capacity=4096, min_size=64, samples_per_insert=0,
        sampling=SamplingConfig(her_k=0.0), seed=0,
    ))
    address = server.bind()
    done = threading.Event()
    thread = threading.Thread(target=server.serve, args=(done.is_set,), daemon=True)
    thread.start()
    rng = np.random.default_rng(0)
    n = 256
    chunk = make_chunk(
        ids=np.arange(n), actor_id=0, episode_id=np.arange(n) // 32, step=np.arange(n) % 32,
        weights_version=0,
        image=(rng.random((n, W, W)) < 0.2), next_image=(rng.random((n, W, W)) < 0.2),
        pose=rng.normal(size=(n, 3)), next_pose=rng.normal(size=(n, 3)),
        goal=rng.normal(size=(n, 2)) * 10, action=rng.integers(0, 2, n),
        reward=rng.normal(size=n), terminated=rng.random(n) < 0.1, truncated=np.zeros(n),
    )
    with ReplayClient(address, timeout_s=5.0) as client:
        client.insert(chunk)
        client.flush(max_wait_s=5.0)
    yield server, address
    done.set()
    thread.join(timeout=5)
    server.close()


def test_learner_service_updates_publishes_and_resumes(replay_server, tmp_path) -> None:
    from prometheus_client import CollectorRegistry

    from colloidnav.common.agent.network import build_network, load_numpy_state_dict
    from colloidnav.common.config import Config
    from colloidnav.common.wire.weights import WeightsSubscriber
    from colloidnav.services.learner.main import Learner, LearnerMetrics

    server, address = replay_server
    config = Config()
    config.learner.batch_size = 32
    config.learner.publish_period = 5
    bind = f"tcp://127.0.0.1:{free_port()}"

    def learner(resume: bool) -> Learner:
        return Learner(config=config, replay=address, bind=bind, resume=resume,
                       metrics=LearnerMetrics(CollectorRegistry()), checkpoint_dir=tmp_path)

    first = learner(resume=False)
    subscriber = WeightsSubscriber(bind)
    try:
        first.run(max_updates=20)
        first.checkpoint()
    finally:
        first.close()
    assert first.dqn.updates == 20
    assert first.weights_version == 6  # at start, after updates 5, 10, 15, 20, and at the end
    applied = server.metrics.registry.get_sample_value(
        "colloidnav_replay_priority_updates_total", {"result": "applied"}
    )
    assert applied and applied > 0, "priorities never reached the replay server"

    second = learner(resume=True)
    try:
        assert (second.dqn.updates, second.weights_version) == (20, 6)
        second.run(max_updates=25)
        received = None
        for _ in range(50):  # as the idle loop does: re-send until the subscriber reconnected
            second.publish(new_version=False)
            received = subscriber.poll(timeout_ms=100) or received
            if received is not None and received.version > 6:
                break
    finally:
        second.close()
        subscriber.close()
    assert second.dqn.updates == 25 and second.weights_version > 6
    assert received is not None and received.version > 6 and received.arch == DEFAULT_NETWORK
    load_numpy_state_dict(build_network(DEFAULT_NETWORK), received.tensors)


def test_learner_killed_before_any_checkpoint_continues_its_weight_versions(tmp_path) -> None:
    from prometheus_client import CollectorRegistry

    from colloidnav.common.config import Config
    from colloidnav.services.learner.checkpoint import record_weights_version
    from colloidnav.services.learner.main import Learner, LearnerMetrics

    record_weights_version(tmp_path, 109)  # what a learner killed with -9 left behind
    restarted = Learner(
        config=Config(), replay=f"tcp://127.0.0.1:{free_port()}",
        bind=f"tcp://127.0.0.1:{free_port()}", metrics=LearnerMetrics(CollectorRegistry()),
        checkpoint_dir=tmp_path, resume=True,
    )
    try:
        restarted.publish()
        assert restarted.dqn.updates == 0 and restarted.weights_version == 110
    finally:
        restarted.close()


def test_a_wider_view_is_learned_saved_and_rendered_at_its_width(tmp_path) -> None:
    """env.sensor_width = 60: the learner's network, its checkpoint and the policy loaded
    from it (which renders its own 60 x 60 images) all agree."""
    from colloidnav.common.baselines.policies import observe
    from colloidnav.common.sim.maps import ObstacleMap

    learner = DoubleDQN(config=LearnerConfig(seed=1), sensor_width=60)
    rng = np.random.default_rng(0)
    batch = {
        "image": (rng.random((8, 60, 60)) < 0.2).astype(np.uint8),
        "goal_offset": rng.uniform(-30, 30, (8, 2)).astype(np.float32),
        "action": rng.integers(0, 2, 8), "reward": np.zeros(8, np.float32),
        "next_image": (rng.random((8, 60, 60)) < 0.2).astype(np.uint8),
        "next_goal_offset": rng.uniform(-30, 30, (8, 2)).astype(np.float32),
        "terminated": np.zeros(8, np.float32), "n_steps": np.ones(8, np.int64),
    }
    assert np.isfinite(learner.update(batch)["loss"])
    path = save_checkpoint(tmp_path, learner=learner, counters={}, config={})
    policy = load_policy(path)
    assert policy.sensor_width == 60
    with pytest.raises(ValueError, match="60 x 60"):  # resuming with another view
        load_checkpoint(path, learner=DoubleDQN())
    grid = np.zeros((100, 100), dtype=bool)
    grid[50, 70:80] = True  # 25 a ahead: outside a 30 a view, inside a 60 a one
    obs = observe(policy, ObstacleMap(grid), np.array([[50.5, 50.5, 0.0]]), np.array([[90.0, 50]]))
    assert obs["image"].shape == (1, 60, 60) and obs["image"].any()
    assert policy(obs).shape == (1,)
    with pytest.raises(ValueError, match="multiple of 6"):
        DoubleDQN(sensor_width=31)
