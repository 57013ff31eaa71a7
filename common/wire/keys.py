"""Who may talk to the service: CURVE key sets, roles, and the sockets that use them.

A key set (`colloidnav keys --out DIR`) is one folder of ZeroMQ CURVE certificates, one pair
per party: `NAME.key` holds the public key, `NAME.key_secret` (mode 0600) the secret key too.
The parties are the two servers, `replay-server` (the replay's ROUTER) and `weights-server`
(the learner's weight PUB), and one client per role: `actor`, `learner`, `evaluator`.
Each process reads only the files it needs (`NEEDS`), so an actor on another machine gets
`actor.key_secret`, `replay-server.key` and `weights-server.key`, and nothing else.

A server socket is a CURVE server whose ZAP handler (one thread per context, RFC 27) admits
the public keys of its key set and names each one's role as the ZAP User-Id, which the replay
reads per message (`role_of`) and checks against `REQUESTS`. The socket enforces its ZAP
domain, so it fails closed: with no handler to answer, no client gets in. Every server socket
(secure or plain) disconnects a peer sending a frame above the frame cap. Connections refused
at the handshake, for an unknown key or for no keys at all, are reported to the server's
callback from a socket-monitor thread. A client socket knows its server's public key, so it
talks only to the holder of that server's secret key (a rogue publisher's weights never
arrive).
"""

from __future__ import annotations

import argparse
import contextlib
import ipaddress
import itertools
import logging
import os
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import zmq
import zmq.auth
from zmq.utils import z85
from zmq.utils.monitor import recv_monitor_message

from colloidnav.common.cliutil import UsageError
from colloidnav.common.wire import protocol as p

log = logging.getLogger("colloidnav.keys")

ROLES = ("actor", "learner", "evaluator")
SERVERS = {"replay": "replay-server", "weights": "weights-server"}
"""Server socket -> the name of its key pair."""
CLIENTS = {"replay": ("actor", "learner", "evaluator"), "weights": ("actor", "evaluator")}
"""Server socket -> the roles whose public keys it admits."""
NAMES = (*SERVERS.values(), *ROLES)

NEEDS = {
    "replay": ("replay-server.key_secret", "actor.key", "learner.key", "evaluator.key"),
    "learner": ("learner.key_secret", "replay-server.key", "weights-server.key_secret",
                "actor.key", "evaluator.key"),
    "actor": ("actor.key_secret", "replay-server.key", "weights-server.key"),
    "evaluator": ("evaluator.key_secret", "weights-server.key"),
}
"""The files each process reads from its --keys folder."""

REQUESTS: dict[str, tuple[type, ...]] = {
    "actor": (p.InsertRequest, p.Heartbeat, p.InfoRequest, p.Ping),
    "learner": (p.SampleRequest, p.PriorityUpdate, p.SnapshotRequest, p.InfoRequest, p.Ping),
    "evaluator": (p.InfoRequest, p.Ping),
}
"""What each role may ask of the replay server; anything else is refused as `forbidden`."""

REFUSAL_REASONS = ("unknown_key", "handshake")
"""Why a connection was refused: a client key not in the key set, or a failed CURVE
handshake (a client without keys, or with another server's public key)."""

ZAP_ENDPOINT = "inproc://zeromq.zap.01"
CURVE_MESSAGE_OVERHEAD = 33
"""Bytes CURVE adds to a frame on the wire (command name, nonce, MAC, flags)."""


# ---------------------------------------------------------------- key files


@dataclass(frozen=True)
class ClientKeys:
    """A client socket's keys: its own pair and its server's public key (z85 text)."""

    role: str
    public: bytes
    secret: bytes = field(repr=False)
    server: bytes = b""


@dataclass(frozen=True)
class ServerKeys:
    """A server socket's keys: its own pair and the admitted client keys with their roles."""

    name: str
    public: bytes
    secret: bytes = field(repr=False)
    clients: dict[bytes, str] = field(default_factory=dict)


def _certificate(name: str, public: bytes, secret: bytes | None) -> str:
    kind = "secret key: keep it private" if secret else "public key"
    lines = [f"#   colloidnav key set: {name} ({kind})", "metadata", f'    name = "{name}"',
             "curve", f'    public-key = "{public.decode()}"']
    if secret:
        lines.append(f'    secret-key = "{secret.decode()}"')
    return "\n".join(lines) + "\n"


