"""At-least-once delivery, stored once: real replay processes killed with -9 and restarted on
the same folder, chunks resent and deduplicated, queue_full retried, and an actor that stops
on SIGTERM while the replay is down."""

import contextlib
import os
import signal
import subprocess
import sys
import time

import msgpack
import numpy as np
import pytest
import zmq

from colloidnav.common.cliutil import free_port
from colloidnav.common.metrics import scrape, total
from colloidnav.common.wire import protocol as p
from colloidnav.common.wire.replay_client import ReplayClient, ReplayTimeout
from colloidnav.services.bench.replay import start_server, synthetic_chunk
from colloidnav.services.bench.replay_kill import kill9_rounds
from colloidnav.services.replay.server import ReplayServer, ServerConfig, serve_in_thread
from colloidnav.services.replay.snapshot import SNAPSHOT_NAME, save_snapshot
from colloidnav.services.replay.wal import WAL_NAME, LogReading, WriteAheadLog, read_log

from conftest import PLAIN_REPLAY as PLAIN
from conftest import flip_middle_byte, flip_snapshot_byte


def kill9(proc: subprocess.Popen) -> None:
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(10)


def stamped(seed: int, stream: int, seq: int, n: int = 100) -> p.TransitionChunk:
    chunk = synthetic_chunk(np.random.default_rng(seed), n)
    chunk.id[:] = np.arange(seq * n, (seq + 1) * n)
    chunk.stream, chunk.seq = stream, seq
    return chunk


def exchange(endpoint: str, frames: list[bytes]) -> list[p.Message]:
    """Send raw frames on a fresh DEALER; the reply to each."""
    sock = zmq.Context.instance().socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(endpoint)
    try:
        replies = []
        for frame in frames:
            sock.send(frame)
            assert sock.poll(20_000), "no reply"
            replies.append(p.decode_message(sock.recv()))
        return replies
    finally:
        sock.close(0)


def stream_row(info: dict, stream: int) -> dict:
    rows = [r for r in info["streams"] if r["stream"] == stream]
    return rows[0] if rows else {"chunks": 0, "transitions": 0}


@pytest.mark.timeout(120)
def test_kill_9_loses_no_acknowledged_transition_and_stores_each_once():
    """A client inserts while the server is killed with -9 three times and restarted: every
    transition acknowledged before a kill is held after the restart, and at the end each
    transition handed to the client is stored exactly once (the resends deduplicated)."""
    result = kill9_rounds(3)
    assert result["acknowledged_lost"] == 0, result
    assert result["stored"] == result["taken"] == result["acknowledged"], result
    assert result["resent_chunks"] >= 1, result  # unacknowledged chunks were resent


@pytest.mark.timeout(90)
def test_a_chunk_resent_after_a_kill_9_is_acknowledged_but_not_stored_again(tmp_path):
    """Chunk ids survive a restart both through the snapshot (seq 1) and the log (seq 2)."""
    args = [*PLAIN, "--snapshot-dir", str(tmp_path), "--snapshot-interval", "0"]
    frames = [p.encode(p.InsertRequest(seq, stamped(seq, 77, seq))) for seq in (1, 2, 3)]
    proc, ep, _ = start_server(args)
    try:
        first = exchange(ep, [frames[0], p.encode(p.SnapshotRequest(9)), frames[1]])
        assert isinstance(first[0], p.Ack) and isinstance(first[2], p.Ack)
        assert first[1].info["wal_bytes"] == 0  # the snapshot emptied the log
        kill9(proc)
        proc, ep, _ = start_server([*args, "--bind", ep])
        again = exchange(ep, [frames[0], frames[1], frames[2], p.encode(p.InfoRequest(10))])
        assert [type(m) for m in again[:3]] == [p.Ack] * 3  # the sender may stop resending
        info = again[3].info
        assert info["inserted"] == info["size"] == 300
        assert info["duplicate_chunks"] == 2
        row = stream_row(info, 77)
        assert (row["chunks"], row["transitions"], row["seq_low"]) == (3, 300, 3)
    finally:
        if proc.poll() is None:
            kill9(proc)


