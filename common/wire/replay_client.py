"""The replay client that actors and learners use (one ZeroMQ DEALER socket).

Flow control: at most `max_in_flight` insert chunks are unacknowledged; the server delays
acknowledgements while its rate limiter holds inserts back, so `insert` then waits. Sampling
keeps `prefetch` requests in flight so the next batch is usually ready on arrival.

Delivery is at least once: the client stamps each chunk with its identity (this client's
random `stream` id, `seq` counting from 1) and keeps the encoded request until the server
acknowledges it. After a reconnect (silence or a restarted server) it resends every
unacknowledged chunk in order, and a chunk refused as queue_full (the server's
backpressure) is resent after a backoff (50 ms doubling to 2 s); the server stores each
chunk id once and acknowledges repeats.

Liveness: while requests are outstanding, the client pings the server after timeout_s / 2 of
silence and, after timeout_s of silence, recreates its socket (dropping the sample requests
in flight, resending the inserts) and raises `ReplayUnavailable`. A server that answers pings
but holds requests back (backpressure) keeps the client waiting, unless the call was given
`max_wait_s` (then `ReplayTimeout`); waits are polled in slices of at most 0.2 s.
A client object is for one thread; `PrefetchingSampler` runs one in a background thread.
"""

from __future__ import annotations

import copy
import itertools
import logging
import os
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import cast

import numpy as np
import zmq

from colloidnav.common.wire import protocol as p
from colloidnav.common.wire.keys import ClientKeys, secure_client
from colloidnav.common.wire.protocol import SampleBatch, TransitionChunk

log = logging.getLogger("colloidnav.replay_client")


class ReplayUnavailable(ConnectionError):
    """The replay server did not answer within the timeout."""


class ReplayTimeout(TimeoutError):
    """The server is alive but did not serve the request within max_wait_s (rate limited)."""


class ReplayError(RuntimeError):
    """The server refused a request (the reason is its rejection reason)."""

    reason: str = ""
    """The rejection reason (one of `common.wire.protocol.REASONS`), when known."""


BACKOFF_S = (0.05, 2.0)
"""First and longest wait before resending a chunk the server refused as queue_full."""
POLL_SLICE_S = 0.2
"""Longest single poll: a wait notices `max_wait_s` and signals this often."""


@dataclass
class _Unacked:
    """An insert the server has not acknowledged: its encoded request, kept for resending."""

    frame: bytes
    n: int
    due: float | None = None
    """When to (re)send it; None: sent on the current socket, awaiting the reply."""


