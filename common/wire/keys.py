"""Who may talk to the service: CURVE key sets, roles, and the sockets that use them.

A key set (`colloidnav keys --out DIR`) is one folder of ZeroMQ CURVE certificates, one pair
per party: `NAME.key` holds the public key, `NAME.key_secret` (mode 0600) the secret key too.
The parties are the two servers, `replay-server` (the replay's ROUTER) and `weights-server`
(the learner's weight PUB), and one client per role: `actor`, `learner`, `evaluator`.
Each process reads only the files it needs (`NEEDS`), so an actor on another machine gets
`actor.key_secret`, `replay-server.key` and `weights-server.key`, and nothing else.

Each actor may have a key of its own besides (`--actors N`: `actor-1` ... `actor-N`;
`colloidnav keys add-actor NAME`): `DIR/actors/NAME.key` and `DIR/actors/NAME.key_secret`,
NAME of letters, digits, `-` and `_`. Such an actor runs with `--keys DIR --key-name NAME`
and needs `actors/NAME.key_secret` with the two server keys; the shared `actor` key keeps
working. `colloidnav keys revoke NAME` moves both files to `DIR/revoked/` (a name once
used is never given again). The servers re-read `DIR/actors/` about once a second when
anything in it changed (names and mtimes compared; `common.wire.zap`), so a revoked key is
refused at its next handshake; the replay also refuses, per message, what a connection whose
key is no longer admitted sends (`Admission.admits`), as `forbidden`.

A server socket is a CURVE server whose ZAP handler (one thread per context, RFC 27) admits
the public keys of its key set and names each one's User-Id: its role (`actor`, `learner`,
`evaluator`), or `actor:NAME` for an actor's own key. The replay reads it per message:
`role_of` gives the role, checked against `REQUESTS`, and `sender_of` the key's name (`NAME`,
or the role for a shared key), under which the replay's chunk ledger keeps the actor's
chunk ids. The socket enforces its ZAP domain, so it fails closed: with no handler to
answer, no client gets in. Every server socket (secure or plain) disconnects a peer sending
a frame above the frame cap. Connections refused at the handshake, for an unknown key or for
no keys at all, are reported to the server's callback from a socket-monitor thread. A client
socket knows its server's public key, so it talks only to the holder of that server's secret
key (a rogue publisher's weights never arrive).
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import zmq
import zmq.auth
from zmq.utils import z85

from colloidnav.common.cliutil import UsageError
from colloidnav.common.wire import protocol as p
from colloidnav.common.wire.binding import (  # noqa: F401  (re-exported)
    add_key_arguments,
    bind_host,
    check_bind,
    check_metrics_bind,
    is_loopback,
)
from colloidnav.common.wire.zap import Admission, _domains, _watch_handshakes, _zap
from colloidnav.common.wire.zap import _zap_handlers as _zap_handlers  # (tests use it)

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

ACTORS_DIR = "actors"
"""The sub-folder of a key set holding the actors' own key pairs (`NAME.key`, `.key_secret`)."""
REVOKED_DIR = "revoked"
"""Where `colloidnav keys revoke NAME` moves an actor's pair: no server admits it again."""
ACTOR_NAME = re.compile(r"[A-Za-z0-9_-]{1,64}")
"""An actor key's name: letters, digits, - and _ (at most 64)."""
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
    name: str = ""
    """The key's name: an actor's own (`actor-3`), or "" for its role's shared key."""


@dataclass(frozen=True)
class ServerKeys:
    """A server socket's keys: its own pair and the admitted client keys (z85) with their
    ZAP User-Ids (`user_id`); with `directory`, the actors' own keys are re-read from its
    actors/ folder while the server runs."""

    name: str
    public: bytes
    secret: bytes = field(repr=False)
    clients: dict[bytes, str] = field(default_factory=dict)
    directory: Path | None = None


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


def user_id(role: str, name: str = "") -> str:
    """The ZAP User-Id of a key: its role, or `actor:NAME` for an actor's own key."""
    return f"{role}:{name}" if name else role


def _write_pair(directory: Path, name: str, owner: tuple[int, int] | None) -> list[Path]:
    public, secret = zmq.curve_keypair()
    _write(directory / f"{name}.key", _certificate(name, public, None), 0o644, owner)
    _write(directory / f"{name}.key_secret", _certificate(name, public, secret), 0o600, owner)
    return [directory / f"{name}.key", directory / f"{name}.key_secret"]


def actor_names(directory: Path, folder: str = ACTORS_DIR) -> list[str]:
    """The names of the actor keys in a key set's actors/ (or revoked/) folder, sorted."""
    sub = Path(directory) / folder
    if not sub.is_dir():
        return []
    return sorted(f.name[:-len(".key")] for f in sub.iterdir()
                  if f.name.endswith(".key") and ACTOR_NAME.fullmatch(f.name[:-len(".key")]))


