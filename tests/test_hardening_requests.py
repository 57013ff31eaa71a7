"""What an admitted peer's requests may cost the replay server (unit level).

- a request type the sender's role may not make is refused `forbidden` from the frame's
  header, before its body is decoded (a 60 MB body included), wherever the type sits in it;
- info and snapshot requests are rate-limited per connection (`rate_limited`), which the
  replay client raises as a ReplayError;
- priorities are clamped on the replay side too: the sum tree stays finite and bounded.
"""

from __future__ import annotations

import time

import msgpack
import numpy as np
import pytest

from colloidnav.common.learning import SamplingConfig
from colloidnav.common.wire import messages
from colloidnav.common.wire import protocol as p
from colloidnav.common.wire.replay_client import ReplayClient, ReplayError
from colloidnav.services.bench.replay import synthetic_chunk
from colloidnav.services.replay import dispatch
from colloidnav.services.replay.buffer import ReplayBuffer
from colloidnav.services.replay.server import ReplayServer, ServerConfig, serve_in_thread

DECODE = p.decode_message
"""The body decoder itself (tests count the server's calls of `p.decode_message`)."""


class Replies:
    """Stands in for the server's ROUTER socket: keeps what is sent, decoded."""

    def __init__(self) -> None:
        self.sent: list[tuple[bytes, p.Message]] = []

    def send_multipart(self, parts: list[bytes], flags: int = 0) -> None:
        self.sent.append((parts[0], DECODE(parts[1])))

    def close(self, linger: int | None = None) -> None:
        pass

    def reasons(self) -> list[str]:
        return [m.reason if isinstance(m, p.ErrorReply) else type(m).__name__
                for _, m in self.sent]


@pytest.fixture
def server() -> ReplayServer:
    server = ReplayServer(ServerConfig(capacity=1000, seed=0, min_size=1,
                                       samples_per_insert=0.0))
    server._sock = Replies()  # type: ignore[assignment]
    return server


@pytest.fixture
def decodes(monkeypatch) -> list[int]:
    """Counts the calls of the body decoder."""
    calls: list[int] = []

    def counting(frame: bytes, **kwargs) -> p.Message:
        calls.append(len(frame))
        return DECODE(frame, **kwargs)

    monkeypatch.setattr(p, "decode_message", counting)
    return calls


def forbidden_count(server: ReplayServer, role: str, request: str) -> float:
    return server.metrics.registry.get_sample_value(
        "colloidnav_replay_forbidden_requests_total", {"role": role, "request": request}) or 0


# ---------------------------------------------------------------- roles from the header


def test_a_forbidden_request_is_refused_without_decoding_its_body(server, decodes) -> None:
    chunk = synthetic_chunk(np.random.default_rng(0), 64)
    huge = msgpack.packb({"v": p.PROTOCOL_VERSION, "type": "insert", "rid": 3,
                          "chunk": {"pad": bytes(60_000_000)}}, use_bin_type=True)
    frames = [
        ("evaluator", p.encode(p.InsertRequest(1, chunk))),
        ("actor", p.encode(p.SampleRequest(2, 32))),
        ("evaluator", huge),
    ]
    for role, frame in frames:
        server._handle([b"peer", frame], role)
    assert decodes == []  # not one body was decoded
    assert [(m.rid, m.reason) for _, m in server._sock.sent] == [
        (1, "forbidden"), (2, "forbidden"), (3, "forbidden")]
    assert server.buffer.size == 0
    assert forbidden_count(server, "evaluator", "InsertRequest") == 2
    assert forbidden_count(server, "actor", "SampleRequest") == 1


def test_the_type_is_found_wherever_it_sits_in_the_header(server, decodes) -> None:
    body = {"rid": 4, "chunk": {"pad": bytes(1_000_000), "more": [1, 2, {"x": 3}]},
            "v": p.PROTOCOL_VERSION, "type": "insert"}
    server._handle([b"peer", msgpack.packb(body, use_bin_type=True)], "evaluator")
    assert decodes == [] and server._sock.reasons() == ["forbidden"]


def test_permitted_requests_are_still_decoded_and_served(server, decodes) -> None:
    chunk = synthetic_chunk(np.random.default_rng(1), 64)
    server._handle([b"actor", p.encode(p.InsertRequest(1, chunk))], "actor")
    server._handle([b"eval", p.encode(p.InfoRequest(2))], "evaluator")
    assert len(decodes) == 2 and server._sock.reasons() == ["Ack", "InfoReply"]
    assert server.buffer.size == 64


def test_the_header_walk_reads_type_and_rid_of_every_message_and_nothing_of_junk() -> None:
    from colloidnav.common.wire.codec import peek_fields

    chunk = synthetic_chunk(np.random.default_rng(5), 8)
    for msg in (p.InsertRequest(2**40, chunk), p.SampleRequest(7, 8), p.InfoRequest(0),
                p.Ping(127), p.SnapshotRequest(128), p.ErrorReply(65536, "x", "y")):
        frame = p.encode(msg)
        assert peek_fields(frame, ("type", "rid")) == {"type": msg.TYPE, "rid": msg.rid}
        for cut in (1, 3, 9):  # a truncated header reads as nothing
            assert peek_fields(frame[:cut], ("type", "rid")) in ({}, {"type": msg.TYPE})
    for junk in (b"", b"\xc1", b"\x91\x01", msgpack.packb([1, "type"]), b"\x82\xa4type",
                 b"\xdf\xff\xff\xff\xff", msgpack.packb({"type": [1], "rid": -1})):
        assert peek_fields(junk, ("type", "rid")) == {}, junk
    swapped = msgpack.packb({"type": 5, "rid": "a"})  # the reader checks what it gets
    assert peek_fields(swapped, ("type", "rid")) == {"type": 5, "rid": "a"}
    long_name = msgpack.packb({"type": "x" * 100})
    assert peek_fields(long_name, ("type",)) == {}