def _write(path: Path, text: str, mode: int, owner: tuple[int, int] | None) -> None:
    """Write whole or not at all; the file has `mode` from its first byte on."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        os.fchmod(fd, mode)
        if owner is not None:
            os.fchown(fd, *owner)
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def key_files(directory: Path) -> list[Path]:
    """Every file of a key set in `directory` (public first, then secret, per party)."""
    return [directory / f"{n}{ext}" for n in NAMES for ext in (".key", ".key_secret")]


def make_key_set(
    directory: Path, *, force: bool = False, owner: tuple[int, int] | None = None
) -> list[Path]:
    """Fresh key pairs for every party in `directory`; UsageError where it holds a set
    already (unless force) or cannot be written."""
    directory = Path(directory)
    files = key_files(directory)
    if not force and any(f.exists() for f in files):
        raise UsageError(f"{directory} holds a key set already; pass --force to replace it "
                         "(every process then needs the new keys)")
    try:
        directory.mkdir(parents=True, exist_ok=True)
        for name in NAMES:
            public, secret = zmq.curve_keypair()
            _write(directory / f"{name}.key", _certificate(name, public, None), 0o644, owner)
            _write(directory / f"{name}.key_secret", _certificate(name, public, secret), 0o600,
                   owner)
    except OSError as exc:
        raise UsageError(f"cannot write a key set to {directory}: "
                         f"{exc.strerror or exc}") from None
    return files


def _valid_key(key: bytes | None) -> bool:
    try:
        return key is not None and len(key) == 40 and len(z85.decode(key)) == 32
    except (ValueError, TypeError):
        return False


def read_key(path: Path, *, secret: bool = False) -> tuple[bytes, bytes | None]:
    """(public, secret or None) from a certificate; UsageError where it is missing, unreadable
    or damaged (a secret that does not belong to its public key included)."""
    path = Path(path)
    try:
        public, secret_key = zmq.auth.load_certificate(path)
    except OSError as exc:
        if not path.exists():
            raise UsageError(f"key file {path} is missing (make a key set with "
                             "`colloidnav keys --out DIR`)") from None
        raise UsageError(f"cannot read key file {path}: {exc.strerror or exc}") from None
    except (ValueError, UnicodeDecodeError):
        raise UsageError(f"key file {path} is damaged: no public key in it") from None
    if not _valid_key(public):
        raise UsageError(f"key file {path} is damaged: its public key is not a CURVE key")
    if secret:
        if secret_key is None:
            raise UsageError(f"key file {path} is damaged: it holds no secret key")
        if not _valid_key(secret_key) or zmq.curve_public(secret_key) != public:
            raise UsageError(f"key file {path} is damaged: its secret key does not match "
                             "its public key")
    return public, secret_key if secret else None


def load_client(directory: Path, role: str, server: str) -> ClientKeys:
    """`role`'s keys for talking to `server` ("replay" or "weights")."""
    directory = Path(directory)
    public, secret = read_key(directory / f"{role}.key_secret", secret=True)
    server_public, _ = read_key(directory / f"{SERVERS[server]}.key")
    return ClientKeys(role, public, secret or b"", server_public)


def load_server(directory: Path, server: str) -> ServerKeys:
    """`server`'s own keys and the public keys of the roles it admits."""
    directory = Path(directory)
    name = SERVERS[server]
    public, secret = read_key(directory / f"{name}.key_secret", secret=True)
    clients = {read_key(directory / f"{role}.key")[0]: role for role in CLIENTS[server]}
    return ServerKeys(name, public, secret or b"", clients)


def check_key_set(directory: Path) -> None:
    """UsageError unless `directory` holds a whole, readable key set."""
    for path in key_files(Path(directory)):
        read_key(path, secret=path.suffix == ".key_secret")


# ---------------------------------------------------------------- ZAP and the monitor


class _ZapHandler:
    """The ZAP handler of one context: admits the client keys registered per domain. Its
    thread ends, closing its socket, when the context terminates or on `stop()`; the server
    sockets enforce their ZAP domain, so without a handler every handshake fails."""

    POLL_MS = 100
    """How often the thread looks at its stop flag while no handshake is waiting."""

    def __init__(self, context: zmq.Context) -> None:
        self.context = context
        self.domains: dict[bytes, dict[bytes, str]] = {}
        self.socket = context.socket(zmq.REP)
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.bind(ZAP_ENDPOINT)
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self._run, name="zap", daemon=True)
        self._thread.start()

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


class RateLimitedLog:
    """Log the first event at once, then at most one line per `interval_s` with the count."""

    def __init__(self, interval_s: float = 60.0) -> None:
        self.interval_s = interval_s
        self._last = -float("inf")
        self._unlogged = 0
        self._lock = threading.Lock()

    def __call__(self, emit: Callable[[int], None]) -> None:
        with self._lock:
            self._unlogged += 1
            now = time.monotonic()
            if now - self._last < self.interval_s:
                return
            count, self._unlogged, self._last = self._unlogged, 0, now
        emit(count)


# ---------------------------------------------------------------- sockets


