"""Restoring the replay: damage in the middle of the write-ahead log is skipped (the records
after it are kept), chunks that do not validate are refused (from the log and from a
snapshot), directories are fsynced after each create and rename of a log or snapshot file,
and failing snapshots are retried with a growing backoff."""

from __future__ import annotations

import logging
import os
import stat
import struct

import numpy as np
import pytest

from colloidnav.common.wire import protocol as p
from colloidnav.services.bench.replay import synthetic_chunk
from colloidnav.services.replay import server as server_module
from colloidnav.services.replay import snapshot as snapshot_module
from colloidnav.services.replay import wal as wal_module
from colloidnav.services.replay.server import ReplayServer, ServerConfig
from colloidnav.services.replay.snapshot import PREVIOUS_NAME, SNAPSHOT_NAME, save_snapshot
from colloidnav.services.replay.wal import WAL_NAME, LogReading, WriteAheadLog, read_log

HEADER = struct.Struct("<4sIQI")


def stamped(stream: int, seq: int, n: int = 100) -> p.TransitionChunk:
    chunk = synthetic_chunk(np.random.default_rng(seq), n)
    chunk.id[:] = np.arange(seq * n, (seq + 1) * n)
    chunk.stream, chunk.seq = stream, seq
    return chunk


def config(folder, **changes) -> ServerConfig:
    return ServerConfig(bind="tcp://127.0.0.1:*", capacity=10_000, snapshot_dir=folder, seed=0,
                        **changes)


def logged(folder, chunks: int) -> list[tuple[int, int]]:
    """A server that logged `chunks` chunks (stream 5, seq 1..) and died without a snapshot;
    the (offset, length) of each record in the log."""
    server = ReplayServer(config(folder))
    server.bind()
    try:
        for seq in range(1, chunks + 1):
            server._handle([b"id", p.encode(p.InsertRequest(seq, stamped(5, seq)))])
        server._commit()
    finally:
        server.close()
    data, records, pos = (folder / WAL_NAME).read_bytes(), [], 0
    while pos < len(data):
        length = HEADER.unpack_from(data, pos)[1] + HEADER.size
        records.append((pos, length))
        pos += length
    return records


def restored(folder) -> ReplayServer:
    server = ReplayServer(config(folder))
    server.restore()
    server.bind()
    return server