def entry(key: str, value: object) -> bytes:
    return msgpack.packb(key) + msgpack.packb(value, use_bin_type=True)


def test_a_header_that_disagrees_with_the_body_is_still_refused_after_decoding(server) -> None:
    # The first "type" says info (the evaluator may ask it); msgpack keeps the last one.
    chunk = synthetic_chunk(np.random.default_rng(2), 8)
    body = msgpack.unpackb(p.encode(p.InsertRequest(5, chunk)), raw=False)
    frame = b"\x85" + b"".join([
        entry("v", p.PROTOCOL_VERSION), entry("type", "info"), entry("rid", 5),
        entry("chunk", body["chunk"]), entry("type", "insert")])
    server._handle([b"peer", frame], "evaluator")
    assert server._sock.reasons() == ["forbidden"] and server.buffer.size == 0
    assert forbidden_count(server, "evaluator", "InsertRequest") == 1


def test_a_plain_server_checks_no_role(server, decodes) -> None:
    chunk = synthetic_chunk(np.random.default_rng(4), 16)
    server._handle([b"peer", p.encode(p.InsertRequest(1, chunk))])
    assert len(decodes) == 1 and server._sock.reasons() == ["Ack"]


# ---------------------------------------------------------------- rate limits


def test_the_token_bucket_allows_its_burst_then_its_rate() -> None:
    buckets = dispatch.RequestBuckets(max_entries=2, rates={p.InfoRequest: (2.0, 3.0)})
    t = 100.0
    assert [buckets.allow(b"a", p.InfoRequest, t) for _ in range(4)] == [True] * 3 + [False]
    assert buckets.allow(b"b", p.InfoRequest, t)  # each connection has its own bucket
    assert not buckets.allow(b"a", p.InfoRequest, t + 0.25)  # half a token so far
    assert buckets.allow(b"a", p.InfoRequest, t + 0.5)
    assert buckets.allow(b"a", p.Ping, t) and len(buckets) == 2  # pings are not limited
    assert [buckets.allow(b"a", p.InfoRequest, t + 100.0) for _ in range(4)] == [True] * 3 + [
        False]  # refilled up to the burst, no more
    buckets.allow(b"c", p.InfoRequest, t)
    assert len(buckets) == 2  # the connection heard from longest ago (b) was dropped


def test_info_and_snapshot_requests_are_rate_limited_per_connection(server) -> None:
    info_rate, info_burst = dispatch.REQUEST_RATES[p.InfoRequest]
    snap_rate, snap_burst = dispatch.REQUEST_RATES[p.SnapshotRequest]
    assert 1 <= info_rate <= 20 and snap_rate <= 1
    n = int(info_burst) + 10
    for rid in range(1, n + 1):
        server._handle([b"busy", p.encode(p.InfoRequest(rid))])
    server._handle([b"other", p.encode(p.InfoRequest(n + 1))])
    server._handle([b"busy", p.encode(p.Ping(n + 2))])
    reasons = server._sock.reasons()
    assert reasons[: int(info_burst)] == ["InfoReply"] * int(info_burst)
    assert reasons[int(info_burst):n].count("rate_limited") >= 9  # the time taken refills
    assert reasons[n:] == ["InfoReply", "Pong"]
    server._sock.sent.clear()
    for rid in range(1, int(snap_burst) + 3):  # no snapshot dir: each answered bad_value
        server._handle([b"busy", p.encode(p.SnapshotRequest(rid))], "learner")
    assert server._sock.reasons() == ["bad_value"] * int(snap_burst) + ["rate_limited"] * 2
    limited = server.metrics.registry.get_sample_value(
        "colloidnav_replay_rejected_messages_total", {"reason": "rate_limited"})
    assert limited is not None and limited >= 11


def test_the_replay_client_raises_a_rate_limited_call_and_goes_on() -> None:
    with (serve_in_thread(ServerConfig(bind="tcp://127.0.0.1:*", capacity=100)) as srv,
          ReplayClient(srv.endpoint, timeout_s=10.0) as client):
        with pytest.raises(ReplayError) as refused:
            for _ in range(200):
                client.info(max_wait_s=10.0)
        assert refused.value.reason == "rate_limited"
        time.sleep(0.3)  # a few tokens back
        assert client.info(max_wait_s=10.0)["size"] == 0


# ---------------------------------------------------------------- priorities


def test_the_buffer_clamps_priorities_it_is_sent() -> None:
    buffer = ReplayBuffer(64, sampling=SamplingConfig(priority_exponent=1.0, her_k=0), seed=0)
    chunk = synthetic_chunk(np.random.default_rng(3), 32)
    buffer.insert(chunk)
    ids = chunk.id[:4]
    applied = buffer.update_priorities(ids, np.array([np.nan, np.inf, -5.0, 1e12]))
    assert applied == 4
    assert np.isfinite(buffer.tree.total) and np.isfinite(buffer.max_priority)
    assert buffer.max_priority <= messages.MAX_PRIORITY
    leaves = buffer.tree.get(buffer.slots_of(ids))
    assert np.all(leaves >= 0) and np.all(leaves <= messages.MAX_PRIORITY + 1)
    batch = buffer.sample(16)
    assert np.isfinite(batch["weights"]).all()