def check_actor_name(name: str) -> None:
    if not ACTOR_NAME.fullmatch(name):
        raise UsageError(f"bad actor key name {name!r}: letters, digits, - and _ only "
                         "(at most 64)")


def make_key_set(
    directory: Path, *, force: bool = False, owner: tuple[int, int] | None = None,
    actors: int = 0,
) -> list[Path]:
    """Fresh key pairs for every party in `directory`, and `actors` actor keys of their own
    (`actor-1` ... in actors/); UsageError where it holds a set already (unless force: then
    the actors' own keys there are replaced too) or cannot be written."""
    directory = Path(directory)
    files = key_files(directory)
    if actors < 0:
        raise UsageError(f"--actors must be 0 or more, not {actors}")
    if not force and (any(f.exists() for f in files) or actor_names(directory)):
        raise UsageError(f"{directory} holds a key set already; pass --force to replace it "
                         "(every process then needs the new keys)")
    try:
        directory.mkdir(parents=True, exist_ok=True)
        for name in NAMES:
            _write_pair(directory, name, owner)
        for old in actor_names(directory):  # --force: the old set's actors are out too
            for ext in (".key", ".key_secret"):
                with contextlib.suppress(FileNotFoundError):
                    (directory / ACTORS_DIR / f"{old}{ext}").unlink()
        if actors:
            (directory / ACTORS_DIR).mkdir(exist_ok=True)
            for i in range(1, actors + 1):
                files += _write_pair(directory / ACTORS_DIR, f"actor-{i}", owner)
    except OSError as exc:
        raise UsageError(f"cannot write a key set to {directory}: "
                         f"{exc.strerror or exc}") from None
    return files


def add_actor_key(
    directory: Path, name: str, *, owner: tuple[int, int] | None = None
) -> list[Path]:
    """A fresh key pair of actor `name` in an existing key set's actors/ folder; UsageError
    for a bad name, a name in use or once revoked, or no key set in `directory`."""
    directory = Path(directory)
    check_actor_name(name)
    if not (directory / "actor.key").exists():
        raise UsageError(f"{directory} holds no key set (make one with "
                         "`colloidnav keys --out DIR`)")
    if name in actor_names(directory) or name in actor_names(directory, REVOKED_DIR):
        raise UsageError(f"actor key {name} exists already in {directory} (revoked names "
                         "are never given again): choose another name")
    try:
        (directory / ACTORS_DIR).mkdir(exist_ok=True)
        return _write_pair(directory / ACTORS_DIR, name, owner)
    except OSError as exc:
        raise UsageError(f"cannot write actor key {name} to {directory}: "
                         f"{exc.strerror or exc}") from None


def revoke_actor_key(directory: Path, name: str) -> Path:
    """Move actor `name`'s pair from actors/ to revoked/ (servers refuse it within seconds);
    UsageError for a name not in actors/."""
    directory = Path(directory)
    check_actor_name(name)
    if name not in actor_names(directory):
        gone = "revoked already" if name in actor_names(directory, REVOKED_DIR) else "unknown"
        raise UsageError(f"actor key {name} is {gone} in {directory} (actor keys there: "
                         f"{', '.join(actor_names(directory)) or 'none'})")
    revoked = directory / REVOKED_DIR
    try:
        revoked.mkdir(exist_ok=True)
        os.replace(directory / ACTORS_DIR / f"{name}.key", revoked / f"{name}.key")
        with contextlib.suppress(FileNotFoundError):
            os.replace(directory / ACTORS_DIR / f"{name}.key_secret",
                       revoked / f"{name}.key_secret")
    except OSError as exc:
        raise UsageError(f"cannot revoke actor key {name} in {directory}: "
                         f"{exc.strerror or exc}") from None
    return revoked / f"{name}.key"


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


def load_client(directory: Path, role: str, server: str, name: str = "") -> ClientKeys:
    """`role`'s keys for talking to `server` ("replay" or "weights"): its role's shared key,
    or with `name` an actor's own key (actors/NAME.key_secret)."""
    directory = Path(directory)
    path = directory / f"{role}.key_secret"
    if name:
        check_actor_name(name)
        if role != "actor":
            raise UsageError(f"only actors have keys of their own, not the {role} role")
        path = directory / ACTORS_DIR / f"{name}.key_secret"
        if not path.exists() and name in actor_names(directory, REVOKED_DIR):
            raise UsageError(f"actor key {name} is revoked in {directory}")
    public, secret = read_key(path, secret=True)
    server_public, _ = read_key(directory / f"{SERVERS[server]}.key")
    return ClientKeys(role, public, secret or b"", server_public, name)


