"""A key per actor: its chunks' ids are its own, and revoking it takes effect at once.

Real replay servers and clients on loopback with CURVE keys from `colloidnav keys --actors`:
- an actor holding actor-2's key cannot pre-empt actor-1's (stream, seq): every chunk of
  actor-1 is stored, none acknowledged as a duplicate of the spoofer's;
- `colloidnav keys revoke actor-2` while the replay runs: within 5 s actor-2's inserts are
  refused (forbidden) and its key no longer connects, while actor-1's go on being stored;
- the learner's weight broadcast admits actor keys and, once one is revoked, no new
  subscriber with it hears the weights;
- only the learner's info reply lists the streams;
- the CLI makes, adds and revokes actor keys, refusing mistakes in one line with exit 2;
- the shared `actor` key keeps working beside the actors' own.
"""

from __future__ import annotations

import stat
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from colloidnav.common.cliutil import free_port
from colloidnav.common.wire import keys as k
from colloidnav.common.wire.replay_client import ReplayClient, ReplayError, ReplayUnavailable
from colloidnav.common.wire.weights import WeightsPublisher, WeightsSubscriber
from colloidnav.common.wire.zap import RELOAD_S
from colloidnav.services.bench.replay import synthetic_chunk
from colloidnav.services.replay.server import ReplayServer, ServerConfig, serve_in_thread

from conftest import cli, one_line_error

CHUNK = 16


@pytest.fixture
def key_dir(tmp_path) -> Path:
    directory = tmp_path / "keys"
    k.make_key_set(directory, actors=3)
    return directory


@pytest.fixture
def replay(key_dir) -> Iterator[ReplayServer]:
    config = ServerConfig(bind="tcp://127.0.0.1:*", keys=k.load_server(key_dir, "replay"),
                          min_size=1, samples_per_insert=0.0)
    with serve_in_thread(config) as server:
        yield server


def chunk(seed: int = 0):
    return synthetic_chunk(np.random.default_rng(seed), CHUNK)


def test_an_actor_cannot_pre_empt_another_actors_stream(key_dir, replay):
    stream = 0x5EED
    spoofer = k.load_client(key_dir, "actor", "replay", "actor-2")
    victim = k.load_client(key_dir, "actor", "replay", "actor-1")
    with ReplayClient(replay.endpoint, timeout_s=10.0, stream=stream, keys=spoofer) as client:
        for i in range(5):  # seq 1..5 of actor-1's stream, first
            client.insert(chunk(i))
        client.flush(max_wait_s=10.0)
    assert replay.buffer.size == 5 * CHUNK
    with ReplayClient(replay.endpoint, timeout_s=10.0, stream=stream, keys=victim) as client:
        for i in range(5):  # the same (stream, seq), the real chunks
            client.insert(chunk(100 + i))
        client.flush(max_wait_s=10.0)
        assert client.acknowledged_chunks == 5
    assert replay.buffer.size == 10 * CHUNK  # every one of actor-1's chunks stored
    assert replay.duplicates == 0
    assert all(replay.ledger.holds(stream, seq, "actor-1") for seq in range(1, 6))
    rows = {r["sender"]: r for r in replay.info("learner")["streams"] if r["stream"] == stream}
    assert rows["actor-1"]["chunks"] == rows["actor-2"]["chunks"] == 5


def test_a_revoked_key_is_refused_within_seconds_and_the_others_go_on(key_dir, replay):
    one = k.load_client(key_dir, "actor", "replay", "actor-1")
    two = k.load_client(key_dir, "actor", "replay", "actor-2")  # what the holder kept
    with (ReplayClient(replay.endpoint, timeout_s=10.0, keys=one) as first,
          ReplayClient(replay.endpoint, timeout_s=10.0, keys=two) as second):
        for client in (first, second):
            client.insert(chunk())
            client.flush(max_wait_s=10.0)
        assert replay.buffer.size == 2 * CHUNK

        done = cli("keys", "revoke", "actor-2", "--out", str(key_dir))
        assert done.returncode == 0, done.stderr
        revoked_at = time.monotonic()
        assert not (key_dir / k.ACTORS_DIR / "actor-2.key").exists()
        refused = None
        stored_by_one = first.acknowledged_chunks
        while refused is None and time.monotonic() - revoked_at < 5.0:
            try:
                second.insert(chunk())
                second.flush(max_wait_s=5.0)
            except ReplayError as exc:
                refused = exc
            first.insert(chunk())
            first.flush(max_wait_s=5.0)
            time.sleep(0.05)
        seconds = time.monotonic() - revoked_at
        assert refused is not None and refused.reason == "forbidden", "not refused in 5 s"
        assert "revoked" in str(refused)
        print(f"revoked key refused after {seconds:.2f} s")
        size = replay.buffer.size
        with pytest.raises(ReplayError, match="forbidden"):  # and stays refused
            second.insert(chunk())
            second.flush(max_wait_s=5.0)
        first.insert(chunk())  # actor-1 goes on
        first.flush(max_wait_s=5.0)
        assert first.acknowledged_chunks > stored_by_one
        assert replay.buffer.size == size + CHUNK

    # A new connection with the revoked key is refused at the handshake.
    with (ReplayClient(replay.endpoint, timeout_s=1.5, keys=two) as client,
          pytest.raises((ReplayUnavailable, ReplayError))):
        client.insert(chunk())
        client.flush(max_wait_s=3.0)
    assert replay.buffer.size == size + CHUNK
    # A key added while the replay runs gets in without a restart.
    assert cli("keys", "add-actor", "actor-9", "--out", str(key_dir)).returncode == 0
    nine = k.load_client(key_dir, "actor", "replay", "actor-9")
    deadline = time.monotonic() + 5.0
    while not replay._admission or not replay._admission.admits("actor:actor-9"):
        assert time.monotonic() < deadline, "actor-9 not admitted within 5 s"
        time.sleep(0.1)
    with ReplayClient(replay.endpoint, timeout_s=10.0, keys=nine) as client:
        client.insert(chunk())
        client.flush(max_wait_s=10.0)
    assert replay.buffer.size == size + 2 * CHUNK