class ReplayClient:
    def __init__(
        self,
        address: str,
        *,
        timeout_s: float = 10.0,
        max_in_flight: int = 4,
        prefetch: int = 2,
        stream: int | None = None,
        keys: ClientKeys | None = None,
    ) -> None:
        self.address = address
        self.keys = keys
        """CURVE keys of this client's role (common.wire.keys); None: plain."""
        self.timeout_s = timeout_s
        self.max_in_flight = max(1, max_in_flight)
        self.prefetch = max(1, prefetch)
        self.stream = int.from_bytes(os.urandom(8), "little") if stream is None else stream
        """This client's chunk stream id (with seq, each chunk's identity at the server)."""
        self._seq = 0
        self._ctx: zmq.Context = zmq.Context.instance()
        self._rids = itertools.count(1)
        self._sock: zmq.Socket | None = None
        self._inserts: dict[int, _Unacked] = {}  # rid -> chunk, in the order sent
        self._backoff = BACKOFF_S[0]
        self._samples: dict[int, int] = {}  # rid -> batch size
        self._ready: deque[SampleBatch] = deque()
        self._replies: dict[int, p.InfoReply] = {}
        self._errors: deque[p.ErrorReply] = deque()
        self._waiting: set[int] = set()  # rids of info/snapshot calls awaiting a reply
        self._last_heard = 0.0
        self._busy_since = 0.0  # when requests became outstanding (silence counts from it)
        self._pinged_at = -1.0
        self._server_instance: int | None = None
        self._restarted = False
        self.acknowledged_chunks = 0
        self.acknowledged_transitions = 0
        """Transitions of the chunks the server has acknowledged (stored, or held already)."""
        self.resent_chunks = 0
        """Chunks sent again after a reconnect (their first copy's fate was unknown)."""
        self.queue_full_retries = 0
        """Chunks the server refused as queue_full, resent after a backoff."""
        self._connect()

    # ------------------------------------------------------------ socket

    def _connect(self) -> None:
        sock = self._ctx.socket(zmq.DEALER)
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.SNDTIMEO, int(self.timeout_s * 1000))
        secure_client(sock, self.keys, self.address)
        sock.connect(self.address)
        self._sock = sock

    def _reset(self) -> None:
        """Fresh socket (fresh identity): replies to the old one can no longer arrive, so
        sample requests are dropped and unacknowledged chunks resent (in order)."""
        if self._inserts:
            log.warning("replay server silent or restarted; resending %d unacknowledged chunks",
                        len(self._inserts))
        self._samples.clear()
        self._replies.clear()
        self._server_instance = None  # whoever answers the fresh socket saw every request
        if self._sock is not None:
            self._sock.close(0)
        self._connect()
        now = time.monotonic()
        self._busy_since = now
        for entry in self._inserts.values():
            entry.due = now
            self.resent_chunks += 1
        self._resend_due(now)

    @property
    def _socket(self) -> zmq.Socket:
        """The connected socket (RuntimeError once closed)."""
        if self._sock is None:
            raise RuntimeError("replay client is closed")
        return self._sock

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close(0)
            self._sock = None

    def __enter__(self) -> ReplayClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _outstanding(self) -> bool:
        return bool(self._inserts or self._samples or self._waiting)

    def _mark_busy(self) -> None:
        """Before a request: silence counts from now if nothing was outstanding."""
        if not self._outstanding():
            self._busy_since = time.monotonic()

    def _send(self, payload: bytes) -> None:
        try:
            self._socket.send(payload)
        except zmq.Again:
            self._reset()
            raise ReplayUnavailable(f"cannot send to replay server {self.address}") from None

    def _resend_due(self, now: float) -> float | None:
        """Send the chunks whose time has come, in order; the next due time, if any."""
        next_due = None
        for entry in self._inserts.values():
            if entry.due is None:
                continue
            if entry.due <= now:
                try:
                    self._socket.send(entry.frame, zmq.NOBLOCK)
                    entry.due = None
                    continue
                except zmq.Again:  # the socket's queue is full: try again shortly
                    entry.due = now + BACKOFF_S[0]
            next_due = entry.due if next_due is None else min(next_due, entry.due)
        return next_due

    # ------------------------------------------------------------ receiving

    def _pump(self, done: Callable[[], bool], max_wait_s: float | None = None) -> None:
        """Handle replies until done(); ping on silence, give up after timeout_s of it."""
        start = time.monotonic()
        while not done():
            now = time.monotonic()
            if max_wait_s is not None and now - start >= max_wait_s:
                raise ReplayTimeout(f"replay request not served within {max_wait_s} s")
            next_due = self._resend_due(now)
            heard = max(self._last_heard, self._busy_since)
            silence = now - heard
            if silence >= self.timeout_s and self._socket.poll(0, zmq.POLLIN):
                # replies came while the caller was busy elsewhere: not a silent server
                self._last_heard = now
                silence = 0.0
            if silence >= self.timeout_s:
                self._reset()
                raise ReplayUnavailable(
                    f"replay server {self.address} silent for {self.timeout_s:.1f} s"
                )
            if silence >= self.timeout_s / 2 and self._pinged_at < heard:  # once per silence
                self._send(p.encode(p.Ping(next(self._rids))))
                self._pinged_at = now
            wait = min(self.timeout_s - silence, self.timeout_s / 2, POLL_SLICE_S)
            if max_wait_s is not None:
                wait = min(wait, max_wait_s - (now - start))
            if next_due is not None:
                wait = min(wait, next_due - now)
            if self._socket.poll(max(1, int(wait * 1000)), zmq.POLLIN):
                self._last_heard = time.monotonic()
                self._receive_all()
                if self._restarted:
                    self._restarted = False
                    self._reset()
                    raise ReplayUnavailable(f"replay server {self.address} restarted")

    def _receive_all(self) -> None:
        while True:
            try:
                frame = self._socket.recv(zmq.NOBLOCK)
            except zmq.Again:
                return
            try:
                msg = p.decode_message(frame)
            except p.ProtocolError as error:
                log.warning("ignored malformed reply: %s", error)
                if error.rid is not None and self._samples.pop(error.rid, None) is not None:
                    # a refused batch (e.g. non-finite): the caller hears of it, and the
                    # request no longer counts as in flight
                    self._errors.append(p.ErrorReply(error.rid, error.reason, error.detail))
                continue
            self._dispatch(msg)

    def _dispatch(self, msg: p.Message) -> None:
        if isinstance(msg, p.Ack | p.Pong | p.BatchReply) and msg.instance:
            if self._server_instance not in (None, msg.instance):
                self._restarted = True  # requests sent to the old process are lost
            self._server_instance = msg.instance
        if isinstance(msg, p.Ack):
            entry = self._inserts.pop(msg.rid, None)
            if entry is not None:
                self.acknowledged_chunks += 1
                self.acknowledged_transitions += entry.n
                self._backoff = BACKOFF_S[0]
        elif isinstance(msg, p.BatchReply):
            if self._samples.pop(msg.rid, None) is not None:
                self._ready.append(cast(SampleBatch, msg.batch))  # received: unpacked
        elif isinstance(msg, p.ErrorReply):
            entry = self._inserts.get(msg.rid)
            if entry is not None and msg.reason == "queue_full":  # backpressure: try later
                entry.due = time.monotonic() + self._backoff
                self._backoff = min(2 * self._backoff, BACKOFF_S[1])
                self.queue_full_retries += 1
            elif entry is not None or msg.rid in self._samples or msg.rid in self._waiting:
                self._inserts.pop(msg.rid, None)
                self._samples.pop(msg.rid, None)
                self._errors.append(msg)
        elif isinstance(msg, p.InfoReply) and msg.rid in self._waiting:
            self._replies[msg.rid] = msg

    def _raise_errors(self) -> None:
        if self._errors:
            error = self._errors.popleft()
            exc = ReplayError(f"replay server refused a request: {error.reason}: {error.detail}")
            exc.reason = error.reason
            raise exc

    # ------------------------------------------------------------ API

    def insert(self, chunk: TransitionChunk, max_wait_s: float | None = None) -> None:
        """Send a chunk, first waiting while max_in_flight chunks are unacknowledged.

        Once this returns the chunk is the client's to deliver (kept and resent until
        acknowledged); if it raises (ReplayUnavailable, ReplayTimeout past `max_wait_s`,
        ReplayError), the chunk was not taken."""
        self._raise_errors()
        self._pump(
            lambda: len(self._inserts) < self.max_in_flight or bool(self._errors), max_wait_s
        )
        self._raise_errors()
        rid = next(self._rids)
        self._seq += 1
        stamped = copy.copy(chunk)  # the caller's chunk keeps its own identity
        stamped.stream, stamped.seq = self.stream, self._seq
        self._mark_busy()
        frame = p.encode(p.InsertRequest(rid, stamped))
        self._inserts[rid] = _Unacked(frame, chunk.n, time.monotonic())
        self._resend_due(time.monotonic())

    @property
    def pending_inserts(self) -> int:
        """Chunks taken but not yet acknowledged (at most max_in_flight)."""
        return len(self._inserts)

    @property
    def pending_transitions(self) -> int:
        return sum(entry.n for entry in self._inserts.values())

    def flush(self, max_wait_s: float | None = None) -> None:
        """Wait until every chunk taken is acknowledged (ReplayUnavailable / ReplayTimeout
        leave them kept, to be resent)."""
        self._pump(lambda: not self._inserts or bool(self._errors), max_wait_s)
        self._raise_errors()

    def sample(self, batch_size: int, *, max_wait_s: float | None = None) -> SampleBatch:
        """A batch, keeping `prefetch` requests of this size in flight."""
        while self._ready and len(self._ready[0]) != batch_size:
            self._ready.popleft()  # prefetched for another size
        in_flight = sum(1 for b in self._samples.values() if b == batch_size)
        self._mark_busy()
        for _ in range(self.prefetch - in_flight - len(self._ready)):
            rid = next(self._rids)
            self._send(p.encode(p.SampleRequest(rid, batch_size)))
            self._samples[rid] = batch_size
        self._pump(lambda: bool(self._ready) or bool(self._errors), max_wait_s)
        self._raise_errors()
        return self._ready.popleft()

    def update_priorities(self, ids: np.ndarray, priorities: np.ndarray) -> None:
        """New priorities (e.g. |TD error|) by transition id; no reply."""
        self._send(p.encode(p.PriorityUpdate(ids, priorities)))

    def heartbeat(
        self, role: str, sender: str, stats: dict | None = None, metrics_address: str = ""
    ) -> None:
        """Tell the server who we are (listed in info()["actors"] for actors); no reply."""
        self._send(p.encode(p.Heartbeat(role, sender, time.time(), stats or {}, metrics_address)))

    def _call(self, request: Callable[[int], p.Message], max_wait_s: float | None) -> dict:
        rid = next(self._rids)
        self._mark_busy()
        self._waiting.add(rid)
        try:
            self._send(p.encode(request(rid)))
            self._pump(lambda: rid in self._replies or bool(self._errors), max_wait_s)
            self._raise_errors()
            return self._replies.pop(rid).info
        finally:
            self._waiting.discard(rid)

    def info(self, max_wait_s: float | None = None) -> dict:
        """The server's counters and settings."""
        return self._call(p.InfoRequest, max_wait_s)

    def snapshot(self, max_wait_s: float | None = None) -> dict:
        """Ask the server to snapshot now; returns its info once the snapshot is on disk."""
        return self._call(p.SnapshotRequest, max_wait_s)


