"""How the replay server takes in requests: receive a burst, decode each frame, check the
sender's role, then store, serve, hold back or refuse it.

Malformed frames are counted by reason and dropped, answered with an error when they carry a
request id; they never reach the buffer. A request the sender's role may not make is counted
and answered `forbidden`, from the type in the frame's header before its body is decoded (and
again after decoding, for a frame whose header and body disagree). Info and snapshot requests
are rate-limited per connection (`RequestBuckets`); one over its connection's rate is
answered `rate_limited` and counted with the rejected messages. Held-back requests wait in
capped queues: inserts beyond their count or bytes are refused (queue_full), a sample
request beyond its count evicts the oldest (answered queue_full). The per-client tables
(heartbeat senders, clients heard from, request buckets) drop their oldest entry when full;
every drop of the first two is counted in colloidnav_replay_evicted_entries_total.

With keys, each message's sender is the key its connection was admitted with (the ZAP
User-Id): its role decides what it may ask, its name is part of its chunks' ids in the
ledger. A message from a connection whose key is no longer admitted (an actor key revoked
since its handshake) is refused as `forbidden`, before anything else is looked at, and
counted in colloidnav_replay_forbidden_requests_total with role="revoked". The info reply
lists the streams (their ids, senders and marks) to the learner only (and to every client of
a plain server, which knows no roles).
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import time
from collections import deque

import zmq

from colloidnav.common.wire import keys as k
from colloidnav.common.wire import protocol as p
from colloidnav.common.wire.codec import peek_fields
from colloidnav.services.replay.buffer import ReplayBuffer
from colloidnav.services.replay.chunk_ledger import ChunkLedger
from colloidnav.services.replay.metrics import ReplayMetrics
from colloidnav.services.replay.rate_limiter import SampleToInsertRatio
from colloidnav.services.replay.server_config import ServerConfig

log = logging.getLogger("colloidnav.replay")

REQUEST_RATES: dict[type, tuple[float, float]] = {
    p.InfoRequest: (10.0, 20.0),
    p.SnapshotRequest: (0.2, 2.0),
}
"""Request type -> (requests per second, burst) each connection may send: an info reply
walks every stream and heartbeat, a snapshot writes the whole buffer."""



def peer_address(frame: zmq.Frame) -> str:
    """The IP address a message came from ("" where the transport has none)."""
    try:
        address = frame.get("Peer-Address")
    except zmq.ZMQError:
        return ""
    return address if isinstance(address, str) else ""


def metrics_target(advertised: str, peer: str) -> str:
    """Where Prometheus may scrape the sender of a heartbeat: the port it advertised, on the
    address it connected from, never a host of its choosing; "" unless `advertised` is
    HOST:PORT with a port in 1..65535 and the peer's address is known."""
    host, sep, port = advertised.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536 or not peer:
        return ""
    return f"[{peer}]:{int(port)}" if ":" in peer else f"{peer}:{int(port)}"

class TokenBucket:
    """`rate` tokens a second up to `burst`; each request takes one."""

    def __init__(self, rate: float, burst: float, now: float) -> None:
        self.rate, self.burst = rate, burst
        self.tokens, self.at = burst, now

    def take(self, now: float) -> bool:
        self.tokens = min(self.burst, self.tokens + (now - self.at) * self.rate)
        self.at = now
        if self.tokens < 1.0:
            return False
        self.tokens -= 1.0
        return True


class RequestBuckets:
    """A token bucket per (connection, request type) of REQUEST_RATES; the bucket of the
    connection heard from longest ago is dropped past `max_entries` (a dropped one starts
    full again)."""

    def __init__(
        self, max_entries: int, rates: dict[type, tuple[float, float]] | None = None
    ) -> None:
        self.max_entries = max_entries
        self.rates = REQUEST_RATES if rates is None else rates
        self._buckets: dict[tuple[bytes, type], TokenBucket] = {}

    def allow(self, identity: bytes, cls: type, now: float | None = None) -> bool:
        """Whether the connection `identity` may make a `cls` request now."""
        rate = self.rates.get(cls)
        if rate is None:
            return True
        now = time.monotonic() if now is None else now
        key = (identity, cls)
        bucket = self._buckets.pop(key, None) or TokenBucket(*rate, now)
        self._buckets[key] = bucket  # the newest end
        while len(self._buckets) > self.max_entries:
            del self._buckets[next(iter(self._buckets))]
        return bucket.take(now)

    def __len__(self) -> int:
        return len(self._buckets)


