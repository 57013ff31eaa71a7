"""A failed fsync of the replay's write-ahead log: the inserts it should have made durable are
refused as queue_full (never acknowledged), the log moves to a fresh file, and their resends
are acknowledged once a later fsync covers them, then survive a restart, each stored once."""

from __future__ import annotations

import errno
import os

import numpy as np

from colloidnav.common.wire import protocol as p
from colloidnav.services.bench.replay import synthetic_chunk
from colloidnav.services.replay import wal as wal_module
from colloidnav.services.replay.server import ReplayServer, ServerConfig
from colloidnav.services.replay.wal import WAL_NAME


def stamped(stream: int, seq: int, n: int = 100) -> p.TransitionChunk:
    chunk = synthetic_chunk(np.random.default_rng(seq), n)
    chunk.id[:] = np.arange(seq * n, (seq + 1) * n)
    chunk.stream, chunk.seq = stream, seq
    return chunk


def config(folder) -> ServerConfig:
    return ServerConfig(bind="tcp://127.0.0.1:*", capacity=10_000, snapshot_dir=folder, seed=0,
                        snapshot_interval_s=0)


class Replies:
    """Stands in for the server's socket: what it answered, by request id."""

    def __init__(self, server: ReplayServer) -> None:
        self.got: list[p.Message] = []
        server._send = lambda identity, payload: self.got.append(p.decode_message(payload))

    def take(self) -> dict[int, p.Message]:
        out = {m.rid: m for m in self.got}
        self.got.clear()
        return out


def server_at(folder) -> tuple[ReplayServer, Replies]:
    server = ReplayServer(config(folder))
    server.restore()
    server.bind()
    return server, Replies(server)


def insert(server: ReplayServer, chunks: list[p.TransitionChunk]) -> None:
    for chunk in chunks:
        server._handle([b"actor", p.encode(p.InsertRequest(chunk.seq, chunk))])
    server._commit()


def fail_next_fdatasync(monkeypatch) -> list[int]:
    """The next fdatasync of the write-ahead log fails with EIO; the calls it saw."""
    real, calls = os.fdatasync, []

    def fdatasync(fd: int) -> None:
        calls.append(fd)
        if len(calls) == 1:
            raise OSError(errno.EIO, "injected fsync failure")
        real(fd)

    monkeypatch.setattr(wal_module.os, "fdatasync", fdatasync)
    return calls


def test_inserts_whose_fsync_failed_get_queue_full_and_their_resends_are_kept(
        tmp_path, monkeypatch):
    server, replies = server_at(tmp_path)
    try:
        insert(server, [stamped(5, 1)])
        assert isinstance(replies.take()[1], p.Ack)
        failed_inode = os.stat(tmp_path / WAL_NAME).st_ino

        calls = fail_next_fdatasync(monkeypatch)
        insert(server, [stamped(5, 2), stamped(5, 3)])
        answered = replies.take()
        assert calls, "the commit did not fsync"
        assert sorted(answered) == [2, 3]
        for rid in (2, 3):  # refused, so that the sender resends: never acknowledged
            assert isinstance(answered[rid], p.ErrorReply), answered[rid]
            assert answered[rid].reason == "queue_full"
        assert server.metrics.registry.get_sample_value(
            "colloidnav_replay_snapshot_errors_total", {"op": "wal"}) == 1
        # later records go to a fresh file, not through the descriptor whose pages failed
        assert os.stat(tmp_path / WAL_NAME).st_ino != failed_inode
        assert len(list(tmp_path.glob("replay-wal.s*.log"))) == 1

        insert(server, [stamped(5, 2), stamped(5, 3)])  # the sender's resends
        answered = replies.take()
        assert [type(answered[rid]) for rid in (2, 3)] == [p.Ack, p.Ack]
        assert len(calls) == 2  # acknowledged after a second, successful fsync
        assert server.buffer.size == server.buffer.inserted == 300  # each stored once
    finally:
        server.close()  # no snapshot: the restart reads the logs alone

    again, _ = server_at(tmp_path)
    try:
        assert again.buffer.size == again.buffer.inserted == 300
        assert all(again.ledger.holds(5, seq) for seq in (1, 2, 3))
    finally:
        again.close()