def fresh_config(folder) -> ServerConfig:
    return ServerConfig(bind="tcp://127.0.0.1:*", capacity=10_000, snapshot_dir=folder, seed=0)


def _logged_server(tmp_path, chunks: int) -> list[p.TransitionChunk]:
    """A server that stored `chunks` chunks in its log, then died without a snapshot."""
    server = ReplayServer(fresh_config(tmp_path))
    server.bind()
    sent = [stamped(k, 5, k) for k in range(1, chunks + 1)]
    for k, chunk in enumerate(sent, 1):
        server._handle([b"id", p.encode(p.InsertRequest(k, chunk))])
    server._commit()
    server.close()
    return sent


def _restored(tmp_path) -> ReplayServer:
    server = ReplayServer(fresh_config(tmp_path))
    server.restore()
    server.bind()
    return server


def test_a_torn_last_log_record_is_cut_and_the_rest_restored(tmp_path):
    _logged_server(tmp_path, 3)
    log = tmp_path / WAL_NAME
    log.write_bytes(log.read_bytes()[:-500])  # killed in the middle of the last append
    server = _restored(tmp_path)
    try:
        assert server.buffer.size == 200 and server.ledger.holds(5, 2)
        assert not server.ledger.holds(5, 3)  # never acknowledged: its sender resends it
        server._handle([b"id", p.encode(p.InsertRequest(3, stamped(3, 5, 3)))])
        server._commit()
    finally:
        server.close()
    again = _restored(tmp_path)  # the cut log took the resend cleanly
    try:
        assert again.buffer.size == 300 and again.info()["streams"][0]["seq_low"] == 3
    finally:
        again.close()


def test_a_damaged_log_record_is_skipped_and_the_records_around_it_kept(tmp_path):
    _logged_server(tmp_path, 3)
    log = tmp_path / WAL_NAME
    flip_middle_byte(log)  # inside the second record
    server = _restored(tmp_path)
    try:
        assert server.buffer.size == 200
        assert server.metrics.registry.get_sample_value(
            "colloidnav_replay_snapshot_errors_total", {"op": "restore"}) == 1
    finally:
        server.close()
    again = _restored(tmp_path)  # the records kept were snapshotted at once
    try:
        assert again.buffer.size == 200
    finally:
        again.close()


@pytest.mark.timeout(60)
def test_queue_full_refusals_are_retried_with_backoff_until_stored():
    """The server holds one insert back and refuses more (queue_full): the client resends
    them after a backoff instead of failing, and all arrive once a learner samples."""
    config = ServerConfig(bind="tcp://127.0.0.1:*", capacity=10_000, max_pending_inserts=1,
                          samples_per_insert=1.0, min_size=1, ratio_tolerance=0.0, seed=0)
    with serve_in_thread(config) as server:
        client = ReplayClient(server.endpoint, timeout_s=5, max_in_flight=4)
        learner = ReplayClient(server.endpoint, timeout_s=5, prefetch=1)
        try:
            for k in range(4):
                client.insert(synthetic_chunk(np.random.default_rng(k), 50))
            deadline = time.monotonic() + 30
            while client.pending_inserts and time.monotonic() < deadline:
                with contextlib.suppress(ReplayTimeout):
                    client.flush(max_wait_s=0.3)
                with contextlib.suppress(ReplayTimeout):
                    learner.sample(50, max_wait_s=0.3)
            assert client.pending_inserts == 0
            assert client.queue_full_retries >= 2
            info = learner.info()
            assert info["inserted"] == 200 and stream_row(info, client.stream)["chunks"] == 4
        finally:
            client.close()
            learner.close()


