"""The ZAP handler (RFC 27) of a ZeroMQ context, which admits each secure server socket's
client keys (re-read about once a second when their folder changed), and the socket monitor
that reports failed handshakes (`common.wire.keys` builds the sockets on them)."""

from __future__ import annotations

import itertools
import logging
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path

import zmq
from zmq.utils import z85
from zmq.utils.monitor import recv_monitor_message

log = logging.getLogger("colloidnav.keys")

ZAP_ENDPOINT = "inproc://zeromq.zap.01"
RELOAD_S = 1.0
"""How often the handler looks whether a watched key folder changed."""



class _ZapHandler:
    """The ZAP handler of one context: admits the client keys registered per domain. Its
    thread ends, closing its socket, when the context terminates or on `stop()`; the server
    sockets enforce their ZAP domain, so without a handler every handshake fails."""

    POLL_MS = 100
    """How often the thread looks at its stop flag while no handshake is waiting."""

    def __init__(self, context: zmq.Context) -> None:
        self.context = context
        self.domains: dict[bytes, dict[bytes, str]] = {}
        """Domain -> admitted key (raw 32 bytes) -> User-Id; each dict replaced whole."""
        self.admitted: dict[bytes, frozenset[str]] = {}
        """Domain -> the User-Ids its keys have (what `Admission.admits` asks)."""
        self._sources: dict[bytes, tuple[Path, Callable[[], dict[bytes, str]]]] = {}
        """Domain -> (the folder to watch, what reads every key it admits now)."""
        self._seen: dict[bytes, object] = {}
        self._next_reload = time.monotonic() + RELOAD_S
        self._stopping = threading.Event()
        self.death: str | None = None
        """What ended the thread, when something it did not expect did."""
        self._start()

    def _start(self) -> None:
        self.socket = self.context.socket(zmq.REP)
        self.socket.setsockopt(zmq.LINGER, 0)
        self._bind()
        self._thread = threading.Thread(target=self._run, name="zap", daemon=True)
        self._thread.start()

    @property
    def died(self) -> bool:
        """The thread ended, neither by stop() nor with its context."""
        return (not self._thread.is_alive() and not self._stopping.is_set()
                and not self.context.closed)

    def revive(self) -> None:
        """A fresh socket and thread for a handler that died, with the keys it admitted."""
        self._thread.join(1.0)
        self._start()
        self.death = None

    def register(self, domain: bytes, clients: dict[bytes, str], folder: Path | None = None,
                 read: Callable[[], dict[bytes, str]] | None = None) -> None:
        """Admit `clients` (z85 key -> User-Id) in `domain`; with `folder` and `read`, what
        `read()` returns instead whenever the folder changed."""
        self._set(domain, {z85.decode(key): uid for key, uid in clients.items()})
        if folder is not None and read is not None:
            self._sources[domain] = (Path(folder), read)
            self._seen[domain] = _folder_state(Path(folder))

    def _set(self, domain: bytes, clients: dict[bytes, str]) -> None:
        self.domains[domain] = clients
        self.admitted[domain] = frozenset(clients.values())

    def reload(self) -> None:
        """Re-read the keys of each domain whose folder changed."""
        for domain, (folder, read) in list(self._sources.items()):
            state = _folder_state(folder)
            if state == self._seen.get(domain):
                continue
            self._seen[domain] = state
            before = self.admitted.get(domain, frozenset())
            self._set(domain, {z85.decode(key): uid for key, uid in read().items()})
            gone = sorted(before - self.admitted[domain])
            new = sorted(self.admitted[domain] - before)
            if gone or new:
                log.warning("keys of %s re-read: %d admitted%s%s", folder,
                            len(self.admitted[domain]),
                            f"; no longer: {', '.join(gone)}" if gone else "",
                            f"; new: {', '.join(new)}" if new else "")

    def _bind(self, timeout_s: float = 5.0) -> None:
        """Bind the ZAP endpoint; a handler stopped just before may not have released it
        yet (ZeroMQ frees an inproc endpoint once its closed socket is reaped), so retry."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self.socket.bind(ZAP_ENDPOINT)
                return
            except zmq.ZMQError as exc:
                if exc.errno != zmq.EADDRINUSE or time.monotonic() > deadline:
                    self.socket.close(0)
                    raise
                time.sleep(0.01)

    def _run(self) -> None:
        try:
            while not self._stopping.is_set():
                try:
                    if self.socket.poll(self.POLL_MS, zmq.POLLIN):
                        self.socket.send_multipart(self.reply(self.socket.recv_multipart()))
                except zmq.ContextTerminated:
                    return
                except zmq.ZMQError as exc:  # never leave handshakes waiting for an answer
                    log.error("ZAP handler: %s", exc)
                if self._sources and time.monotonic() >= self._next_reload:
                    self._next_reload = time.monotonic() + RELOAD_S
                    try:
                        self.reload()
                    except Exception:  # a folder gone or unreadable: keep what was admitted
                        log.exception("ZAP handler: could not re-read the actor keys")
        except BaseException as exc:  # every handshake fails until revive_dead() runs
            self.death = f"{type(exc).__name__}: {exc}"
            log.error("ZAP handler thread died (%s): handshakes fail until it is restarted",
                      self.death)
        finally:
            self.socket.close(0)

    def stop(self, timeout_s: float = 5.0) -> None:
        """End the thread and close the socket (unbinding the ZAP endpoint); the context's
        next secure server gets a fresh handler."""
        self._stopping.set()
        self._thread.join(timeout_s)
        with _zap_lock:
            if _zap_handlers.get(id(self.context)) is self:
                del _zap_handlers[id(self.context)]

    def reply(self, msg: list[bytes]) -> list[bytes]:
        if len(msg) < 6:
            return [b"1.0", msg[1] if len(msg) > 1 else b"", b"400", b"bad request", b"", b""]
        version, request_id, domain, _address, _identity, mechanism, *credentials = msg
        if mechanism == b"NULL":  # a plain server in this context: nothing to check
            return [version, request_id, b"200", b"OK", b"", b""]
        role = None
        if mechanism == b"CURVE" and len(credentials) == 1:
            role = self.domains.get(domain, {}).get(credentials[0])
        if role is None:
            return [version, request_id, b"400", b"unknown key", b"", b""]
        return [version, request_id, b"200", b"OK", role.encode(), b""]


def _folder_state(folder: Path) -> object:
    """What changes when a file in `folder` is added, removed, renamed or rewritten: the
    folder's mtime and each file's name, mtime and size."""
    try:
        with os.scandir(folder) as entries:
            files = sorted((e.name, e.stat().st_mtime_ns, e.stat().st_size) for e in entries)
        return folder.stat().st_mtime_ns, tuple(files)
    except OSError:
        return None


class Admission:
    """Whether a server socket's ZAP handler still admits a User-Id (the keys it admits
    change when their folder does)."""

    def __init__(self, handler: _ZapHandler, domain: bytes) -> None:
        self._handler = handler
        self._domain = domain

    def admits(self, user: str) -> bool:
        return user in self._handler.admitted.get(self._domain, frozenset())

    def reload(self) -> None:
        """Re-read the keys now where their folder changed (the handler does it each second)."""
        self._handler.reload()


_zap_lock = threading.Lock()
_zap_handlers: dict[int, _ZapHandler] = {}
_domains = itertools.count(1)
_monitors = itertools.count(1)


def _zap(context: zmq.Context) -> _ZapHandler:
    with _zap_lock:
        handler = _zap_handlers.get(id(context))
        if handler is None or handler.context is not context:
            handler = _zap_handlers[id(context)] = _ZapHandler(context)
        return handler


def revive_dead() -> list[str]:
    """Restart every ZAP handler of this process whose thread died; what ended each. The
    secure servers call it about once a second, so a handler that dies costs the clients
    that connect meanwhile one refused handshake (they retry), never the process."""
    with _zap_lock:
        dead = [h for h in _zap_handlers.values() if h.died]
    revived = []
    for handler in dead:
        why = handler.death or "ended"
        handler.revive()
        log.warning("ZAP handler restarted (its thread had died: %s)", why)
        revived.append(why)
    return revived


_FAILURES = (zmq.EVENT_HANDSHAKE_FAILED_AUTH | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL
             | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL)


def _watch_handshakes(sock: zmq.Socket, on_failure: Callable[[str], None]) -> None:
    """Call on_failure(reason) from a thread for each failed handshake on `sock`; the thread
    ends when the socket is closed."""
    # A fresh address each time (pyzmq's own helper names it after the socket's descriptor,
    # which a new socket may reuse while the closed one's monitor still holds the address).
    address = f"inproc://colloidnav-handshakes-{next(_monitors)}"
    sock.monitor(address, _FAILURES | zmq.EVENT_MONITOR_STOPPED)
    monitor = sock.context.socket(zmq.PAIR)
    monitor.connect(address)

    def run() -> None:
        try:
            while True:
                event = recv_monitor_message(monitor)["event"]
                if event == zmq.EVENT_MONITOR_STOPPED:
                    return
                auth = event == zmq.EVENT_HANDSHAKE_FAILED_AUTH
                on_failure("unknown_key" if auth else "handshake")
        except zmq.ZMQError:
            return
        finally:
            monitor.close(0)

    threading.Thread(target=run, name="handshakes", daemon=True).start()
