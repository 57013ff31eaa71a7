"""Secure server sockets fail closed and bound what an admitted peer may send.

- with its ZAP handler gone, a CURVE server admits nobody: no insert reaches the replay and
  no subscriber hears the weight broadcast, whatever its key (libzmq would let every client
  through unless the socket enforces its ZAP domain);
- every server socket, secure or plain, drops the connection of a peer that sends a frame
  above the frame cap before the frame reaches the application.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zmq

from colloidnav.common.cliutil import free_port
from colloidnav.common.wire import keys as k
from colloidnav.common.wire import protocol as p
from colloidnav.common.wire.replay_client import ReplayClient, ReplayError, ReplayUnavailable
from colloidnav.common.wire.weights import WeightsPublisher, WeightsSubscriber
from colloidnav.services.bench.replay import synthetic_chunk
from colloidnav.services.replay.server import ReplayServer, ServerConfig


@pytest.fixture(scope="module")
def key_dir(tmp_path_factory) -> Path:
    directory = tmp_path_factory.mktemp("keys")
    k.make_key_set(directory)
    return directory


@pytest.fixture
def context() -> Iterator[zmq.Context]:
    """A context of the test's own, so that stopping its ZAP handler touches nothing else;
    terminated in the background (monitor threads close their sockets on their own)."""
    ctx = zmq.Context()
    yield ctx
    threading.Thread(target=ctx.term, daemon=True).start()


@pytest.fixture
def secure_replay(key_dir, context) -> Iterator[tuple[ReplayServer, str]]:
    """A CURVE replay server of the test's own context, serving in a thread: (it, endpoint)."""
    config = ServerConfig(bind="tcp://127.0.0.1:*", keys=k.load_server(key_dir, "replay"),
                          min_size=1, samples_per_insert=0.0)
    server = ReplayServer(config)
    server._ctx = context
    endpoint = server.bind()
    stop = threading.Event()
    thread = threading.Thread(target=server.serve, args=(stop.is_set,), daemon=True)
    thread.start()
    try:
        yield server, endpoint
    finally:
        stop.set()
        thread.join(10)
        server.close()


def stranger(role: str, server_public: bytes) -> k.ClientKeys:
    public, secret = zmq.curve_keypair()
    return k.ClientKeys(role, public, secret, server_public)


def stop_zap_handler(ctx: zmq.Context) -> None:
    k._zap(ctx).stop()
    assert ctx not in [h.context for h in k._zap_handlers.values()]


# ---------------------------------------------------------------- fail closed


def test_a_replay_without_its_zap_handler_stores_nothing_from_any_key(key_dir, context,
                                                                       secure_replay):
    server, endpoint = secure_replay
    actor = k.load_client(key_dir, "actor", "replay")
    chunk = synthetic_chunk(np.random.default_rng(0), 32)
    with ReplayClient(endpoint, timeout_s=10.0, keys=actor) as client:
        client.insert(chunk)  # the handler is up: the actor's key gets in
        client.flush(max_wait_s=10.0)
    assert server.buffer.size == 32

    stop_zap_handler(context)
    for keys in (stranger("actor", actor.server), actor):
        with ReplayClient(endpoint, timeout_s=1.5, keys=keys) as client:
            with pytest.raises((ReplayUnavailable, ReplayError)) as refused:
                client.insert(chunk)
                client.flush()
            # refused at the handshake, not admitted without a role and answered
            assert refused.type is ReplayUnavailable, refused.value
    assert server.buffer.size == 32  # nothing more was stored
    forbidden = server.metrics.forbidden.labels(role="unknown", request="InsertRequest")
    assert forbidden._value.get() == 0


def test_a_weight_publisher_without_its_zap_handler_reaches_no_subscriber(key_dir, context):
    server = k.load_server(key_dir, "weights")
    actor = k.load_client(key_dir, "actor", "weights")
    address = f"tcp://127.0.0.1:{free_port()}"
    publisher = WeightsPublisher(address, context=context, keys=server)

    def heard(subscriber: WeightsSubscriber, seconds: float) -> bool:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            publisher.publish(1, "goal-overlay", {"w": np.zeros(3, np.float32)})
            if subscriber.poll(timeout_ms=20) is not None:
                return True
        return False

    subscribers: list[WeightsSubscriber] = []
    try:
        subscribers.append(WeightsSubscriber(address, keys=actor))
        assert heard(subscribers[-1], 10.0)  # the handler is up: the actor's key hears

        stop_zap_handler(context)
        for keys in (stranger("actor", actor.server), actor):
            subscribers.append(WeightsSubscriber(address, keys=keys))
            assert not heard(subscribers[-1], 2.0), keys
    finally:
        for sock in (publisher, *subscribers):
            sock.close()


