"""Rate limiting in both directions, through a real server and client on loopback."""

import time
from contextlib import contextmanager

import numpy as np
import pytest
import zmq

from colloidnav.common.learning import SamplingConfig
from colloidnav.common.wire.replay_client import (
    PrefetchingSampler,
    ReplayClient,
    ReplayTimeout,
    ReplayUnavailable,
)
from colloidnav.services.replay.rate_limiter import SampleToInsertRatio
from colloidnav.services.replay.server import ServerConfig, serve_in_thread

from conftest import numbered_chunks


@contextmanager
def running_server(**overrides):
    """A ReplayServer in a thread on an ephemeral loopback port; yields its endpoint."""
    config = ServerConfig(
        bind="tcp://127.0.0.1:*",
        capacity=10_000,
        seed=0,
        sampling=SamplingConfig(her_k=4),
        **overrides,
    )
    with serve_in_thread(config) as server:
        yield server.endpoint


def chunks(n, size=50):
    return numbered_chunks(range(n), size, np.random.default_rng(0))


def test_ratio_bounds_like_reverb():
    limiter = SampleToInsertRatio(samples_per_insert=2.0, min_size=10, tolerance=5)
    assert limiter.can_insert(0) and not limiter.can_sample(9)
    limiter.inserted(10)  # diff 20 = 2 * 10: exactly on target
    assert limiter.can_insert(10) and limiter.can_sample(10)
    limiter.inserted(3)  # diff 26 > 25: the learner lags
    assert not limiter.can_insert(13) and limiter.can_sample(13)
    limiter.sampled(12)  # diff 14 < 15: the actors lag
    assert limiter.can_insert(13) and not limiter.can_sample(13)
    off = SampleToInsertRatio(samples_per_insert=0, min_size=1, tolerance=0.0)
    off.inserted(1)
    off.sampled(10**6)
    assert off.can_insert(1) and off.can_sample(1)


def test_inserts_wait_while_samples_lag():
    with running_server(samples_per_insert=1.0, min_size=100, ratio_tolerance=100) as ep:
        client = ReplayClient(ep, timeout_s=5, max_in_flight=10, prefetch=1)
        for chunk in chunks(6):
            client.insert(chunk)
        with pytest.raises(ReplayTimeout):
            client.flush(max_wait_s=0.5)  # the sixth chunk's acknowledgement is held back
        info = client.info()
        assert info["size"] == 250 and info["pending_inserts"] == 1
        assert client.pending_inserts == 1
        client.sample(100)  # the learner catches up: the held chunk goes in
        client.flush(max_wait_s=5)
        assert client.info()["size"] == 300
        client.close()


def test_samples_wait_while_inserts_lag():
    with running_server(samples_per_insert=1.0, min_size=100, ratio_tolerance=100) as ep:
        client = ReplayClient(ep, timeout_s=5, max_in_flight=10, prefetch=1)
        feed = chunks(10)
        client.insert(next(feed))
        client.flush()
        with pytest.raises(ReplayTimeout):  # below min_size
            client.sample(64, max_wait_s=0.3)
        client.insert(next(feed))
        client.flush()
        assert len(client.sample(64, max_wait_s=5)) == 64  # the held request arrives
        client.sample(64, max_wait_s=5)  # diff 100 - 128 < 0 from here on
        with pytest.raises(ReplayTimeout):
            client.sample(64, max_wait_s=0.3)
        assert client.info()["pending_samples"] == 1
        client.insert(next(feed))  # diff -28 + 50 >= 0: released
        client.flush()
        assert len(client.sample(64, max_wait_s=5)) == 64
        client.close()


def test_client_raises_when_the_server_is_gone_and_recovers_when_back():
    with running_server(samples_per_insert=0, min_size=1) as ep:
        port_endpoint = ep
    client = ReplayClient(port_endpoint, timeout_s=0.5)
    with pytest.raises(ReplayUnavailable):
        client.info()
    with pytest.raises(ReplayUnavailable):
        client.insert(next(chunks(1)))
        client.flush()
    config = ServerConfig(
        bind=port_endpoint, capacity=1000, samples_per_insert=0, min_size=1
    )
    with serve_in_thread(config):
        client.insert(next(chunks(1)))
        client.flush()
        assert client.info()["size"] == 100  # the chunk taken while it was gone, resent
    client.close()


def test_heartbeats_list_actors_and_prefetching_sampler_serves_batches():
    with running_server(samples_per_insert=0, min_size=1) as ep:
        client = ReplayClient(ep, timeout_s=5)
        client.heartbeat("actor", "actor-7", {"actor_id": 7, "steps": 10}, "127.0.0.1:9107")
        for chunk in chunks(2):
            client.insert(chunk)
        client.flush()
        (actor,) = client.info()["actors"]
        assert actor["sender"] == "actor-7" and actor["metrics_address"] == "127.0.0.1:9107"
        assert actor["actor_id"] == 7
        sampler = PrefetchingSampler(ep, 32, depth=2)
        try:
            batch = sampler.get(timeout=10)
            assert len(batch) == 32 and set(batch.ids.tolist()) <= set(range(100))
            sampler.update_priorities(batch.ids, np.full(32, 5.0))
            assert len(sampler.get(timeout=10)) == 32
        finally:
            sampler.close()
        client.close()


@pytest.mark.timeout(60)
def test_client_notices_a_restarted_server_and_carries_on():
    """A new server process on the same address answers pings, but never the requests the
    old one held: the client must notice (instance id), drop them and reconnect."""
    held = dict(samples_per_insert=1.0, min_size=100, ratio_tolerance=10)
    source = chunks(20)
    with running_server(**held) as endpoint:
        client = ReplayClient(endpoint, timeout_s=2, max_in_flight=4, prefetch=1)
        for _ in range(4):  # the first are acknowledged; later ones wait for samples
            client.insert(next(source))
    config = ServerConfig(bind=endpoint, capacity=10_000, seed=0)
    for _attempt in range(100):  # the old socket's port is released asynchronously
        try:
            restarted = serve_in_thread(config)
            fresh = restarted.__enter__()
            break
        except zmq.ZMQError:
            time.sleep(0.05)
    try:
        with pytest.raises(ReplayUnavailable, match="restarted"):
            for _ in range(10):
                client.insert(next(source))
                client.flush(max_wait_s=5)
        client.insert(next(source))
        client.flush(max_wait_s=5)
        assert fresh.buffer.size >= 50
        assert client.resent_chunks >= 1 and client.pending_inserts == 0
    finally:
        restarted.__exit__(None, None, None)
        client.close()


def test_a_call_after_an_idle_spell_reads_the_replies_already_waiting():
    """Acknowledgements that arrive while the caller is busy elsewhere (longer than the
    client's timeout) are read by its next call, not taken for a silent server."""
    with running_server(samples_per_insert=0.0) as endpoint:
        client = ReplayClient(endpoint, timeout_s=0.5)
        try:
            for chunk in chunks(2):
                client.insert(chunk)
            time.sleep(1.0)  # the acknowledgements wait in the socket
            client.flush(max_wait_s=5.0)
            assert client.pending_inserts == 0
        finally:
            client.close()
