"""The weight broadcast's health: heartbeats, reconnects after silence, and weights that do
not fit (refused and counted, the last good ones kept). Real sockets on loopback."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from colloidnav.common.agent.network import (
    WeightsMismatch,
    build_network,
    q_values,
    state_dict_to_numpy,
)
from colloidnav.common.agent.policy import QNetworkPolicy
from colloidnav.common.cliutil import free_port
from colloidnav.common.metrics import scrape, total
from colloidnav.common.wire.weights import WeightsPublisher, WeightsSubscriber

ARCH = "goal-overlay"


def tensors(width: int = 30, seed: int = 0) -> dict[str, np.ndarray]:
    import torch

    torch.manual_seed(seed)
    return state_dict_to_numpy(build_network(ARCH, width))


def receive(sub: WeightsSubscriber, pub: WeightsPublisher, version: int, arrays: dict,
            timeout: float = 5.0):
    """Publish `version` until `sub` returns it (PUB drops messages to slow joiners)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        pub.publish(version, ARCH, arrays)
        got = sub.poll(timeout_ms=50)
        if got is not None and got.version == version:
            return got
    raise AssertionError(f"version {version} never arrived")


class FreezableRelay:
    """A TCP relay between subscribers and a publisher whose open connections can be frozen:
    bytes sent on them vanish and nothing is closed, as on a half-open link. Connections made
    after a freeze relay normally."""

    def __init__(self, upstream_port: int) -> None:
        self.upstream = upstream_port
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.frozen: list[threading.Event] = []
        self.connections = 0
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                down, _ = self.listener.accept()
            except OSError:
                return
            up = socket.create_connection(("127.0.0.1", self.upstream))
            frozen = threading.Event()
            self.frozen.append(frozen)
            self.connections += 1
            for src, dst in ((down, up), (up, down)):
                threading.Thread(target=self._pump, args=(src, dst, frozen), daemon=True).start()

    @staticmethod
    def _pump(src: socket.socket, dst: socket.socket, frozen: threading.Event) -> None:
        try:
            while data := src.recv(65536):
                if not frozen.is_set():
                    dst.sendall(data)
        except OSError:
            pass

    def freeze(self) -> None:
        for event in self.frozen:
            event.set()

    def close(self) -> None:
        self.listener.close()


def test_a_heartbeat_fills_only_quiet_spells_and_confirms_the_weights_held():
    port = free_port()
    pub = WeightsPublisher(f"tcp://127.0.0.1:{port}", heartbeat_s=0.3)
    sub = WeightsSubscriber(f"tcp://127.0.0.1:{port}", heartbeat_s=0.3)
    try:
        receive(sub, pub, 4, tensors())
        assert not pub.heartbeat()  # weights just went out: they are the heartbeat
        time.sleep(0.5)
        assert sub.age() > 0.4
        assert pub.heartbeat() and pub.heartbeats == 1
        assert sub.poll(timeout_ms=1000) is None  # a heartbeat is no weights ...
        assert sub.age() < 0.2 and sub.publisher_version == 4  # ... but confirms version 4
        assert sub.version == 4 and sub.rejected == 0 and sub.reconnects == 0
    finally:
        sub.close()
        pub.close()


@pytest.mark.timeout(30)
def test_a_subscriber_on_a_link_gone_silent_reconnects_and_receives_newer_weights():
    port = free_port()
    pub = WeightsPublisher(f"tcp://127.0.0.1:{port}", heartbeat_s=0.2)
    relay = FreezableRelay(port)
    sub = WeightsSubscriber(f"tcp://127.0.0.1:{relay.port}", heartbeat_s=0.2)
    try:
        arrays = tensors()
        receive(sub, pub, 1, arrays)
        relay.freeze()  # the link stays open but carries nothing, in both directions
        t0 = time.monotonic()
        got = None
        while got is None and time.monotonic() - t0 < 10:
            pub.publish(2, ARCH, arrays)
            pub.heartbeat()
            got = sub.poll(timeout_ms=50)
        assert got is not None and got.version == 2, "stuck on the frozen link"
        assert sub.reconnects >= 1 and relay.connections >= 2
        assert time.monotonic() - t0 < 3.0  # 3 silent periods of 0.2 s, then a new link
    finally:
        sub.close()
        relay.close()
        pub.close()


def test_weights_that_do_not_fit_leave_the_policy_and_version_as_they_were():
    port = free_port()
    pub = WeightsPublisher(f"tcp://127.0.0.1:{port}")
    sub = WeightsSubscriber(f"tcp://127.0.0.1:{port}")
    policy = QNetworkPolicy.untrained(ARCH)
    rng = np.random.default_rng(0)
    image = rng.integers(0, 2, (4, 30, 30), dtype=np.uint8)
    target = rng.normal(size=(4, 2)).astype(np.float32)
    try:
        good = receive(sub, pub, 3, tensors(seed=1))
        policy.load_weights(good.version, good.arch, good.tensors)
        before = q_values(policy.net, image, target)
        wide = receive(sub, pub, 4, tensors(width=36))  # another sensor width, same name
        with pytest.raises(WeightsMismatch, match="shape"):
            policy.load_weights(wide.version, wide.arch, wide.tensors)
        sub.refuse("test")
        assert (sub.version, sub.refused, policy.version) == (3, 1, 3)
        np.testing.assert_array_equal(q_values(policy.net, image, target), before)
        with pytest.raises(WeightsMismatch):
            policy.load_weights(5, "no-such-network", good.tensors)
        assert policy.arch == ARCH
        again = receive(sub, pub, 4, tensors(seed=2))  # version 4 again, now fitting
        policy.load_weights(again.version, again.arch, again.tensors)
        assert policy.version == 4
    finally:
        sub.close()
        pub.close()