class RequestDispatch:
    """The receiving side of `services.replay.server.ReplayServer`, which provides the state
    below and the operations at the end of this class."""

    config: ServerConfig
    metrics: ReplayMetrics
    buffer: ReplayBuffer
    limiter: SampleToInsertRatio
    ledger: ChunkLedger
    _sock: zmq.Socket | None
    _pending_inserts: deque[tuple[bytes, p.InsertRequest, float, bytes, str]]
    _pending_samples: deque[tuple[bytes, p.SampleRequest, float]]
    _pending_bytes: int
    _actors: dict[bytes, float]
    _learners: dict[bytes, float]
    _heartbeats: dict[str, tuple[float, p.Heartbeat]]
    _rejected_logged: set[str]
    _forbidden_logged: set[tuple[str, str]]
    _refusals: k.RateLimitedLog
    instance: int
    _request_buckets: RequestBuckets
    _admission: k.Admission | None
    _revoked_logged: set[str]

    def _receive_burst(self, limit: int = 256) -> bool:
        """Handle up to `limit` waiting messages; True if none is left waiting."""
        sock = self._sock
        assert sock is not None
        secure = self.config.keys is not None
        for _ in range(limit):
            try:
                parts = sock.recv_multipart(zmq.NOBLOCK, copy=False)
            except zmq.Again:
                return True
            if not secure:
                self._handle([f.bytes for f in parts], origin=parts[-1])
                continue
            # The ZAP handler named the sender (its role, its key's name) when it admitted
            # its key; a key revoked since is refused per message (ZAP runs at handshakes).
            user = k.user_of(parts[-1])
            frames = [f.bytes for f in parts]
            if self._admission is not None and not self._admission.admits(user):
                self._revoked(frames, user)
                continue
            self._handle(frames, user.partition(":")[0] or "unknown", k.sender_name(user),
                         parts[-1])
        return False

    def _revoked(self, frames: list[bytes], user: str) -> None:
        """A message from a connection whose key is no longer admitted: counted, answered
        `forbidden` when it carries a valid request id."""
        head = peek_fields(frames[-1], ("type", "rid")) if len(frames) == 2 else {}
        name = head.get("type")
        cls = p.MESSAGE_TYPES.get(name) if isinstance(name, str) else None
        self.metrics.forbidden.labels(
            role="revoked", request=cls.__name__ if cls is not None else "unknown").inc()
        if user not in self._revoked_logged:
            self._revoked_logged.add(user)
            log.warning("refused a message from revoked key %s (further ones only counted)",
                        user or "-")
        rid = head.get("rid")
        if len(frames) == 2 and type(rid) is int and 0 <= rid < 2**63:
            self._error(frames[0], rid, "forbidden",
                        f"the key {k.sender_name(user)} is revoked")

    def _refused(self, reason: str) -> None:
        """A connection refused at the CURVE handshake (called from the monitor thread)."""
        self.metrics.auth_refused.labels(reason=reason).inc()
        self._refusals(lambda n: log.warning(
            "refused a connection: %s (%d since the last line; further ones for a minute "
            "only counted in colloidnav_replay_auth_refused_total)",
            "unknown client key" if reason == "unknown_key"
            else "no CURVE keys or another server's key", n))

    def _forbid(self, identity: bytes, role: str, cls: type, rid: object) -> None:
        """A request the sender's role may not make: counted, answered `forbidden` when it
        carries a valid request id."""
        request = cls.__name__
        self.metrics.forbidden.labels(role=role, request=request).inc()
        if (role, request) not in self._forbidden_logged:
            self._forbidden_logged.add((role, request))
            log.warning("forbidden role=%s request=%s (further ones only counted)",
                        role, request)
        if type(rid) is int and 0 <= rid < 2**63:
            self._error(identity, rid, "forbidden", f"{request} is not for the {role} role")

    def _forbidden_by_header(self, identity: bytes, role: str, frame: bytes) -> bool:
        """Refuse (True) a frame whose header names a type `role` may not send, before its
        body is decoded: a forbidden frame costs a walk of its top-level headers."""
        head = peek_fields(frame, ("type", "rid"))
        name = head.get("type")
        cls = p.MESSAGE_TYPES.get(name) if isinstance(name, str) else None
        if cls is None or k.permitted_type(role, cls):
            return False  # an unknown type is left to the decoder to name
        self._forbid(identity, role, cls, head.get("rid"))
        return True

    def _rate_limited(self, identity: bytes, msg: p.Message) -> bool:
        """Refuse (True) an info or snapshot request over its connection's rate."""
        if type(msg) not in REQUEST_RATES:
            return False
        if self._request_buckets.allow(identity, type(msg)):
            return False
        rid = getattr(msg, "rid", 0)
        self._refuse(identity, rid, "rate_limited",
                     f"more than {REQUEST_RATES[type(msg)][0]:g} {type(msg).__name__} a second")
        return True

    def _reject(self, identity: bytes | None, error: p.ProtocolError) -> None:
        self.metrics.rejected.labels(reason=error.reason).inc()
        if error.reason not in self._rejected_logged:  # one line per reason, not per frame
            self._rejected_logged.add(error.reason)
            log.warning(
                "rejected reason=%s detail=%s (further ones only counted)",
                error.reason,
                error.detail,
            )
        if identity is not None and error.rid is not None:
            self._error(identity, error.rid, error.reason, error.detail)

    def _refuse(self, identity: bytes, rid: int, reason: str, detail: str) -> None:
        """A well-formed request refused: counted like a malformed one, answered."""
        error = p.ProtocolError(reason, detail)
        error.rid = rid
        self._reject(identity, error)

    def _handle(self, frames: list[bytes], role: str | None = None, sender: str = "",
                origin: zmq.Frame | None = None) -> None:
        """One message; `role` and `sender` (its key's name) as the ZAP handler named them,
        None and "" on a plain server; `origin` its last frame as received, which knows the
        address it came from (read only for heartbeats)."""
        if len(frames) != 2:
            self._reject(None, p.ProtocolError("bad_frames", f"{len(frames)} frames"))
            return
        identity, frame = frames
        if role is not None and self._forbidden_by_header(identity, role, frame):
            return
        try:
            msg = p.decode_message(
                frame, max_frame_bytes=self.config.max_frame_bytes, width=self.config.width
            )
        except p.ProtocolError as error:
            self._reject(identity, error)
            return
        if role is not None and not k.permitted(role, msg):
            self._forbid(identity, role, type(msg), getattr(msg, "rid", None))
            return
        if self._rate_limited(identity, msg):
            return
        now = time.monotonic()
        if isinstance(msg, p.InsertRequest):
            self._seen(self._actors, identity, now, "actors")
            self._take_insert(identity, msg, frame, now, sender)
        elif isinstance(msg, p.SampleRequest):
            self._seen(self._learners, identity, now, "learners")
            self._take_sample(identity, msg, now)
        elif isinstance(msg, p.PriorityUpdate):
            applied = self.buffer.update_priorities(msg.ids, msg.priorities)
            self.metrics.priority_updates.labels(result="applied").inc(applied)
            self.metrics.priority_updates.labels(result="stale").inc(len(msg.ids) - applied)
        elif isinstance(msg, p.Heartbeat):
            msg = dataclasses.replace(msg, metrics_address=metrics_target(
                msg.metrics_address, peer_address(origin) if origin is not None else ""))
            if msg.sender not in self._heartbeats:
                log.info(
                    "heartbeat from new %s sender=%s metrics=%s",
                    msg.role,
                    msg.sender,
                    msg.metrics_address or "-",
                )
            self._seen(self._heartbeats, msg.sender, (now, msg), "heartbeats")
        elif isinstance(msg, p.InfoRequest):
            self._send(identity, p.encode(p.InfoReply(msg.rid, self.info(role))))
        elif isinstance(msg, p.Ping):
            self._send(identity, p.encode(p.Pong(msg.rid, self.instance)))
        elif isinstance(msg, p.SnapshotRequest):
            if self.config.snapshot_dir is None:
                self._error(identity, msg.rid, "bad_value", "no snapshot dir")
            else:
                self._commit()
                self.snapshot()
                self._send(identity, p.encode(p.InfoReply(msg.rid, self.info(role))))
        else:  # a reply or broadcast type sent to the server
            self._reject(identity, p.ProtocolError("unknown_type", type(msg).__name__))

    def _take_insert(
        self, identity: bytes, msg: p.InsertRequest, frame: bytes, now: float, sender: str = ""
    ) -> None:
        """Acknowledge a duplicate (of the same sender's), refuse what does not fit, store or
        hold back the rest."""
        if self.ledger.holds(msg.chunk.stream, msg.chunk.seq, sender):
            self._duplicate(identity, msg, sender)
        elif (
            self._pending_bytes + len(frame) > self.config.max_pending_bytes
            or len(self._pending_inserts) >= self.config.max_pending_inserts
        ):
            self._refuse(identity, msg.rid, "queue_full", "too many held-back inserts")
        elif not self._pending_inserts and self.limiter.can_insert(self.buffer.size):
            self._insert(identity, msg, frame, sender)
        else:
            self._pending_inserts.append((identity, msg, now, frame, sender))
            self._pending_bytes += len(frame)

    def _take_sample(self, identity: bytes, msg: p.SampleRequest, now: float) -> None:
        """Serve now, or hold back (evicting the oldest held request past the cap)."""
        if not self._pending_samples and self.limiter.can_sample(self.buffer.size):
            self._sample(identity, msg)
            return
        if len(self._pending_samples) >= self.config.max_pending_samples:
            old_identity, old, _ = self._pending_samples.popleft()
            self.metrics.evicted.labels(table="pending_samples").inc()
            self._error(old_identity, old.rid, "queue_full", "too many held-back sample requests")
        self._pending_samples.append((identity, msg, now))

    def _seen(self, table: dict, key: object, value: object, name: str) -> None:
        """table[key] = value, the key moved to the newest end; the oldest dropped past the
        table's cap (dicts keep insertion order)."""
        table.pop(key, None)
        table[key] = value
        cap = self.config.max_heartbeats if name == "heartbeats" else self.config.max_clients
        while len(table) > cap:
            del table[next(iter(table))]
            self.metrics.evicted.labels(table=name).inc()

    def _error(self, identity: bytes, rid: int, reason: str, detail: str) -> None:
        self._send(identity, p.encode(p.ErrorReply(rid, reason, detail)))

    def _send(self, identity: bytes, payload: bytes) -> None:
        # ROUTER drops unroutable replies; a full peer queue must not stop the loop.
        assert self._sock is not None
        with contextlib.suppress(zmq.ZMQError):
            self._sock.send_multipart([identity, payload], zmq.NOBLOCK)

    # ------------------------------------------------------------ provided by the server

    def _insert(
        self, identity: bytes, req: p.InsertRequest, frame: bytes, sender: str = ""
    ) -> None:
        raise NotImplementedError

    def _duplicate(self, identity: bytes, req: p.InsertRequest, sender: str = "") -> None:
        raise NotImplementedError

    def _sample(self, identity: bytes, req: p.SampleRequest) -> None:
        raise NotImplementedError

    def _commit(self) -> None:
        raise NotImplementedError

    def snapshot(self) -> None:
        raise NotImplementedError

    def info(self, role: str | None = None) -> dict:
        raise NotImplementedError
