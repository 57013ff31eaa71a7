"""The replay server: one ZeroMQ ROUTER socket, one single-threaded event loop.

Requests that the rate limiter holds back wait in queues and are answered later (the
delayed insert acknowledgement is the actors' credit); the loop itself never blocks on them.
How requests are taken in, refused and held back: `services.replay.dispatch`; the settings
and their defaults: `services.replay.server_config`.

Delivery is at least once, stored once: a chunk whose id (sender, stream, seq) the chunk
ledger holds is acknowledged but not stored again (the sender: the name of the key that sent
it, "" without keys; see `chunk_ledger`). With a snapshot folder and `wal` on, a stored chunk is
logged first and acknowledged after the fsync that covers it (`wal.GroupCommit`); restoring
reads the newest good snapshot, then the logs.

A failed fsync acknowledges nothing it should have covered. The chunks whose records it left
in doubt stay stored in memory (the ring buffer cannot take a chunk back out), and the ledger
keeps their ids, so nothing is stored twice; each held acknowledgement is answered queue_full
instead, and the chunk's id goes into `_unlogged`. The sender resends it after its backoff;
the resend is a duplicate, and for an id in `_unlogged` it is logged again (under its
original `inserted` count) and acknowledged only after the fsync that covers that new record;
then the id leaves `_unlogged`. So every acknowledged chunk has a record a good fsync made
durable, or was acknowledged as a duplicate only once it had one (or two snapshots since
held it: then `_unlogged` forgets it). The log the fsync failed on is set aside at once and
a new log started (`wal.WriteAheadLog.replace_failed`). Chunks without an id (seq 0) cannot
be recognised when resent and are stored again, as every resend of them is.
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
import time
from collections import deque
from collections.abc import Iterator
from typing import cast

import zmq

from colloidnav.common.wire import keys as k
from colloidnav.common.wire import protocol as p
from colloidnav.common.wire.zap import revive_dead
from colloidnav.services.replay.buffer import ReplayBuffer
from colloidnav.services.replay.chunk_ledger import ChunkLedger
from colloidnav.services.replay.dispatch import RequestBuckets, RequestDispatch
from colloidnav.services.replay.metrics import ReplayMetrics
from colloidnav.services.replay.rate_limiter import SampleToInsertRatio
from colloidnav.services.replay.server_config import ServerConfig
from colloidnav.services.replay.snapshot import RetryBackoff, load_snapshot, save_snapshot
from colloidnav.services.replay.wal import (
    GroupCommit,
    HeldAck,
    LogReading,
    WriteAheadLog,
    replay_log,
)

log = logging.getLogger("colloidnav.replay")

CLIENT_SEEN_S = 60.0
"""A client counts as connected if it sent an insert (actor) or sample (learner) this recently."""


class ReplayServer(RequestDispatch):
    """Storage, serving, durability and housekeeping; requests come in through
    `RequestDispatch` (services.replay.dispatch)."""

    def __init__(self, config: ServerConfig, metrics: ReplayMetrics | None = None) -> None:
        self.config = config
        self.metrics = metrics or ReplayMetrics()
        # A fresh random id per process: clients that see it change know that requests they
        # sent to the previous process will never be answered.
        self.instance = int.from_bytes(os.urandom(7), "little")
        self.buffer = ReplayBuffer(
            config.capacity, width=config.width, sampling=config.sampling, seed=config.seed
        )
        self.limiter = SampleToInsertRatio(
            config.samples_per_insert, config.min_size, config.ratio_tolerance
        )
        self.metrics.capacity.set(config.capacity)
        self.ledger = ChunkLedger()
        self.wal = (
            WriteAheadLog(config.snapshot_dir)
            if config.wal and config.snapshot_dir is not None else None
        )
        self._group = GroupCommit(self.wal, config.wal_fsync_ms)
        self._unlogged: dict[tuple[str, int, int], list[int]] = {}
        """Stored chunks whose log record no good fsync covers: id -> [inserted count before
        it, snapshots taken since]."""
        self._snapshot_retry = RetryBackoff()
        self.duplicates = 0
        self._pending_inserts: deque[tuple[bytes, p.InsertRequest, float, bytes, str]] = deque()
        self._pending_samples: deque[tuple[bytes, p.SampleRequest, float]] = deque()
        self._pending_bytes = 0
        self._actors: dict[bytes, float] = {}
        self._learners: dict[bytes, float] = {}
        self._heartbeats: dict[str, tuple[float, p.Heartbeat]] = {}
        self._request_buckets = RequestBuckets(config.max_clients)
        self._rejected_logged: set[str] = set()
        self._forbidden_logged: set[tuple[str, str]] = set()
        self._refusals = k.RateLimitedLog()
        self._admission: k.Admission | None = None
        """Whether a sender's key is still admitted (None: a plain server)."""
        self._revoked_logged: set[str] = set()
        self._stop = False
        self.last_snapshot_time = 0.0
        self.last_snapshot_inserted = 0
        self._ctx: zmq.Context = zmq.Context.instance()
        self._sock: zmq.Socket | None = None
        self.endpoint = ""

    # ------------------------------------------------------------ lifecycle

    def restore(self) -> int:
        """Load the newest good snapshot, then the write-ahead log; open the log."""
        if self.config.snapshot_dir is None:
            return 0
        skipped: list = []
        n = load_snapshot(
            self.config.snapshot_dir, self.buffer, self.limiter, skipped, ledger=self.ledger
        )
        if skipped:
            self.metrics.snapshot_errors.labels(op="restore").inc(len(skipped))
        if n:
            log.info("restored transitions=%d from %s", n, self.config.snapshot_dir)
            self.last_snapshot_inserted = self.buffer.inserted
        if self.wal is not None:
            self._replay_log(self.wal)
        self.metrics.size.set(self.buffer.size)
        return self.buffer.size

    def _replay_log(self, wal: WriteAheadLog) -> None:
        """Store the logs' chunks that the snapshot lacks (the previous generation, then the
        current one: the previous matters when the newest snapshot was damaged and the one
        before it restored), each record compared with the snapshot's count; skip damaged
        records (counted, one line per file), cut what follows the last whole record of the
        current log, and snapshot at once when a damaged log gave chunks."""
        chunks = transitions = 0
        damaged = False
        skip_below = self.buffer.inserted  # the snapshot's: what it holds
        for path, limit in wal.paths():
            reading = LogReading()
            got = replay_log(path, reading, skip_below, self._store, self.config.width, limit)
            chunks, transitions = chunks + got[0], transitions + got[1]
            if reading.damaged:
                damaged = True
                self.metrics.snapshot_errors.labels(op="restore").inc()
                log.error("write-ahead log %s damaged: %s; replayed %d chunks around it",
                          path.name, reading.summary(), got[0])
            if path == wal.path:
                if reading.torn:
                    log.warning("write-ahead log ends in a torn record (a crash mid-append); cut")
                wal.open(reading.good_bytes if wal.path.exists() else None)
        if chunks:
            log.info("replayed write-ahead log chunks=%d transitions=%d", chunks, transitions)
        if damaged and chunks:
            self.snapshot()  # a fresh file for what the damaged log gave

    def bind(self) -> str:
        sock = self._ctx.socket(zmq.ROUTER)
        sock.setsockopt(zmq.LINGER, 0)
        # zmq drops the connection of a peer that sends more; below it we count "oversized".
        sock.setsockopt(zmq.MAXMSGSIZE, 4 * self.config.max_frame_bytes)
        sock.setsockopt(zmq.RCVHWM, 10_000)
        sock.setsockopt(zmq.SNDHWM, 10_000)
        self._admission = k.secure_server(sock, self.config.keys, self._refused)
        sock.bind(self.config.bind)
        self._sock = sock
        self.endpoint = sock.getsockopt_string(zmq.LAST_ENDPOINT)
        log.info(
            "listening endpoint=%s capacity=%d storage_mb=%.0f keys=%s",
            self.endpoint,
            self.config.capacity,
            self.buffer.nbytes / 1e6,
            "curve" if self.config.keys else "none",
        )
        return self.endpoint

    def request_stop(self) -> None:
        """Safe from a signal handler: the loop stops at its next turn and snapshots."""
        self._stop = True

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close(0)
            self._sock = None
        if self.wal is not None:
            self.wal.close()

    def serve(self, should_stop: object = None) -> None:
        """Run until request_stop() (or `should_stop()` returns True); snapshot on the way out."""
        assert self._sock is not None, "bind() first"
        poller = zmq.Poller()
        poller.register(self._sock, zmq.POLLIN)
        self.last_snapshot_time = time.monotonic()
        next_housekeeping = 0.0
        while not self._stop and not (callable(should_stop) and should_stop()):
            drained = True
            if poller.poll(self._group.wait_ms(100)):
                drained = self._receive_burst()
            self._drain_pending()
            if self._group.due(drained):
                self._commit()
            now = time.monotonic()
            if now >= next_housekeeping:
                self._housekeeping(now)
                next_housekeeping = now + 1.0
        self._commit()
        if self.config.snapshot_dir is not None:
            self.snapshot()
        log.info("stopped size=%d inserted=%d", self.buffer.size, self.buffer.inserted)

    # ------------------------------------------------------------ serving

    def _store(self, chunk: p.TransitionChunk, sender: str = "") -> bool:
        """Into the buffer and the ledger, unless its id is held already (then False)."""
        if self.ledger.holds(chunk.stream, chunk.seq, sender):
            return False
        self.buffer.insert(chunk)
        self.ledger.add(chunk.stream, chunk.seq, chunk.n, int(chunk.actor_id[0]), sender)
        return True

    def _insert(
        self, identity: bytes, req: p.InsertRequest, frame: bytes, sender: str = ""
    ) -> None:
        t0 = time.perf_counter()
        chunk = req.chunk
        if self.ledger.holds(chunk.stream, chunk.seq, sender):  # waited behind its twin
            self._duplicate(identity, req, sender)
            return
        inserted_before = self.buffer.inserted
        if self.wal is not None and not self._log(identity, req, frame, inserted_before, sender):
            return
        self._store(chunk, sender)
        self.limiter.inserted(chunk.n)
        self._ack(identity, req, inserted_before if self.wal is not None else None, sender)
        self.metrics.insert_latency.observe(time.perf_counter() - t0)
        self.metrics.inserts.inc(chunk.n)

    def _log(self, identity: bytes, req: p.InsertRequest, frame: bytes, before: int,
             sender: str = "") -> bool:
        """Append the insert's record; False (answered queue_full) if the disk refuses."""
        assert self.wal is not None
        try:
            self.wal.append(frame, before, sender)
        except OSError as exc:  # a full disk: not stored, the sender retries later
            self.metrics.snapshot_errors.labels(op="wal").inc()
            log.error("write-ahead log append failed error=%s", exc)
            self._error(identity, req.rid, "queue_full", "cannot log it")
            return False
        return True

    def _duplicate(self, identity: bytes, req: p.InsertRequest, sender: str = "") -> None:
        """A chunk id held already: acknowledged (so the sender stops resending), not stored.
        One whose record no good fsync covers (`_unlogged`) is logged again first."""
        self.duplicates += 1
        self.metrics.duplicates.inc()
        unlogged = self._unlogged.get((sender, req.chunk.stream, req.chunk.seq))
        if unlogged is None:
            self._ack(identity, req, None)
        elif self._log(identity, req, p.encode(req), unlogged[0], sender):
            self._ack(identity, req, unlogged[0], sender)

    def _ack(
        self, identity: bytes, req: p.InsertRequest, logged: int | None, sender: str = ""
    ) -> None:
        """Send now, or after the fsync that covers what came before it; `logged`: the
        inserted count of the record this insert appended, if it appended one."""
        payload = p.encode(p.Ack(req.rid, req.chunk.n, self.buffer.size, self.instance))
        key = (sender, req.chunk.stream, req.chunk.seq)
        # The log keeps the chunk id opaque (it hands it back to `_commit`); ours names the
        # sender too.
        ack = HeldAck(identity, req.rid, payload,
                      None if logged is None or key[2] == 0
                      else (cast("tuple[int, int]", key), logged))
        if not self._group.hold(ack):
            self._send(identity, payload)

    def _commit(self) -> None:
        """fsync the log, then send the acknowledgements it covers; if it failed, refuse them
        (queue_full, so that their senders resend) and start a new log."""
        t0 = time.perf_counter()
        synced = self.wal is not None and self.wal.unsynced > 0
        held, error = self._group.commit()
        if synced:
            self.metrics.wal_sync_latency.observe(time.perf_counter() - t0)
        if error is None:
            for ack in held:
                if ack.logged is not None:
                    self._unlogged.pop(cast("tuple[str, int, int]", ack.logged[0]), None)
                self._send(ack.identity, ack.payload)
            return
        self.metrics.snapshot_errors.labels(op="wal").inc()
        for ack in held:
            if ack.logged is not None:
                self._unlogged.setdefault(cast("tuple[str, int, int]", ack.logged[0]),
                                          [ack.logged[1], 0])
            self._error(ack.identity, ack.rid, "queue_full", "not durable yet: resend it")
        log.error("write-ahead log fsync failed error=%s; %d acknowledgements refused as "
                  "queue_full", error, len(held))
        self._replace_failed_log()

    def _replace_failed_log(self) -> None:
        """Set the log a failed fsync left in doubt aside and start a new one."""
        assert self.wal is not None
        if self.wal.failed is None:
            return
        try:
            segment = self.wal.replace_failed()
        except OSError as exc:  # the next append tries again (and is refused while it fails)
            log.error("could not start a new write-ahead log error=%s", exc)
            return
        log.error("write-ahead log set aside as %s (read back to its last good fsync); "
                  "a new log started", segment.name)

    def _sample(self, identity: bytes, req: p.SampleRequest) -> None:
        t0 = time.perf_counter()
        batch = self.buffer.sample(req.batch_size)
        self.limiter.sampled(req.batch_size)
        packed = p.PackedBatch(batch, self.buffer.width)
        self._send(identity, p.encode(p.BatchReply(req.rid, packed, self.instance)))
        self.metrics.sample_latency.observe(time.perf_counter() - t0)
        self.metrics.samples.inc(req.batch_size)
        self.metrics.relabelled.inc(int(batch["relabelled"].sum()))

    def _drain_pending(self) -> None:
        """Serve held-back requests while the rate limiter lets them through."""
        progress = True
        while progress:
            progress = False
            while self._pending_inserts and self.limiter.can_insert(self.buffer.size):
                identity, insert, since, frame, sender = self._pending_inserts.popleft()
                self._pending_bytes -= len(frame)
                self.metrics.blocked.labels(op="insert").inc(time.monotonic() - since)
                self._insert(identity, insert, frame, sender)
                progress = True
            while self._pending_samples and self.limiter.can_sample(self.buffer.size):
                identity, sample, since = self._pending_samples.popleft()
                self.metrics.blocked.labels(op="sample").inc(time.monotonic() - since)
                self._sample(identity, sample)
                progress = True

    # ------------------------------------------------------------ housekeeping

    def _housekeeping(self, now: float) -> None:
        m = self.metrics
        m.zap_restarts.inc(len(revive_dead()))
        m.size.set(self.buffer.size)
        m.pending.labels(op="insert").set(len(self._pending_inserts))
        m.pending.labels(op="sample").set(len(self._pending_samples))
        m.wal_bytes.set(self.wal.bytes if self.wal is not None else 0)
        for clients, gauge in ((self._actors, m.actors), (self._learners, m.learners)):
            for identity in [i for i, t in clients.items() if now - t > CLIENT_SEEN_S]:
                del clients[identity]
            gauge.set(len(clients))
        for sender in [s for s, (t, _) in self._heartbeats.items() if now - t > CLIENT_SEEN_S]:
            del self._heartbeats[sender]
        interval = self.config.snapshot_interval_s
        due = interval > 0 and now - self.last_snapshot_time >= interval
        if self.wal is not None and self.wal.bytes >= self.config.wal_max_bytes:
            due = True
        if (
            self.config.snapshot_dir is not None
            and due
            and self.buffer.inserted != self.last_snapshot_inserted
            and self._snapshot_retry.ready(now)
        ):
            self._commit()
            self.snapshot()

    def snapshot(self) -> None:
        """Write a snapshot to the snapshot dir (none without one). A failed one is retried
        by housekeeping after a backoff that doubles with each failure (`RetryBackoff`)."""
        directory = self.config.snapshot_dir
        if directory is None:
            return
        t0 = time.monotonic()
        try:
            path = save_snapshot(directory, self.buffer, self.limiter, self.ledger)
        except OSError as exc:  # a full disk must not take the buffer down with it
            self.metrics.snapshot_errors.labels(op="write").inc()
            wait = self._snapshot_retry.failed(time.monotonic())
            log.error("snapshot failed (next try in %.0f s at the earliest) error=%s",
                      max(wait, self.config.snapshot_interval_s), exc)
            self.last_snapshot_time = time.monotonic()
            return
        self._snapshot_retry.succeeded()
        seconds = time.monotonic() - t0
        self.last_snapshot_time = time.monotonic()
        self.last_snapshot_inserted = self.buffer.inserted
        for key in [key for key, entry in self._unlogged.items() if entry[1] >= 1]:
            del self._unlogged[key]  # held by this snapshot and the one before
        for entry in self._unlogged.values():
            entry[1] += 1
        if self.wal is not None:
            try:
                self.wal.rotate()  # the snapshot holds every chunk logged so far
            except OSError as exc:  # the log stays; restoring skips what the snapshot holds
                log.error("could not rotate the write-ahead log error=%s", exc)
        self.metrics.snapshot_seconds.set(seconds)
        log.info("snapshot transitions=%d seconds=%.2f path=%s", self.buffer.size, seconds, path)

    def info(self, role: str | None = None) -> dict:
        """The server's state; the streams (their ids, senders and marks) only for the
        learner's role, or `role` None (a plain server, or a caller in this process)."""
        b, lim = self.buffer, self.limiter
        info = {
            "size": b.size,
            "capacity": b.capacity,
            "width": b.width,
            "inserted": b.inserted,
            "limiter_inserts": lim.inserts,
            "limiter_samples": lim.samples,
            "can_insert": lim.can_insert(b.size),
            "can_sample": lim.can_sample(b.size),
            "pending_inserts": len(self._pending_inserts),
            "pending_samples": len(self._pending_samples),
            "episodes": len(b.episodes),
            "prioritized": b.sampling.prioritized,
            "priority_exponent": b.sampling.priority_exponent,
            "importance_exponent": b.sampling.importance_exponent,
            "her_k": b.sampling.her_k,
            "n_step": b.sampling.n_step,
            "snapshot_inserted": self.last_snapshot_inserted,
            "protocol_version": p.PROTOCOL_VERSION,
            "wal": self.wal is not None,
            "wal_bytes": self.wal.bytes if self.wal is not None else 0,
            "duplicate_chunks": self.duplicates,
            "actors": self._heard_from("actor"),
        }
        if role is None or role == "learner":
            info["streams"] = self.ledger.rows()
        return info

    def _heard_from(self, role: str) -> list[dict]:
        """Senders of recent heartbeats of one role, with their last stats."""
        now = time.monotonic()
        return [
            {
                "sender": hb.sender,
                "age_s": now - t,
                "metrics_address": hb.metrics_address,
                **{k: v for k, v in list(hb.stats.items())[:32]},
            }
            for t, hb in list(self._heartbeats.values())[:1000]
            if hb.role == role
        ]


@contextlib.contextmanager
def serve_in_thread(config: ServerConfig) -> Iterator[ReplayServer]:
    """Run a server in a daemon thread (tests, single-process tools); stops on exit."""
    server = ReplayServer(config)
    server.bind()
    stop = threading.Event()
    thread = threading.Thread(target=server.serve, args=(stop.is_set,), daemon=True)
    thread.start()
    try:
        yield server
    finally:
        stop.set()
        thread.join(10)
        server.close()
