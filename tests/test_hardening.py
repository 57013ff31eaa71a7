"""Bounded, finite input and recovery from damaged files and full disks (unit level).

- chunks out of the magnitude bounds, and non-finite batches, are refused on decoding;
- frames are capped per message type and unpacking is bounded in objects, not just bytes;
- the replay server's per-client tables are capped, oldest first, and counted;
- a damaged newest snapshot falls back to the previous one (set aside as .bad, counted), a
  full disk is counted and leaves no temporary file, and the server goes on (the learner's
  own guards: tests/test_learner_guards.py);
- eval.jsonl's readers skip a torn last line and its writer starts after it.
"""

from __future__ import annotations

import contextlib
import errno
import json
import threading
import tracemalloc
from pathlib import Path

import msgpack
import numpy as np
import pytest
import torch
import zmq

from colloidnav.common import runfolder
from colloidnav.common.params import SENSOR_WIDTH
from colloidnav.common.wire import protocol as p
from colloidnav.common.wire.replay_client import ReplayClient, ReplayError
from colloidnav.services.bench import training as bench_training
from colloidnav.services.bench.replay import synthetic_chunk
from colloidnav.services.replay import snapshot as snap_mod
from colloidnav.services.replay.buffer import ReplayBuffer
from colloidnav.services.replay.rate_limiter import SampleToInsertRatio
from colloidnav.services.replay.server import ReplayServer, ServerConfig
from colloidnav.services.replay.snapshot import (
    PREVIOUS_NAME,
    SNAPSHOT_NAME,
    load_snapshot,
    save_snapshot,
)
from colloidnav.services.replay.wal import PREVIOUS_WAL_NAME, WAL_NAME
from colloidnav.services.report import training as report_training
from colloidnav.services.status import run_status

from conftest import flip_snapshot_byte

torch.set_num_threads(1)
W = SENSOR_WIDTH


def chunk_arrays(n: int = 4, seed: int = 0) -> dict:
    c = synthetic_chunk(np.random.default_rng(seed), n)
    return {**c.arrays(), "width": c.width, "radius": c.radius}


def rebuilt(arrays: dict) -> p.TransitionChunk:
    return p.TransitionChunk(**arrays)


# ---------------------------------------------------------------- bounded chunk fields


def _set(arrays: dict, name: str, index: tuple, value: float) -> dict:
    a = arrays[name].copy()
    a[index] = value
    return {**arrays, name: a}


@pytest.mark.parametrize(
    ("name", "index", "value"),
    [
        ("pose", (0, 0), 2e6),
        ("pose", (1, 1), -2e6),
        ("next_pose", (0, 1), 1e7),
        ("goal", (2, 0), -1e9),
        ("pose", (0, 2), 2e6),  # orientation
        ("next_pose", (3, 2), -1e300),
        ("reward", (0,), 1e4),
        ("reward", (1,), -1e4),
        ("proxy", (0, 0), 1e7),
    ],
)
def test_chunk_fields_beyond_their_bounds_are_refused(name, index, value) -> None:
    arrays = chunk_arrays()
    rebuilt(arrays)  # well-formed as made
    with pytest.raises(p.ProtocolError) as err:
        rebuilt(_set(arrays, name, index, value))
    assert err.value.reason == "bad_value"


def test_chunk_values_at_the_bounds_pass() -> None:
    arrays = chunk_arrays()
    arrays = _set(arrays, "pose", (0, 0), -p.MAX_POSITION)
    arrays = _set(arrays, "next_pose", (0, 2), p.MAX_ANGLE)
    arrays = _set(arrays, "reward", (0,), -p.MAX_REWARD)
    arrays = _set(arrays, "proxy", (0, 1), p.MAX_POSITION)
    arrays = _set(arrays, "next_proxy", (0, 0), np.nan)  # unknown: the straight line
    rebuilt({**arrays, "radius": p.MAX_RADIUS})


def batch_frame(rid: int, arrays: dict) -> bytes:
    return p.encode(p.BatchReply(rid, p.PackedBatch(arrays, W)))