class PrefetchingSampler:
    """A background thread that keeps `depth` batches ready; priority updates go through it."""

    def __init__(
        self,
        address: str,
        batch_size: int,
        *,
        depth: int = 4,
        timeout_s: float = 10.0,
        prefetch: int = 2,
        keys: ClientKeys | None = None,
    ) -> None:
        self._keys = keys
        self._batches: queue.Queue[SampleBatch | Exception] = queue.Queue(depth)
        self._updates: queue.SimpleQueue[tuple[np.ndarray, np.ndarray]] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=self._run,
            args=(address, batch_size, timeout_s, prefetch),
            name="replay-prefetch",
            daemon=True,
        )
        self._thread.start()

    def _run(self, address: str, batch_size: int, timeout_s: float, prefetch: int) -> None:
        with ReplayClient(address, timeout_s=timeout_s, prefetch=prefetch,
                          keys=self._keys) as client:
            while not self._stop.is_set():
                try:
                    while not self._updates.empty():
                        client.update_priorities(*self._updates.get())
                    item: SampleBatch | Exception = client.sample(batch_size, max_wait_s=0.2)
                except ReplayTimeout:
                    continue
                except (ReplayUnavailable, ReplayError) as exc:
                    item = exc
                while not self._stop.is_set():
                    try:
                        self._batches.put(item, timeout=0.2)
                        break
                    except queue.Full:
                        continue

    def get(self, timeout: float | None = None) -> SampleBatch:
        """The next batch; re-raises ReplayUnavailable / ReplayError from the thread."""
        item = self._batches.get(timeout=timeout)
        if isinstance(item, Exception):
            raise item
        return item

    def update_priorities(self, ids: np.ndarray, priorities: np.ndarray) -> None:
        self._updates.put((np.asarray(ids), np.asarray(priorities)))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