def damage(path, offset: int) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= 0xFF
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("where", ["frame", "length", "magic"])
def test_a_damaged_record_in_the_middle_of_the_log_skips_only_that_record(
        tmp_path, caplog, where):
    records = logged(tmp_path, 5)
    start, length = records[2]  # the third of five
    offset = {"frame": start + length // 2, "length": start + 5, "magic": start}[where]
    damage(tmp_path / WAL_NAME, offset)

    reading = LogReading()
    kept = [inserted for inserted, _ in read_log(tmp_path / WAL_NAME, reading)]
    assert kept == [0, 100, 300, 400]
    assert reading.skipped_bytes == length and reading.damaged
    assert reading.skipped_records == 1

    caplog.set_level(logging.INFO, "colloidnav.replay")
    server = restored(tmp_path)
    try:
        assert server.buffer.size == 400
        assert [server.ledger.holds(5, seq) for seq in range(1, 6)] == [
            True, True, False, True, True]  # seq 3 went with the damage
        assert server.metrics.registry.get_sample_value(
            "colloidnav_replay_snapshot_errors_total", {"op": "restore"}) == 1
        lines = [r.getMessage() for r in caplog.records if "skipped" in r.getMessage()]
        assert len(lines) == 1 and f"{length} bytes" in lines[0], lines
    finally:
        server.close()
    again = restored(tmp_path)  # what the damaged log gave was snapshotted at once
    try:
        assert again.buffer.size == 400
    finally:
        again.close()


def test_two_damaged_stretches_are_both_skipped_and_counted(tmp_path):
    records = logged(tmp_path, 6)
    for index in (1, 3):
        start, length = records[index]
        damage(tmp_path / WAL_NAME, start + length // 2)
    reading = LogReading()
    kept = [inserted for inserted, _ in read_log(tmp_path / WAL_NAME, reading)]
    assert kept == [0, 200, 400, 500]
    assert reading.skipped_records == 2
    assert reading.skipped_bytes == records[1][1] + records[3][1]


def test_a_torn_last_record_after_a_damaged_one_still_reads_as_torn(tmp_path):
    records = logged(tmp_path, 3)
    start, length = records[1]
    damage(tmp_path / WAL_NAME, start + length // 2)
    log = tmp_path / WAL_NAME
    log.write_bytes(log.read_bytes()[:-50])
    reading = LogReading()
    assert [i for i, _ in read_log(log, reading)] == [0]
    assert reading.damaged and reading.skipped_bytes == length  # the second record, skipped
    assert reading.torn and reading.good_bytes == records[1][0]  # the third, cut short


def nan_frame(chunk: p.TransitionChunk, rid: int) -> bytes:
    """An insert frame whose chunk's first pose is NaN (a frame no validator let through)."""
    good = chunk.pose.copy()
    frame = p.encode(p.InsertRequest(rid, chunk))
    bad = good.copy()
    bad[0, 0] = np.nan
    assert frame.count(good.tobytes()) == 1
    return frame.replace(good.tobytes(), bad.tobytes())


def test_a_logged_chunk_that_does_not_validate_is_refused_and_the_rest_replayed(tmp_path):
    wal = WriteAheadLog(tmp_path)
    wal.open()
    frames = [p.encode(p.InsertRequest(1, stamped(5, 1))), nan_frame(stamped(5, 2), 2),
              p.encode(p.InsertRequest(3, stamped(5, 3)))]
    for k, frame in enumerate(frames):
        wal.append(frame, 100 * k)
    wal.sync()
    wal.close()
    server = restored(tmp_path)
    try:
        assert server.buffer.size == 200
        assert server.ledger.holds(5, 3) and not server.ledger.holds(5, 2)
        assert np.isfinite(server.buffer.data["pose"][:200]).all()
    finally:
        server.close()


def test_a_snapshot_holding_a_nan_is_refused_on_restore(tmp_path):
    server = ReplayServer(config(tmp_path))
    server.bind()
    try:
        server._handle([b"id", p.encode(p.InsertRequest(1, stamped(5, 1)))])
        server._commit()
        server.snapshot()  # the previous snapshot: whole
        server._handle([b"id", p.encode(p.InsertRequest(2, stamped(5, 2)))])
        server._commit()
        save_snapshot(tmp_path, server.buffer, server.limiter, server.ledger)
    finally:
        server.close()
    newest = tmp_path / SNAPSHOT_NAME
    with np.load(newest) as f:
        state = {k: f[k] for k in f.files}
    state["pose"][150, 1] = np.nan
    with open(newest, "wb") as f:
        np.savez(f, **state)
    again = restored(tmp_path)
    try:
        assert (tmp_path / (SNAPSHOT_NAME + ".bad")).exists()
        assert np.isfinite(again.buffer.data["pose"][: again.buffer.size]).all()
        assert again.buffer.size == 200  # the previous snapshot and the logs hold them all
    finally:
        again.close()
    assert (tmp_path / PREVIOUS_NAME).exists()


def test_a_snapshot_with_an_action_out_of_range_is_refused(tmp_path):
    from colloidnav.services.replay.buffer import ReplayBuffer
    from colloidnav.services.replay.rate_limiter import SampleToInsertRatio
    from colloidnav.services.replay.snapshot import SnapshotError, read_snapshot

    buffer = ReplayBuffer(1000)
    buffer.insert(stamped(5, 1))
    limiter = SampleToInsertRatio(0, 1, 1.0)
    path = save_snapshot(tmp_path, buffer, limiter)
    with np.load(path) as f:
        state = {k: f[k] for k in f.files}
    state["action"][3] = 7
    with open(path, "wb") as f:
        np.savez(f, **state)
    skipped: list = []
    assert snapshot_module.load_snapshot(tmp_path, ReplayBuffer(1000), limiter, skipped) == 0
    assert skipped and "action" in skipped[0][1]
    with pytest.raises(SnapshotError):
        read_snapshot(tmp_path / (SNAPSHOT_NAME + ".bad"))  # read_snapshot checks values too


# ------------------------------------------------------------ directory fsyncs


def directory_fsyncs(monkeypatch) -> list[str]:
    """Directories fsynced from now on (by the log's and the snapshot's os.fsync)."""
    real, seen = os.fsync, []

    def fsync(fd: int) -> None:
        if stat.S_ISDIR(os.fstat(fd).st_mode):
            seen.append(os.readlink(f"/proc/self/fd/{fd}"))
        real(fd)

    monkeypatch.setattr(wal_module.os, "fsync", fsync)
    return seen


def test_creating_a_log_fsyncs_its_directory(tmp_path, monkeypatch):
    seen = directory_fsyncs(monkeypatch)
    wal = WriteAheadLog(tmp_path)
    wal.open()
    wal.close()
    assert seen == [str(tmp_path.resolve())]
    seen.clear()
    wal.open()  # reopening an existing log creates nothing
    wal.close()
    assert seen == []


def test_setting_a_damaged_snapshot_aside_fsyncs_its_directory(tmp_path, monkeypatch):
    from colloidnav.services.replay.buffer import ReplayBuffer
    from colloidnav.services.replay.rate_limiter import SampleToInsertRatio

    (tmp_path / SNAPSHOT_NAME).write_bytes(b"not a snapshot")
    seen = directory_fsyncs(monkeypatch)
    limiter = SampleToInsertRatio(0, 1, 1.0)
    assert snapshot_module.load_snapshot(tmp_path, ReplayBuffer(1000), limiter) == 0
    assert (tmp_path / (SNAPSHOT_NAME + ".bad")).exists()
    assert seen == [str(tmp_path.resolve())]


# ------------------------------------------------------------ snapshot retries


def test_the_snapshot_retry_backoff_doubles_up_to_its_cap_and_resets_on_success():
    from colloidnav.services.replay.snapshot import RetryBackoff

    backoff = RetryBackoff(first_s=1.0, longest_s=10.0)
    assert backoff.ready(0.0)
    waits = [backoff.failed(100.0) for _ in range(6)]
    assert waits == [1.0, 2.0, 4.0, 8.0, 10.0, 10.0]
    assert not backoff.ready(109.9) and backoff.ready(110.0)
    backoff.succeeded()
    assert backoff.ready(0.0) and backoff.failed(200.0) == 1.0


def test_a_failing_snapshot_is_retried_ever_less_often(tmp_path, monkeypatch):
    """A log past wal_max_mb asks for a snapshot at every housekeeping turn (once a second);
    with the disk refusing, the tries spread out: 1, 2, 4, ... seconds apart."""
    attempts: list[float] = []
    clock = [1000.0]

    def refuse(*_args, **_kwargs):
        attempts.append(clock[0])
        raise OSError(28, "No space left on device")

    server = ReplayServer(config(tmp_path, snapshot_interval_s=0, wal_max_mb=1e-6))
    server.bind()
    try:
        server._handle([b"id", p.encode(p.InsertRequest(1, stamped(5, 1)))])
        server._commit()
        monkeypatch.setattr(server_module, "save_snapshot", refuse)
        monkeypatch.setattr(server_module.time, "monotonic", lambda: clock[0])
        for _ in range(40):  # 40 housekeeping turns, one second apart
            server._housekeeping(clock[0])
            clock[0] += 1.0
        gaps = np.diff(attempts).tolist()
        assert gaps == [1.0, 2.0, 4.0, 8.0, 16.0], attempts
        monkeypatch.setattr(server_module, "save_snapshot", save_snapshot)
        while clock[0] < attempts[-1] + 32:  # before the next try falls due
            server._housekeeping(clock[0])
            clock[0] += 1.0
            assert server.last_snapshot_inserted == 0
        server._housekeeping(clock[0])
        assert server.last_snapshot_inserted == server.buffer.inserted  # it got through
        assert server._snapshot_retry.wait_s == 0  # and the backoff starts over
    finally:
        server.close()


def test_a_logged_chunk_comes_back_under_the_key_that_sent_it(tmp_path):
    """After a crash, a chunk restored from the log is held under its sender: another
    actor's chunk with the same (stream, seq) is still stored, not taken for a duplicate."""
    wal = WriteAheadLog(tmp_path)
    wal.open()
    wal.append(p.encode(p.InsertRequest(1, stamped(5, 1))), 0, sender="actor-2")
    wal.append(p.encode(p.InsertRequest(2, stamped(5, 2))), 100)  # no key of its own
    wal.sync()
    wal.close()
    assert [i for i, _ in read_log(tmp_path / WAL_NAME, LogReading())] == [0, 100]
    server = restored(tmp_path)
    try:
        assert server.buffer.size == 200
        assert server.ledger.holds(5, 1, "actor-2") and server.ledger.holds(5, 2)
        assert server._store(stamped(5, 1), "actor-1")  # the victim's own chunk is stored
        assert server.buffer.size == 300
    finally:
        server.close()