def insert_frame(rid: int, seed: int, n: int = 20) -> bytes:
    return p.encode(p.InsertRequest(rid, synthetic_chunk(np.random.default_rng(seed), n)))


@pytest.mark.parametrize("radius", [1e300, 1e3 + 1.0, 0.0, -1.0])
def test_a_radius_outside_0_to_1e3_is_refused_on_the_wire(radius) -> None:
    body = msgpack.unpackb(insert_frame(3, 0, n=5))
    body["chunk"]["radius"] = radius
    with pytest.raises(p.ProtocolError) as err:
        p.decode_message(msgpack.packb(body), width=W)
    assert err.value.reason == "bad_value" and err.value.rid == 3


def _batch_arrays(n: int = 8) -> dict:
    buffer = ReplayBuffer(64, seed=0)
    buffer.insert(synthetic_chunk(np.random.default_rng(1), 40))
    return buffer.sample(n)


@pytest.mark.parametrize("name", ["reward", "goal_offset", "next_goal_offset", "weights", "goal"])
def test_a_batch_with_nan_or_inf_is_refused_on_decoding(name) -> None:
    arrays = _batch_arrays()
    assert isinstance(p.decode_message(batch_frame(9, arrays)), p.BatchReply)
    bad = np.array(arrays[name], dtype=np.float64)
    bad.flat[0] = np.inf if name == "weights" else np.nan
    with pytest.raises(p.ProtocolError) as err:
        p.decode_message(batch_frame(9, {**arrays, name: bad}))
    assert err.value.reason == "non_finite" and err.value.rid == 9


def test_the_replay_client_raises_on_a_refused_batch_and_frees_its_slot() -> None:
    ctx = zmq.Context.instance()
    router = ctx.socket(zmq.ROUTER)
    router.setsockopt(zmq.LINGER, 0)
    port = router.bind_to_random_port("tcp://127.0.0.1")
    client = ReplayClient(f"tcp://127.0.0.1:{port}", timeout_s=5.0, prefetch=1)
    try:
        arrays = _batch_arrays()
        arrays["reward"] = np.full(len(arrays["reward"]), np.nan, dtype=np.float32)

        def serve_one() -> None:
            assert router.poll(5000)
            identity, frame = router.recv_multipart()
            request = p.decode_message(frame)
            router.send_multipart([identity, batch_frame(request.rid, arrays)])

        thread = threading.Thread(target=serve_one)
        thread.start()
        with pytest.raises(ReplayError) as err:
            client.sample(8, max_wait_s=5.0)
        thread.join(5)
        assert err.value.reason == "non_finite"
        assert client._samples == {}  # no longer counted as in flight
    finally:
        client.close()
        router.close(0)


# ---------------------------------------------------------------- frame caps, object counts


def _nested_empty_maps() -> bytes:
    """About 1 MiB: 256 arrays of 4096 empty maps, each legal by msgpack's length limits."""
    return msgpack.packb({"v": p.PROTOCOL_VERSION, "type": "insert",
                          "pad": [[{} for _ in range(4096)] for _ in range(256)]})


def _traced_peak(fn) -> int:
    tracemalloc.start()
    with contextlib.suppress(Exception):
        fn()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak


def test_a_crafted_1_mib_frame_is_refused_before_it_unpacks_to_tens_of_mb() -> None:
    frame = _nested_empty_maps()
    assert 1 << 20 <= len(frame) < 2 << 20
    # What unpacking it would build without the object count:
    unbounded = _traced_peak(lambda: msgpack.unpackb(frame))
    assert unbounded > 30e6
    with pytest.raises(p.ProtocolError) as err:
        p.decode_message(frame)
    assert err.value.reason == "oversized"
    assert _traced_peak(lambda: p.decode_message(frame)) < 2e6


def test_many_small_scalars_are_refused_by_the_object_count() -> None:
    frame = msgpack.packb([list(range(300, 4396))] * 40)  # 164k objects, ~490 kB
    with pytest.raises(p.ProtocolError) as err:
        p.decode_message(frame)
    assert err.value.reason == "oversized"