def secure_server(
    sock: zmq.Socket, keys: ServerKeys | None,
    on_refused: Callable[[str], None] | None = None,
) -> None:
    """Make `sock` (before it binds) a CURVE server admitting only `keys.clients`, each
    message's User-Id its sender's role; on_refused(reason) hears of each refusal.
    No keys: left plain. Either way ZeroMQ disconnects a peer that sends a frame above
    the frame cap (MAX_FRAME_BYTES, or the socket's own MAXMSGSIZE where smaller) before any
    of it reaches the application."""
    limit = int(sock.getsockopt(zmq.MAXMSGSIZE))
    limit = p.MAX_FRAME_BYTES if limit < 0 else min(limit, p.MAX_FRAME_BYTES)
    if keys is None:
        sock.setsockopt(zmq.MAXMSGSIZE, limit)
        return
    # ZeroMQ bounds the encrypted MESSAGE command: the frame plus CURVE's fixed overhead.
    sock.setsockopt(zmq.MAXMSGSIZE, limit + CURVE_MESSAGE_OVERHEAD)
    handler = _zap(sock.context)
    domain = f"{keys.name}-{next(_domains)}".encode()
    handler.domains[domain] = {z85.decode(k): role for k, role in keys.clients.items()}
    sock.setsockopt(zmq.ZAP_DOMAIN, domain)
    # Without this, libzmq admits every client when no ZAP handler answers (fail open).
    sock.setsockopt(zmq.ZAP_ENFORCE_DOMAIN, 1)
    sock.setsockopt(zmq.CURVE_SECRETKEY, keys.secret)
    sock.setsockopt(zmq.CURVE_SERVER, 1)
    if on_refused is not None:
        _watch_handshakes(sock, on_refused)


def secure_client(sock: zmq.Socket, keys: ClientKeys | None, address: str = "") -> None:
    """Make `sock` (before it connects) a CURVE client of the server whose public key
    `keys.server` is; failed handshakes are logged (rate-limited). No keys: left plain."""
    if keys is None:
        return
    sock.setsockopt(zmq.CURVE_SERVERKEY, keys.server)
    sock.setsockopt(zmq.CURVE_PUBLICKEY, keys.public)
    sock.setsockopt(zmq.CURVE_SECRETKEY, keys.secret)
    limiter = RateLimitedLog()

    def failed(reason: str) -> None:
        limiter(lambda n: log.warning(
            "%s refused our %s key or is not the server of our key set (%s; %d times): "
            "do --keys of both sides come from one `colloidnav keys`?",
            address or "server", keys.role, reason, n))

    _watch_handshakes(sock, failed)


def role_of(frame: zmq.Frame) -> str:
    """The role of the client that sent `frame` on a secure server socket ("" if none)."""
    try:
        user = frame.get("User-Id")
    except zmq.ZMQError:
        return ""
    return user if isinstance(user, str) else ""


def permitted(role: str, msg: object) -> bool:
    """Whether `role` may send `msg` to the replay server."""
    return isinstance(msg, REQUESTS.get(role, ()))


def permitted_type(role: str, cls: type) -> bool:
    """Whether `role` may send messages of class `cls` to the replay server (checked from a
    frame's header, before its body is decoded)."""
    return issubclass(cls, REQUESTS.get(role, ()))


# ---------------------------------------------------------------- binding and flags


def bind_host(address: str) -> str | None:
    """The host of a ZeroMQ endpoint (None for ipc:// and inproc://), or a bare host."""
    scheme, sep, rest = address.partition("://")
    if not sep:
        return address.strip("[]")
    if scheme not in ("tcp", "ws", "wss"):
        return None
    return rest.rsplit(":", 1)[0].strip("[]")


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_bind(address: str, *, keys: bool, insecure: bool, what: str) -> None:
    """UsageError for binding a non-loopback address without keys (unless insecure)."""
    host = bind_host(address)
    if keys or insecure or host is None or is_loopback(host):
        return
    raise UsageError(f"refusing to bind {what} to {address} without --keys (anyone who reaches "
                     "it would be served): give --keys DIR from `colloidnav keys`, bind "
                     "127.0.0.1, or pass --insecure on a network you trust")


def add_key_arguments(parser: argparse.ArgumentParser) -> None:
    """--keys, --insecure and --metrics-addr, shared by the four services."""
    a = parser.add_argument
    a("--keys", type=Path, default=None, metavar="DIR",
      help="key set from `colloidnav keys`: talk CURVE-encrypted, to and from known keys "
           "only (this process reads only the files it needs)")
    a("--insecure", action="store_true",
      help="allow binding a non-loopback address without --keys (a network you trust)")
    a("--metrics-addr", default="127.0.0.1",
      help="address the Prometheus endpoint binds (0.0.0.0: every interface)")