def test_after_a_failed_fsync_and_a_restart_the_resends_are_stored_again(tmp_path, monkeypatch):
    """The failed file's records past its last good fsync are not trusted on restore (the
    page cache may hold what the disk lost): the restarted replay lacks them and stores the
    resends."""
    server, replies = server_at(tmp_path)
    try:
        insert(server, [stamped(5, 1)])
        fail_next_fdatasync(monkeypatch)
        insert(server, [stamped(5, 2)])
        assert isinstance(replies.take()[2], p.ErrorReply)
    finally:
        server.close()
    again, replies = server_at(tmp_path)
    try:
        assert again.buffer.size == 100 and not again.ledger.holds(5, 2)
        insert(again, [stamped(5, 2)])
        assert isinstance(replies.take()[2], p.Ack)
        assert again.buffer.size == 200
    finally:
        again.close()
    third, _ = server_at(tmp_path)
    try:
        assert third.buffer.size == third.buffer.inserted == 200
    finally:
        third.close()


def test_a_resend_of_an_unsynced_chunk_after_a_snapshot_is_logged_again(tmp_path, monkeypatch):
    """A snapshot between the failed fsync and the resend holds the chunk; the resend is still
    logged before it is acknowledged, so the previous snapshot plus the logs (the fallback
    when the newest snapshot is found damaged) hold it too."""
    from colloidnav.services.replay.snapshot import SNAPSHOT_NAME

    from conftest import flip_snapshot_byte

    server, replies = server_at(tmp_path)
    try:
        insert(server, [stamped(5, 1)])
        server.snapshot()
        fail_next_fdatasync(monkeypatch)
        insert(server, [stamped(5, 2)])
        assert isinstance(replies.take()[2], p.ErrorReply)
        server.snapshot()
        insert(server, [stamped(5, 2)])
        assert isinstance(replies.take()[2], p.Ack)
    finally:
        server.close()
    flip_snapshot_byte(tmp_path / SNAPSHOT_NAME)
    again, _ = server_at(tmp_path)
    try:
        assert again.buffer.size == 200 and again.ledger.holds(5, 2)
    finally:
        again.close()


def test_a_duplicate_held_behind_a_failed_fsync_is_refused_too(tmp_path, monkeypatch):
    """Acknowledgements held for the failed fsync (a resend of a stored chunk among them) are
    all refused as queue_full; resent, the stored one is acknowledged without storing it."""
    server, replies = server_at(tmp_path)
    try:
        insert(server, [stamped(5, 1)])
        replies.take()
        fail_next_fdatasync(monkeypatch)
        chunks = [stamped(5, 2), stamped(5, 1)]
        for rid, chunk in zip((20, 21), chunks, strict=True):
            server._handle([b"actor", p.encode(p.InsertRequest(rid, chunk))])
        server._commit()
        answered = replies.take()
        assert all(isinstance(answered[r], p.ErrorReply) for r in (20, 21))
        for rid, chunk in zip((20, 21), chunks, strict=True):
            server._handle([b"actor", p.encode(p.InsertRequest(rid, chunk))])
        server._commit()
        answered = replies.take()
        assert all(isinstance(answered[r], p.Ack) for r in (20, 21))
        assert server.buffer.size == 200
    finally:
        server.close()


def test_while_no_new_log_can_be_started_inserts_are_refused(tmp_path, monkeypatch):
    """The failed log cannot be set aside at first (the rename fails): the next insert is
    refused as queue_full, not appended through the failed descriptor; once the rename
    works, inserts are logged in a new file and acknowledged."""
    server, replies = server_at(tmp_path)
    real_replace, refusals = os.replace, [2]

    def replace(src, dst) -> None:
        if refusals[0] > 0:
            refusals[0] -= 1
            raise OSError(errno.EIO, "injected rename failure")
        real_replace(src, dst)

    try:
        insert(server, [stamped(5, 1)])
        fail_next_fdatasync(monkeypatch)
        monkeypatch.setattr(wal_module.os, "replace", replace)
        insert(server, [stamped(5, 2)])  # its fsync fails, then the first rename
        assert isinstance(replies.take()[2], p.ErrorReply)
        insert(server, [stamped(5, 3)])  # the second rename fails: not logged, not stored
        answered = replies.take()[3]
        assert isinstance(answered, p.ErrorReply) and answered.reason == "queue_full"
        assert not server.ledger.holds(5, 3)
        insert(server, [stamped(5, 3), stamped(5, 2)])
        answered = replies.take()
        assert [type(answered[rid]) for rid in (2, 3)] == [p.Ack, p.Ack]
        assert len(list(tmp_path.glob("replay-wal.s*.log"))) == 1
    finally:
        server.close()
    again, _ = server_at(tmp_path)
    try:
        assert again.buffer.size == 300
    finally:
        again.close()