def test_object_count_matches_msgpack() -> None:
    values = [None, True, -1, -33, 255, 65536, 2**40, -(2**40), 1.5, "é" * 40, "x" * 300,
              b"y" * 70_000, {"a": [1, {"b": []}], "c": {}}, msgpack.ExtType(1, b"abc")]
    frame = msgpack.packb(values, use_bin_type=True)
    assert p.count_objects(frame) == 1 + len(values) + 8  # and the nested map's 8
    with pytest.raises(p.ProtocolError) as err:
        p.count_objects(frame[:-3])
    assert err.value.reason == "not_msgpack"


def test_small_message_types_have_small_frame_caps() -> None:
    ping = msgpack.unpackb(p.encode(p.Ping(4)))
    frame = msgpack.packb({**ping, "pad": b"x" * (p.SMALL_FRAME_BYTES + 1)})
    with pytest.raises(p.ProtocolError) as err:
        p.decode_message(frame)
    assert err.value.reason == "oversized" and err.value.rid == 4
    hb = msgpack.unpackb(p.encode(p.Heartbeat("actor", "a", 1.0, {"x": 1.0})))
    big = msgpack.packb({**hb, "pad": b"x" * p.TYPE_MAX_FRAME_BYTES["heartbeat"]})
    with pytest.raises(p.ProtocolError) as err:
        p.decode_message(big)
    assert err.value.reason == "oversized"
    assert isinstance(p.decode_message(p.encode(p.Ping(4))), p.Ping)


def test_legitimate_large_messages_still_pass() -> None:
    chunk = synthetic_chunk(np.random.default_rng(2), p.MAX_CHUNK_LEN)
    assert p.decode_message(p.encode(p.InsertRequest(1, chunk)), width=W).chunk.n == p.MAX_CHUNK_LEN
    tensors = {f"layer{i}.weight": np.zeros((2, 3), np.float32) for i in range(p.MAX_TENSORS)}
    weights = p.decode_weights(p.encode(p.Weights(5, "strided", tensors, {"updates": 1})))
    assert len(weights.tensors) == p.MAX_TENSORS
    actors = [{"sender": f"actor-{i}" * 8, "age_s": 1.0, "metrics_address": "10.0.0.1:9000",
               **{f"stat_{k}": float(k) for k in range(32)}} for i in range(1000)]
    reply = p.decode_message(p.encode(p.InfoReply(2, {"size": 1, "actors": actors})))
    assert len(reply.info["actors"]) == 1000


# ---------------------------------------------------------------- per-client tables


def _server(tmp_path: Path | None = None, **changes) -> ReplayServer:
    config = ServerConfig(bind="tcp://127.0.0.1:0", capacity=1000, seed=0,
                          snapshot_dir=tmp_path, **changes)
    server = ReplayServer(config)
    server.bind()
    return server


def _evicted(server: ReplayServer, table: str) -> float:
    return server.metrics.registry.get_sample_value(
        "colloidnav_replay_evicted_entries_total", {"table": table}
    )


def test_the_heartbeat_table_is_capped_oldest_first() -> None:
    server = _server(max_heartbeats=3)
    try:
        for name in ("a", "b", "c", "a", "d", "e"):  # a is heard again: c is then the oldest
            server._handle([b"id", p.encode(p.Heartbeat("actor", name, 1.0))])
        assert list(server._heartbeats) == ["a", "d", "e"]
        assert _evicted(server, "heartbeats") == 2
    finally:
        server.close()


def test_held_back_sample_requests_are_capped_and_the_evicted_one_is_answered() -> None:
    server = _server(max_pending_samples=2, min_size=10_000)  # nothing may sample
    dealer = zmq.Context.instance().socket(zmq.DEALER)
    dealer.setsockopt(zmq.LINGER, 0)
    dealer.connect(server.endpoint)
    try:
        for rid in (1, 2, 3):
            dealer.send(p.encode(p.SampleRequest(rid, 8)))
        for _ in range(50):
            server._receive_burst()
            if len(server._pending_samples) == 2 and _evicted(server, "pending_samples"):
                break
            dealer.poll(20)
        assert [req.rid for _, req, _ in server._pending_samples] == [2, 3]
        assert _evicted(server, "pending_samples") == 1
        assert dealer.poll(2000)
        reply = p.decode_message(dealer.recv())
        assert isinstance(reply, p.ErrorReply) and (reply.rid, reply.reason) == (1, "queue_full")
    finally:
        dealer.close(0)
        server.close()


