"""Weight broadcast: the learner publishes versioned weights, actors and evaluators keep the newest.

PUB/SUB with CONFLATE on the subscriber: a slow actor never queues stale weights, it just
sees the latest message. PUB drops messages for subscribers that join late (slow joiner),
which is harmless because the learner publishes again every few updates and versions are
checked.

Heartbeats make a dead link visible. When no weights went out for `heartbeat_s`
(`learner.weights_heartbeat_s`), the publisher sends the protocol's small `heartbeat`
message (role "learner", stats {"weights_version": newest}); weights count as heartbeats, so
a heartbeat never follows weights closely enough to displace them from a CONFLATE queue
that is read at least every `heartbeat_s`. A subscriber that hears nothing for
SILENT_PERIODS heartbeat periods reconnects its socket (a half-open TCP link would
otherwise leave it on stale weights for good) and counts it; ZMTP heartbeats (ZMQ_HEARTBEAT_*)
back this up at the transport level and let the publisher drop dead subscribers.
`WeightsSubscriber.age()` is the seconds since the publisher last confirmed that the weights
held are its newest. Weights the consumer cannot load are handed back with `refuse()`: the
subscriber keeps the version it had, counts the refusal and logs at most one line a minute.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import zmq
from prometheus_client import CollectorRegistry, Counter, Gauge

from colloidnav.common.wire.keys import ClientKeys, ServerKeys, secure_client, secure_server
from colloidnav.common.wire.protocol import (
    Heartbeat,
    ProtocolError,
    Weights,
    decode_message,
    encode,
)

log = logging.getLogger("colloidnav.weights")

STALE_AFTER_S = 60.0
HEARTBEAT_S = 2.0
"""Default seconds between heartbeats (learner.weights_heartbeat_s)."""
SILENT_PERIODS = 3
"""Heartbeat periods of silence after which a subscriber reconnects."""
REFUSAL_LOG_S = 60.0
"""At most one log line about refused weights per this many seconds."""


class WeightsPublisher:
    """With keys (common.wire.keys), a CURVE server that only known subscribers may join; each
    refused one is reported to on_refused(reason)."""

    def __init__(
        self, bind: str, context: zmq.Context | None = None, heartbeat_s: float = HEARTBEAT_S,
        keys: ServerKeys | None = None, on_refused: Callable[[str], None] | None = None,
    ) -> None:
        self._ctx = context or zmq.Context.instance()
        self._socket = self._ctx.socket(zmq.PUB)
        self._socket.setsockopt(zmq.LINGER, 0)
        self._socket.setsockopt(zmq.SNDHWM, 2)  # newer weights supersede older ones anyway
        secure_server(self._socket, keys, on_refused)
        self._socket.bind(bind)
        self.published = 0
        self.heartbeats = 0
        self.heartbeat_s = heartbeat_s
        self.version = -1
        self._sender = bind
        self._sent_at = time.monotonic()

    def publish(
        self, version: int, arch: str, tensors: dict[str, np.ndarray], meta: dict | None = None
    ) -> None:
        try:
            self._socket.send(encode(Weights(version, arch, tensors, meta or {})), zmq.NOBLOCK)
            self.published += 1
        except zmq.Again:  # a subscriber's queue is full: it gets the next version
            pass
        self.version = max(self.version, int(version))
        self._sent_at = time.monotonic()

    def heartbeat(self) -> bool:
        """Send a heartbeat if nothing went out for heartbeat_s; True if one was sent."""
        if time.monotonic() - self._sent_at < self.heartbeat_s:
            return False
        frame = encode(Heartbeat("learner", self._sender, time.time(),
                                 {"weights_version": self.version}))
        try:
            self._socket.send(frame, zmq.NOBLOCK)
            self.heartbeats += 1
        except zmq.Again:
            pass
        self._sent_at = time.monotonic()
        return True

    def close(self) -> None:
        self._socket.close(0)


class WeightsSubscriber:
    """Non-blocking reader of the newest weights; malformed frames are counted, not fatal.
    With keys it hears only the publisher holding the secret of `keys.server`."""

    def __init__(
        self, address: str, context: zmq.Context | None = None, heartbeat_s: float = HEARTBEAT_S,
        keys: ClientKeys | None = None,
    ) -> None:
        self._ctx = context or zmq.Context.instance()
        self._socket = self._ctx.socket(zmq.SUB)
        self._socket.setsockopt(zmq.LINGER, 0)
        self._socket.setsockopt(zmq.CONFLATE, 1)
        self._socket.setsockopt(zmq.MAXMSGSIZE, 64 * 1024 * 1024)
        self._socket.setsockopt(zmq.SUBSCRIBE, b"")
        silence_ms = int(SILENT_PERIODS * heartbeat_s * 1000)
        self._socket.setsockopt(zmq.HEARTBEAT_IVL, int(heartbeat_s * 1000))
        self._socket.setsockopt(zmq.HEARTBEAT_TIMEOUT, 2 * silence_ms)  # after our own check
        self._socket.setsockopt(zmq.HEARTBEAT_TTL, 2 * silence_ms)
        secure_client(self._socket, keys, address)
        self._socket.connect(address)
        self.address = address
        self.silence_s = SILENT_PERIODS * heartbeat_s
        self.version = -1
        self.received_at = time.monotonic()
        self.heard_at = self.confirmed_at = time.monotonic()
        self.publisher_version = -1
        """The newest version the publisher announced in a heartbeat."""
        self.rejected = 0
        self.refused = 0
        self.reconnects = 0
        self._silent, self._silent_since = False, 0.0
        self._before: tuple[int, float] = (self.version, self.received_at)
        self._refusal_logged_at = -REFUSAL_LOG_S
        self._refusals_unlogged = 0

    def poll(self, timeout_ms: int = 0) -> Weights | None:
        """The newest weights newer than the last ones returned, or None."""
        if not self._socket.poll(timeout_ms, zmq.POLLIN):
            self._check_silence()
            return None
        frame = self._socket.recv()
        now = time.monotonic()
        if self._silent:
            log.info("weights: %s heard again after %.0f s (%d reconnects so far)",
                     self.address, now - self._silent_since, self.reconnects)
            self._silent = False
        self.heard_at = now
        try:
            message = decode_message(frame)
        except ProtocolError:
            self.rejected += 1
            return None
        if isinstance(message, Heartbeat):
            announced = message.stats.get("weights_version", -1)
            self.publisher_version = int(announced)
            if announced <= self.version:
                self.confirmed_at = now
            return None
        if not isinstance(message, Weights):
            self.rejected += 1
            return None
        weights = message
        # Versions only grow (a resumed learner continues its count). An older version is
        # taken only after a long silence: the learner was replaced by a fresh one.
        replaced = now - self.received_at > STALE_AFTER_S
        self.publisher_version = weights.version
        if weights.version <= self.version and not replaced:
            if weights.version == self.version:
                self.confirmed_at = now
            return None
        self._before = (self.version, self.received_at)
        self.version = weights.version
        self.received_at = self.confirmed_at = now
        return weights

    def refuse(self, why: str) -> None:
        """The weights poll() just returned do not fit: keep the previous version, count."""
        self.version, self.received_at = self._before
        self.refused += 1
        self._refusals_unlogged += 1
        now = time.monotonic()
        if now - self._refusal_logged_at >= REFUSAL_LOG_S:
            log.warning("refused %d weights message(s) from %s that do not fit (%s); acting on "
                        "version %d", self._refusals_unlogged, self.address, why, self.version)
            self._refusal_logged_at = now
            self._refusals_unlogged = 0

    def age(self) -> float:
        """Seconds since the publisher last confirmed the weights held are its newest."""
        return time.monotonic() - self.confirmed_at

    def _check_silence(self) -> None:
        now = time.monotonic()
        if now - self.heard_at <= self.silence_s:
            return
        if not self._silent:
            log.warning("weights: nothing from %s for %.1f s; reconnecting", self.address,
                        now - self.heard_at)
            self._silent, self._silent_since = True, self.heard_at
        # A new connection (the options and keys of the socket are kept); the old one may be
        # half-open, with a peer that is gone.
        self._socket.disconnect(self.address)
        self._socket.connect(self.address)
        self.reconnects += 1
        self.heard_at = now  # the next try after another silent spell

    def close(self) -> None:
        self._socket.close(0)


class WeightsLinkMetrics:
    """A subscriber's health as Prometheus metrics: colloidnav_ROLE_weights_refused_total,
    colloidnav_ROLE_weights_reconnects_total and colloidnav_ROLE_weights_age_seconds."""

    def __init__(
        self, role: str, registry: CollectorRegistry, labels: dict[str, str] | None = None
    ) -> None:
        labels = labels or {}

        def make(kind: type, name: str, doc: str) -> Any:
            metric = kind(f"colloidnav_{role}_{name}", doc, list(labels), registry=registry)
            return metric.labels(**labels) if labels else metric

        self.refused = make(Counter, "weights_refused",
                            "Weights messages refused because they do not fit this network "
                            "(other tensor names or shapes, or other memories)")
        self.reconnects = make(Counter, "weights_reconnects",
                               f"Reconnections after {SILENT_PERIODS} heartbeat periods "
                               "without a message from the learner")
        self.age = make(Gauge, "weights_age_seconds",
                        "Seconds since the learner last confirmed (by weights or a heartbeat) "
                        "that the weights acted on are its newest")
        self._subscriber: WeightsSubscriber | None = None
        self._counted = (0, 0)

    def follow(self, subscriber: WeightsSubscriber) -> None:
        self._subscriber = subscriber
        self.age.set_function(subscriber.age)  # computed at each scrape
        self._counted = (subscriber.refused, subscriber.reconnects)

    def update(self) -> None:
        """Bring the counters up to the subscriber's counts."""
        sub = self._subscriber
        if sub is None:
            return
        refused, reconnects = self._counted
        if sub.refused > refused:
            self.refused.inc(sub.refused - refused)
        if sub.reconnects > reconnects:
            self.reconnects.inc(sub.reconnects - reconnects)
        self._counted = (sub.refused, sub.reconnects)
