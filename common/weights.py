"""Weight broadcast: the learner publishes versioned weights, actors and evaluators keep the newest.

PUB/SUB with CONFLATE on the subscriber: a slow actor never queues stale weights, it just
sees the latest message. PUB drops messages for subscribers that join late (slow joiner),
which is harmless because the learner publishes again every few updates and versions are
checked.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import zmq

from common.keys import ClientKeys, ServerKeys, secure_client, secure_server
from common.protocol import ProtocolError, Weights, decode_weights, encode_weights

STALE_AFTER_S = 60.0


class WeightsPublisher:
    """With keys (common.keys), a CURVE server that only known subscribers may join; each
    refused one is reported to on_refused(reason)."""

    def __init__(
        self, bind: str, context: zmq.Context | None = None, keys: ServerKeys | None = None,
        on_refused: Callable[[str], None] | None = None,
    ) -> None:
        self._ctx = context or zmq.Context.instance()
        self._socket = self._ctx.socket(zmq.PUB)
        self._socket.setsockopt(zmq.LINGER, 0)
        self._socket.setsockopt(zmq.SNDHWM, 2)  # newer weights supersede older ones anyway
        secure_server(self._socket, keys, on_refused)
        self._socket.bind(bind)
        self.published = 0

    def publish(
        self, version: int, arch: str, tensors: dict[str, np.ndarray], meta: dict | None = None
    ) -> None:
        try:
            self._socket.send(encode_weights(version, arch, tensors, meta), zmq.NOBLOCK)
            self.published += 1
        except zmq.Again:  # a subscriber's queue is full: it gets the next version
            pass

    def close(self) -> None:
        self._socket.close(0)


class WeightsSubscriber:
    """Non-blocking reader of the newest weights; malformed frames are counted, not fatal.
    With keys it hears only the publisher holding the secret of `keys.server`."""

    def __init__(
        self, address: str, context: zmq.Context | None = None, keys: ClientKeys | None = None
    ) -> None:
        self._ctx = context or zmq.Context.instance()
        self._socket = self._ctx.socket(zmq.SUB)
        self._socket.setsockopt(zmq.LINGER, 0)
        self._socket.setsockopt(zmq.CONFLATE, 1)
        self._socket.setsockopt(zmq.MAXMSGSIZE, 64 * 1024 * 1024)
        self._socket.setsockopt(zmq.SUBSCRIBE, b"")
        secure_client(self._socket, keys, address)
        self._socket.connect(address)
        self.version = -1
        self.received_at = time.monotonic()
        self.rejected = 0

    def poll(self, timeout_ms: int = 0) -> Weights | None:
        """The newest weights newer than the last ones returned, or None."""
        if not self._socket.poll(timeout_ms, zmq.POLLIN):
            return None
        frame = self._socket.recv()
        try:
            weights = decode_weights(frame)
        except ProtocolError:
            self.rejected += 1
            return None
        # Versions only grow (a resumed learner continues its count). An older version is
        # taken only after a long silence: the learner was replaced by a fresh one.
        replaced = time.monotonic() - self.received_at > STALE_AFTER_S
        if weights.version <= self.version and not replaced:
            return None
        self.version = weights.version
        self.received_at = time.monotonic()
        return weights

    def close(self) -> None:
        self._socket.close(0)