def test_held_back_inserts_are_capped_in_number() -> None:
    server = _server(max_pending_inserts=1, min_size=1, samples_per_insert=1.0,
                     ratio_tolerance=0.0)
    try:
        rng = np.random.default_rng(0)
        for rid in (1, 2, 3):  # 1 is stored, then the limiter holds inserts back
            server._handle([b"id", p.encode(p.InsertRequest(rid, synthetic_chunk(rng, 20)))])
        assert server.buffer.size == 20 and len(server._pending_inserts) == 1
        refused = server.metrics.registry.get_sample_value(
            "colloidnav_replay_rejected_messages_total", {"reason": "queue_full"}
        )
        assert refused == 1
    finally:
        server.close()


def test_the_client_tables_are_capped() -> None:
    server = _server(max_clients=2, min_size=10_000)
    try:
        for i in range(4):
            server._handle([b"learner%d" % i, p.encode(p.SampleRequest(i + 1, 8))])
        assert list(server._learners) == [b"learner2", b"learner3"]
        assert _evicted(server, "learners") == 2
    finally:
        server.close()


# ---------------------------------------------------------------- snapshot recovery


def _filled(seed: int, n: int) -> tuple[ReplayBuffer, SampleToInsertRatio]:
    buffer, limiter = ReplayBuffer(100, seed=0), SampleToInsertRatio(2.0, 10, 50.0)
    buffer.insert(synthetic_chunk(np.random.default_rng(seed), n))
    limiter.inserted(n)
    return buffer, limiter


def _empty() -> tuple[ReplayBuffer, SampleToInsertRatio]:
    return ReplayBuffer(100, seed=0), SampleToInsertRatio(2.0, 10, 50.0)


def test_the_previous_snapshot_is_kept_and_restored_when_the_newest_is_damaged(tmp_path):
    save_snapshot(tmp_path, *_filled(1, 30))
    save_snapshot(tmp_path, *_filled(2, 50))
    assert sorted(q.name for q in tmp_path.iterdir()) == [SNAPSHOT_NAME, PREVIOUS_NAME]
    newest = tmp_path / SNAPSHOT_NAME
    newest.write_bytes(newest.read_bytes()[:-1000])  # truncated
    skipped: list = []
    buffer, limiter = _empty()
    assert load_snapshot(tmp_path, buffer, limiter, skipped) == 30
    assert limiter.inserts == 30 and len(skipped) == 1 and skipped[0][0] == newest
    assert (tmp_path / (SNAPSHOT_NAME + snap_mod.BAD_SUFFIX)).exists()
    # the next snapshot does not rotate the damaged file over the good one
    save_snapshot(tmp_path, buffer, limiter)
    assert load_snapshot(tmp_path, *_empty()) == 30


def test_a_flipped_byte_is_caught_by_the_zip_crc(tmp_path):
    save_snapshot(tmp_path, *_filled(1, 30))
    save_snapshot(tmp_path, *_filled(2, 50))
    newest = tmp_path / SNAPSHOT_NAME
    flip_snapshot_byte(newest)
    assert load_snapshot(tmp_path, *_empty()) == 30


def test_the_replay_server_restores_past_damaged_snapshots_and_counts_them(tmp_path):
    save_snapshot(tmp_path, *_filled(1, 30))
    save_snapshot(tmp_path, *_filled(2, 50))
    (tmp_path / SNAPSHOT_NAME).write_bytes(b"PK\x03\x04 torn")
    (tmp_path / PREVIOUS_NAME).write_bytes(b"")
    server = _server(tmp_path)
    try:
        assert server.restore() == 0 and server.buffer.size == 0
        errors = server.metrics.registry.get_sample_value(
            "colloidnav_replay_snapshot_errors_total", {"op": "restore"}
        )
        assert errors == 2
    finally:
        server.close()