def test_a_stopped_handler_is_replaced_for_the_next_server_of_its_context(context):
    first = k._zap(context)
    first.stop()
    second = k._zap(context)
    try:
        assert second is not first and second._thread.is_alive()
        assert not first._thread.is_alive()
    finally:
        second.stop()


# ---------------------------------------------------------------- the frame cap


def pair(ctx: zmq.Context, key_dir: Path | None) -> tuple[zmq.Socket, zmq.Socket]:
    """A ROUTER made a server socket (secure with a key set, else plain) and a DEALER
    connected to it (with the actor's keys where the server has them)."""
    router = ctx.socket(zmq.ROUTER)
    router.setsockopt(zmq.LINGER, 0)
    k.secure_server(router, k.load_server(key_dir, "replay") if key_dir else None)
    port = router.bind_to_random_port("tcp://127.0.0.1")
    dealer = ctx.socket(zmq.DEALER)
    dealer.setsockopt(zmq.LINGER, 0)
    dealer.setsockopt(zmq.SNDTIMEO, 10_000)
    k.secure_client(dealer, k.load_client(key_dir, "actor", "replay") if key_dir else None)
    dealer.connect(f"tcp://127.0.0.1:{port}")
    return router, dealer


def arrives(router: zmq.Socket, payload: bytes, dealer: zmq.Socket, wait_ms: int) -> bool:
    dealer.send(payload)
    if not router.poll(wait_ms, zmq.POLLIN):
        return False
    _identity, got = router.recv_multipart()
    assert len(got) == len(payload)
    return True


@pytest.mark.parametrize("secure", [True, False], ids=["curve", "plain"])
def test_a_frame_above_the_cap_never_reaches_the_server(key_dir, context, secure):
    router, dealer = pair(context, key_dir if secure else None)
    try:
        assert arrives(router, b"x" * 100, dealer, 10_000)  # connected (and admitted)
        assert arrives(router, bytes(p.MAX_FRAME_BYTES), dealer, 20_000)  # at the cap: fine
        assert not arrives(router, bytes(p.MAX_FRAME_BYTES + 1), dealer, 3_000)
        assert arrives(router, b"x" * 100, dealer, 10_000)  # reconnected: small ones pass
    finally:
        router.close(0)
        dealer.close(0)


def test_a_smaller_limit_set_before_stays_and_the_publisher_has_the_cap(key_dir, context):
    sock = context.socket(zmq.ROUTER)
    sock.setsockopt(zmq.MAXMSGSIZE, 1024)
    k.secure_server(sock, None)
    assert sock.getsockopt(zmq.MAXMSGSIZE) == 1024
    sock.close(0)
    publisher = WeightsPublisher(f"tcp://127.0.0.1:{free_port()}", context=context,
                                 keys=k.load_server(key_dir, "weights"))
    try:
        limit = publisher._socket.getsockopt(zmq.MAXMSGSIZE)
        assert limit == p.MAX_FRAME_BYTES + k.CURVE_MESSAGE_OVERHEAD
    finally:
        publisher.close()


def test_a_zap_handler_that_dies_is_restarted_by_the_replay_and_admits_again(
        key_dir, context, secure_replay):
    """An unexpected exception ends the handler's thread: the replay's housekeeping (once a
    second) starts a fresh one with the same keys, counts it, and actors get in again."""
    from colloidnav.services.bench.chaos_agent.sitecustomize import raise_in

    server, endpoint = secure_replay
    actor = k.load_client(key_dir, "actor", "replay")
    chunk = synthetic_chunk(np.random.default_rng(0), 32)
    handler = k._zap(context)
    assert raise_in(handler._thread)
    deadline = time.monotonic() + 10
    while server.metrics.zap_restarts._value.get() < 1:
        assert time.monotonic() < deadline, "the dead handler was not restarted"
        time.sleep(0.1)
    assert handler._thread.is_alive() and handler.death is None
    with ReplayClient(endpoint, timeout_s=10.0, keys=actor) as client:
        client.insert(chunk)
        client.flush(max_wait_s=10.0)
    assert server.buffer.size == 32