def _actor_metric(port: int, name: str, **labels: str) -> float:
    samples = scrape(f"http://127.0.0.1:{port}/metrics")
    return total({name: [(lab, v) for lab, v in samples.get(name, [])
                         if labels.items() <= lab.items()]}, name)


def _wait(condition, seconds: float, what: str) -> None:
    deadline = time.monotonic() + seconds
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.1)


@pytest.mark.timeout(240)
def test_an_actor_resends_after_a_replay_kill_9_and_stops_promptly_on_sigterm(tmp_path):
    """An actor streams to a replay that is stopped, killed with -9 and restarted: the
    restored replay holds every transition the actor saw acknowledged, the actor resends the
    rest and goes on; with the replay killed again, SIGTERM still ends the actor within
    seconds, status 0."""
    args = [*PLAIN, "--snapshot-dir", str(tmp_path), "--snapshot-interval", "0"]
    proc, ep, _ = start_server(args)
    metrics_port = free_port()
    actor = subprocess.Popen(
        [sys.executable, "-m", "colloidnav", "actor", "--replay", ep,
         "--learner", f"tcp://127.0.0.1:{free_port()}", "--actor-id", "5",
         "--metrics-port", str(metrics_port), "--set", "actor.num_envs=8",
         "--set", "actor.chunk_size=64", "--set", "actor.teacher=none",
         "--set", "actor.maps=FreeSpace", "--set", "actor.map_weights=1.0",
         "--set", "actor.shutdown_flush_s=1"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    probe = ReplayClient(ep, timeout_s=30)
    try:
        def rows() -> list[dict]:
            return [r for r in probe.info()["streams"] if r["actor_id"] == 5]

        def acknowledged() -> float:
            return _actor_metric(metrics_port, "colloidnav_actor_acknowledged_transitions_total")

        _wait(lambda: sum(r["chunks"] for r in rows()) >= 5, 90, "the actor's first chunks")
        # Stopped, the replay takes chunks into its socket buffer but acknowledges none, so
        # the kill below loses chunks the actor holds: it must resend them.
        proc.send_signal(signal.SIGSTOP)
        _wait(lambda: _actor_metric(metrics_port, "colloidnav_actor_transitions_sent_total")
              - acknowledged() >= 64, 60, "a chunk sent to the stopped replay")
        acked = acknowledged()
        assert acked >= 64
        kill9(proc)
        time.sleep(1.0)  # the actor holds its chunks meanwhile
        proc, ep, _ = start_server([*args, "--bind", ep])
        probe.close()
        probe = ReplayClient(ep, timeout_s=30)
        assert sum(r["transitions"] for r in rows()) >= acked  # none acknowledged was lost
        _wait(lambda: _actor_metric(metrics_port, "colloidnav_actor_resent_chunks_total",
                                    reason="reconnect") >= 1, 60, "a resend")
        _wait(lambda: acknowledged() >= acked + 5 * 64, 60,
              "acknowledgements from the restarted replay")
        acked = acknowledged()
        assert sum(r["transitions"] for r in rows()) >= acked
        info = probe.info()  # one reply: the actor keeps inserting
        assert info["inserted"] == sum(r["transitions"] for r in info["streams"]
                                       if r["actor_id"] == 5)  # nothing stored twice
        kill9(proc)
        time.sleep(1.0)  # the actor now waits for a replay that is gone
        t0 = time.monotonic()
        actor.send_signal(signal.SIGTERM)
        assert actor.wait(15) == 0
        # shutdown_flush_s=1, then the interpreter's exit (seconds on a loaded 2-core box);
        # an actor that waited on the gone replay would not stop at all
        assert time.monotonic() - t0 < 10.0, "SIGTERM took too long"
    finally:
        probe.close()
        for process in (actor, proc):
            if process.poll() is None:
                kill9(process)


def test_log_records_a_snapshot_already_holds_are_not_stored_twice(tmp_path):
    """A crash between a snapshot and the emptying of the log: restoring skips the records
    the snapshot holds, even for chunks without an id (which the ledger cannot catch)."""
    server = ReplayServer(fresh_config(tmp_path))
    server.bind()
    try:
        for k in range(1, 4):
            chunk = synthetic_chunk(np.random.default_rng(k), 100)
            server._handle([b"id", p.encode(p.InsertRequest(k, chunk))])
        server._commit()
        save_snapshot(tmp_path, server.buffer, server.limiter, server.ledger)  # log kept
        chunk = synthetic_chunk(np.random.default_rng(4), 100)
        server._handle([b"id", p.encode(p.InsertRequest(4, chunk))])
        server._commit()
    finally:
        server.close()
    again = _restored(tmp_path)
    try:
        assert again.buffer.size == again.buffer.inserted == 400
    finally:
        again.close()


def test_a_damaged_newest_snapshot_falls_back_to_the_previous_one_and_both_logs(tmp_path):
    """The newest snapshot damaged on restore: the previous snapshot plus the log kept since
    it (rotated at the newest snapshot) and the current log give back every chunk."""
    from colloidnav.services.replay.snapshot import SNAPSHOT_NAME

    server = ReplayServer(fresh_config(tmp_path))
    server.bind()
    try:
        seq = 0
        for _ in range(3):  # chunks, snapshot; chunks, snapshot; chunks
            for _ in range(2):
                seq += 1
                server._handle([b"id", p.encode(p.InsertRequest(seq, stamped(seq, 7, seq)))])
            server._commit()
            if seq < 6:
                server.snapshot()
    finally:
        server.close()
    newest = tmp_path / SNAPSHOT_NAME
    flip_snapshot_byte(newest)
    again = _restored(tmp_path)
    try:
        assert again.buffer.size == 600 and again.buffer.inserted == 600
        assert again.info()["streams"][0]["seq_low"] == 6
    finally:
        again.close()


def test_a_snapshot_that_names_the_goal_target_restores_it_as_goal(tmp_path):
    """Snapshots hold the buffer's fields by name; one written when the chunk's goal was
    called `target` restores with every row."""
    server = ReplayServer(fresh_config(tmp_path))
    server.bind()
    try:
        server._handle([b"id", p.encode(p.InsertRequest(1, stamped(1, 5, 1)))])
        server._commit()
        state = server.buffer.state()
    finally:
        server.close()
    state["target"] = state.pop("goal")
    state["limiter"] = np.array([100, 0], dtype=np.int64)
    np.savez(tmp_path / SNAPSHOT_NAME, **state)
    (tmp_path / WAL_NAME).unlink()
    again = _restored(tmp_path)
    try:
        assert again.buffer.size == 100
        np.testing.assert_array_equal(again.buffer.data["goal"][:100], state["target"])
    finally:
        again.close()


def test_a_log_written_under_protocol_2_is_replayed(tmp_path):
    """Records logged before the chunk's goal was renamed (protocol 2 named it `target`) are
    stored on restore like today's."""
    sent = _logged_server(tmp_path, 2)
    log = tmp_path / WAL_NAME
    records = []
    for inserted, frame in read_log(log, LogReading()):
        body = msgpack.unpackb(frame)
        fields = body["chunk"]["fields"]
        body["chunk"]["fields"] = {("target" if k == "goal" else k): v for k, v in fields.items()}
        records.append((inserted, msgpack.packb({**body, "v": 2})))
    log.unlink()
    wal = WriteAheadLog(tmp_path)
    wal.open()
    for inserted, frame in records:
        wal.append(frame, inserted)
    wal.sync()
    wal.close()
    server = _restored(tmp_path)
    try:
        assert server.buffer.size == 200 and server.ledger.holds(5, 2)
        np.testing.assert_array_equal(server.buffer.data["goal"][:100], sent[0].goal)
    finally:
        server.close()