def _service(role: str, *args: str, log: Path) -> subprocess.Popen:
    with open(log, "wb") as out:
        return subprocess.Popen([sys.executable, "-m", "colloidnav", role, *args],
                                stdout=out, stderr=subprocess.STDOUT)


@pytest.mark.timeout(150)
def test_an_actor_and_the_evaluator_fed_wrong_shape_weights_keep_running_and_count_them(
        tmp_path):
    replay_addr = f"tcp://127.0.0.1:{free_port()}"
    weights_addr = f"tcp://127.0.0.1:{free_port()}"
    actor_port, eval_port = free_port(), free_port()
    small = ["--set", "actor.num_envs=4", "--set", "actor.maps=FreeSpace",
             "--set", "actor.map_weights=1.0", "--set", "actor.teacher=none",
             "--set", "evaluator.maps=FreeSpace", "--set", "evaluator.episodes=2",
             "--set", "evaluator.interval_s=1", "--set", "learner.weights_heartbeat_s=0.5"]
    pub = WeightsPublisher(weights_addr, heartbeat_s=0.5)
    procs = [
        _service("replay", "--bind", replay_addr, "--metrics-port", "-1", "--wal", "off", *small,
                 log=tmp_path / "replay.log"),
        _service("actor", "--replay", replay_addr, "--learner", weights_addr, "--actor-id", "0",
                 "--metrics-port", str(actor_port), *small, log=tmp_path / "actor.log"),
        _service("evaluator", "--learner", weights_addr, "--run-dir", str(tmp_path),
                 "--metrics-port", str(eval_port), *small, log=tmp_path / "evaluator.log"),
    ]
    actor_url = f"http://127.0.0.1:{actor_port}/metrics"
    eval_url = f"http://127.0.0.1:{eval_port}/metrics"

    def value(url: str, name: str) -> float:
        try:
            return total(scrape(url, 1.0), name)
        except OSError:
            return -1.0

    def publish_until(version: int, arrays: dict, done, what: str, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            assert all(p.poll() is None for p in procs), f"a service exited while {what}"
            pub.publish(version, ARCH, arrays)
            if done():
                return
            time.sleep(0.3)
        raise AssertionError(f"timed out: {what} ({(tmp_path / 'actor.log').read_text()})")

    try:
        wrong = {k: np.concatenate([v, v]) if v.ndim else v for k, v in tensors().items()}
        publish_until(
            7, wrong,
            lambda: value(actor_url, "colloidnav_actor_weights_refused_total") >= 1
            and value(eval_url, "colloidnav_evaluator_weights_refused_total") >= 1,
            "waiting for both to refuse version 7", timeout=100)
        steps = value(actor_url, "colloidnav_actor_env_steps_total")
        publish_until(  # the actor acts on, and takes version 7 once it fits
            7, tensors(),
            lambda: value(actor_url, "colloidnav_actor_weights_version") == 7
            and value(actor_url, "colloidnav_actor_env_steps_total") > steps,
            "waiting for the actor to take the fitting version 7", timeout=20)
        eval_log = tmp_path / "eval.jsonl"
        publish_until(
            7, tensors(),
            lambda: eval_log.exists() and any(json.loads(line)["weights_version"] == 7
                                              for line in eval_log.read_text().splitlines()),
            "waiting for an evaluation of version 7", timeout=30)
        assert value(actor_url, "colloidnav_actor_weights_age_seconds") < 5.0
        assert all(p.poll() is None for p in procs)
        refusals = (tmp_path / "actor.log").read_text().count("do not fit")
        assert refusals == 1  # one line a minute, however many were refused
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
        pub.close()


@pytest.mark.timeout(90)
def test_the_evaluator_evaluates_the_newest_weights_once_more_when_stopped(tmp_path):
    """A run stopped between evaluations still records its newest weights: on SIGTERM the
    evaluator evaluates what it holds, if it has not yet, and then exits 0."""
    weights_addr = f"tcp://127.0.0.1:{free_port()}"
    pub = WeightsPublisher(weights_addr, heartbeat_s=0.5)
    proc = _service("evaluator", "--learner", weights_addr, "--run-dir", str(tmp_path),
                    "--metrics-port", "0", "--set", "evaluator.maps=FreeSpace",
                    "--set", "evaluator.episodes=2", "--set", "evaluator.interval_s=3600",
                    log=tmp_path / "evaluator.log")
    eval_log = tmp_path / "eval.jsonl"
    try:
        deadline = time.monotonic() + 60
        while not eval_log.exists():  # the first weights are evaluated at once
            assert proc.poll() is None and time.monotonic() < deadline, "no first evaluation"
            pub.publish(1, ARCH, tensors())
            time.sleep(0.3)
        for _ in range(10):  # version 2 arrives; the next evaluation is an hour away
            pub.publish(2, ARCH, tensors(seed=1))
            time.sleep(0.3)
        assert [json.loads(line)["weights_version"] for line in
                eval_log.read_text().splitlines()] == [1]
        proc.terminate()
        assert proc.wait(30) == 0
        assert [json.loads(line)["weights_version"] for line in
                eval_log.read_text().splitlines()] == [1, 2]
    finally:
        if proc.poll() is None:
            proc.kill()
        pub.close()