def heard(address: str, keys: k.ClientKeys, pub: WeightsPublisher, seconds: float) -> bool:
    sub = WeightsSubscriber(address, keys=keys)
    try:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            pub.publish(1, "goal-overlay", {"w": np.zeros(3, np.float32)})
            if sub.poll(timeout_ms=50) is not None:
                return True
        return False
    finally:
        sub.close()


def test_the_weight_broadcast_admits_actor_keys_until_revoked(key_dir):
    address = f"tcp://127.0.0.1:{free_port()}"
    pub = WeightsPublisher(address, keys=k.load_server(key_dir, "weights"))
    two = k.load_client(key_dir, "actor", "weights", "actor-2")
    try:
        assert heard(address, two, pub, 10.0)
        assert cli("keys", "revoke", "actor-2", "--out", str(key_dir)).returncode == 0
        time.sleep(2 * RELOAD_S + 0.5)  # the handler re-reads the folder each second
        assert not heard(address, two, pub, 2.0)
        assert heard(address, k.load_client(key_dir, "actor", "weights", "actor-1"), pub, 10.0)
    finally:
        pub.close()


def test_only_the_learner_sees_the_stream_ids(key_dir, replay):
    actor = k.load_client(key_dir, "actor", "replay", "actor-3")
    with ReplayClient(replay.endpoint, timeout_s=10.0, keys=actor) as client:
        client.insert(chunk())
        client.flush(max_wait_s=10.0)
        seen = {"actor-3": client.info(max_wait_s=10.0)}
    for role in ("actor", "evaluator", "learner"):
        with ReplayClient(replay.endpoint, timeout_s=10.0,
                          keys=k.load_client(key_dir, role, "replay")) as client:
            seen[role] = client.info(max_wait_s=10.0)
    for who in ("actor-3", "actor", "evaluator"):
        assert "streams" not in seen[who], who
        assert seen[who]["size"] == CHUNK  # the rest of the reply is there
    streams = seen["learner"]["streams"]
    assert [(r["sender"], r["chunks"]) for r in streams] == [("actor-3", 1)]


def test_the_cli_makes_adds_and_revokes_actor_keys(tmp_path):
    out = tmp_path / "keys"
    done = cli("keys", "--out", str(out), "--actors", "3")
    assert done.returncode == 0, done.stderr
    actors = out / k.ACTORS_DIR
    names = [f"actor-{i}" for i in (1, 2, 3)]
    assert sorted(p.name for p in actors.iterdir()) == sorted(
        f"{n}{ext}" for n in names for ext in (".key", ".key_secret"))
    publics = set()
    for name in names:
        assert stat.S_IMODE((actors / f"{name}.key_secret").stat().st_mode) == 0o600
        public, _ = k.read_key(actors / f"{name}.key_secret", secret=True)
        publics.add(public)
    assert len(publics) == 3  # a pair each
    k.check_key_set(out)  # today's set is all there too

    one_line_error(cli("keys", "add-actor", "actor-2", "--out", str(out)), "actor-2", "exists")
    one_line_error(cli("keys", "add-actor", "bad/name", "--out", str(out)), "letters, digits")
    one_line_error(cli("keys", "revoke", "actor-7", "--out", str(out)), "actor-7", "unknown")
    one_line_error(cli("keys", "frobnicate", "x", "--out", str(out)), "unknown action")
    one_line_error(cli("keys", "revoke", "--out", str(out)), "NAME")

    assert cli("keys", "add-actor", "actor_x-4", "--out", str(out)).returncode == 0
    assert (actors / "actor_x-4.key_secret").exists()
    assert cli("keys", "revoke", "actor-2", "--out", str(out)).returncode == 0
    assert k.actor_names(out) == ["actor-1", "actor-3", "actor_x-4"]
    assert k.actor_names(out, k.REVOKED_DIR) == ["actor-2"]
    one_line_error(cli("keys", "revoke", "actor-2", "--out", str(out)), "revoked already")
    one_line_error(cli("keys", "add-actor", "actor-2", "--out", str(out)), "exists")
    one_line_error(cli("actor", "--keys", str(out), "--key-name", "actor-2"), "revoked")


def test_the_shared_actor_key_still_works_beside_the_actors_own(key_dir, replay):
    shared = k.load_client(key_dir, "actor", "replay")
    own = k.load_client(key_dir, "actor", "replay", "actor-1")
    stream = 77
    for keys in (shared, own):
        with ReplayClient(replay.endpoint, timeout_s=10.0, stream=stream, keys=keys) as client:
            client.insert(chunk())
            client.flush(max_wait_s=10.0)
    assert replay.buffer.size == 2 * CHUNK and replay.duplicates == 0
    senders = sorted(r["sender"] for r in replay.info("learner")["streams"])
    assert senders == ["actor", "actor-1"]