def test_a_full_disk_fails_a_snapshot_without_a_partial_file_and_the_server_goes_on(
    tmp_path, monkeypatch
):
    server = _server(tmp_path)
    try:
        server._handle([b"id", insert_frame(1, 0)])
        server.snapshot()
        good = (tmp_path / SNAPSHOT_NAME).read_bytes()

        def full_disk(f, **arrays):
            f.write(b"partial")
            raise OSError(errno.ENOSPC, "No space left on device")

        monkeypatch.setattr(snap_mod.np, "savez", full_disk)
        server._handle([b"id", insert_frame(2, 1)])
        server.snapshot()  # logged and counted, not raised
        assert sorted(q.name for q in tmp_path.iterdir()) == [SNAPSHOT_NAME, WAL_NAME,
                                                             PREVIOUS_WAL_NAME]
        assert (tmp_path / SNAPSHOT_NAME).read_bytes() == good
        errors = server.metrics.registry.get_sample_value(
            "colloidnav_replay_snapshot_errors_total", {"op": "write"}
        )
        assert errors == 1
        monkeypatch.undo()
        server.snapshot()
        assert load_snapshot(tmp_path, *_empty()) == 40
    finally:
        server.close()


def test_save_snapshot_checks_it_replaces_atomically(tmp_path, monkeypatch):
    """The final name only ever appears by os.replace of a whole, fsynced temporary file."""
    calls: list = []
    real = snap_mod.os.replace

    def spy(src, dst):
        calls.append((Path(src).name, Path(dst).name))
        real(src, dst)

    monkeypatch.setattr(snap_mod.os, "replace", spy)
    save_snapshot(tmp_path, *_filled(1, 10))
    save_snapshot(tmp_path, *_filled(1, 10))
    assert calls == [
        (SNAPSHOT_NAME + ".tmp", SNAPSHOT_NAME),
        (SNAPSHOT_NAME, PREVIOUS_NAME),
        (SNAPSHOT_NAME + ".tmp", SNAPSHOT_NAME),
    ]


# ---------------------------------------------------------------- eval.jsonl


def _record(i: int) -> dict:
    return {"time_s": float(i), "env_steps": i, "updates": i, "weights_version": i,
            "results": {"maze": {"success_rate": i / 10, "episodes": 10}}}


def test_eval_log_readers_skip_a_torn_last_line(tmp_path) -> None:
    path = tmp_path / "eval.jsonl"
    runfolder.append_jsonl(path, _record(1))
    runfolder.append_jsonl(path, _record(2))
    whole = path.read_bytes()
    torn = json.dumps(_record(3)).encode()[:25]
    path.write_bytes(whole + torn + b"\xe2\x82")  # killed mid-write, mid-character
    assert [r["updates"] for r in runfolder.read_eval_log(path)] == [1, 2]
    assert runfolder.latest_eval(path)["updates"] == 2
    assert [r["updates"] for r in report_training.read_eval_log(path)] == [1, 2]
    assert bench_training.read_curves(tmp_path) == {"maze": [(1.0, 0.1), (2.0, 0.2)]}
    (tmp_path / "run.json").write_text(json.dumps({"state": "running"}))
    status = run_status(tmp_path)
    assert status["evaluations"] == 2 and status["last_evaluation"]["updates"] == 2


def test_the_eval_log_writer_starts_after_a_torn_line_with_one_write(tmp_path, monkeypatch):
    path = tmp_path / "eval.jsonl"
    runfolder.append_jsonl(path, _record(1))
    with open(path, "ab") as f:
        f.write(b'{"time_s": 3.0, "resu')  # a writer killed mid-line
    writes: list = []
    real = runfolder.os.write
    monkeypatch.setattr(runfolder.os, "write", lambda fd, data: writes.append(1) or real(fd, data))
    runfolder.append_jsonl(path, _record(4))
    assert len(writes) == 1
    assert path.read_bytes().endswith(b"\n")
    assert [r["updates"] for r in runfolder.read_eval_log(path)] == [1, 4]