def load_actor_keys(directory: Path) -> dict[bytes, str]:
    """The public keys (z85) of the actors' own keys in `directory`/actors with their User-Ids;
    a damaged or unreadable file is logged and left out."""
    clients: dict[bytes, str] = {}
    for name in actor_names(directory):
        try:
            public, _ = read_key(Path(directory) / ACTORS_DIR / f"{name}.key")
        except UsageError as exc:
            log.error("actor key %s left out: %s", name, exc)
            continue
        clients[public] = user_id("actor", name)
    return clients


def load_server(directory: Path, server: str) -> ServerKeys:
    """`server`'s own keys and the public keys of the roles it admits (the actors' own keys
    among them where it admits actors)."""
    directory = Path(directory)
    name = SERVERS[server]
    public, secret = read_key(directory / f"{name}.key_secret", secret=True)
    clients = {read_key(directory / f"{role}.key")[0]: role for role in CLIENTS[server]}
    if "actor" in CLIENTS[server]:
        clients.update(load_actor_keys(directory))
    return ServerKeys(name, public, secret or b"", clients, directory)


def check_key_set(directory: Path) -> None:
    """UsageError unless `directory` holds a whole, readable key set."""
    for path in key_files(Path(directory)):
        read_key(path, secret=path.suffix == ".key_secret")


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
) -> Admission | None:
    """Make `sock` (before it binds) a CURVE server admitting only `keys.clients` (and, with
    `keys.directory`, the actors' own keys as they are in its actors/ folder now), each
    message's User-Id its sender's (`role_of`, `sender_of`); on_refused(reason) hears of each
    refusal. Returns what tells whether a User-Id is still admitted. No keys: left plain
    (None). Either way ZeroMQ disconnects a peer that sends a frame above the frame cap
    (MAX_FRAME_BYTES, or the socket's own MAXMSGSIZE where smaller) before any of it reaches
    the application."""
    limit = int(sock.getsockopt(zmq.MAXMSGSIZE))
    limit = p.MAX_FRAME_BYTES if limit < 0 else min(limit, p.MAX_FRAME_BYTES)
    if keys is None:
        sock.setsockopt(zmq.MAXMSGSIZE, limit)
        return None
    # ZeroMQ bounds the encrypted MESSAGE command: the frame plus CURVE's fixed overhead.
    sock.setsockopt(zmq.MAXMSGSIZE, limit + CURVE_MESSAGE_OVERHEAD)
    handler = _zap(sock.context)
    domain = f"{keys.name}-{next(_domains)}".encode()
    directory = keys.directory
    if directory is None or "actor" not in keys.clients.values():
        handler.register(domain, keys.clients)
    else:  # the actors' own keys as the key set's actors/ folder holds them, each time
        shared = {key: uid for key, uid in keys.clients.items() if ":" not in uid}
        handler.register(domain, keys.clients, Path(directory) / ACTORS_DIR,
                         lambda: {**shared, **load_actor_keys(directory)})
    sock.setsockopt(zmq.ZAP_DOMAIN, domain)
    # Without this, libzmq admits every client when no ZAP handler answers (fail open).
    sock.setsockopt(zmq.ZAP_ENFORCE_DOMAIN, 1)
    sock.setsockopt(zmq.CURVE_SECRETKEY, keys.secret)
    sock.setsockopt(zmq.CURVE_SERVER, 1)
    if on_refused is not None:
        _watch_handshakes(sock, on_refused)
    return Admission(handler, domain)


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


def user_of(frame: zmq.Frame) -> str:
    """The ZAP User-Id of the client that sent `frame` on a secure server socket ("" if
    none): `role`, or `actor:NAME` for an actor's own key."""
    try:
        user = frame.get("User-Id")
    except zmq.ZMQError:
        return ""
    return user if isinstance(user, str) else ""


def role_of(frame: zmq.Frame) -> str:
    """The role of the client that sent `frame` on a secure server socket ("" if none)."""
    return user_of(frame).partition(":")[0]


def sender_of(frame: zmq.Frame) -> str:
    """The name of the key that sent `frame` on a secure server socket: an actor's own
    (`actor-3`), else its role's shared key (`actor`, `learner`); "" if none."""
    return sender_name(user_of(frame))


def sender_name(user: str) -> str:
    """The key's name in a User-Id (`actor:actor-3` -> `actor-3`, `learner` -> `learner`)."""
    role, _, name = user.partition(":")
    return name or role


def permitted(role: str, msg: object) -> bool:
    """Whether `role` may send `msg` to the replay server."""
    return isinstance(msg, REQUESTS.get(role, ()))


def permitted_type(role: str, cls: type) -> bool:
    """Whether `role` may send messages of class `cls` to the replay server (checked from a
    frame's header, before its body is decoded)."""
    return issubclass(cls, REQUESTS.get(role, ()))
