"""The faults `colloidnav bench chaos` injects into a live run from outside it (kills,
damaged files, a full disk, bad input, frozen processes), one function per kind, and the
context and helpers every fault module shares.

Each fault takes the `Chaos` context, does its damage and returns (expected, evidence):
`expected` is whether the run handled it as it should (the killed service back under a new
pid, the damaged file set aside, the bad input refused and counted); the benchmark then
checks separately that learner updates and actor env steps grow after it.
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import zmq

from colloidnav.common.agent.network import build_network, state_dict_to_numpy
from colloidnav.common.files import BAD_SUFFIX
from colloidnav.common.metrics import total
from colloidnav.common.wire import protocol as p
from colloidnav.services.bench.liverun import LiveRun, Service
from colloidnav.services.bench.loopfs import fill

if TYPE_CHECKING:
    from colloidnav.common.wire.keys import ClientKeys

Evidence = dict[str, object]


@dataclass
class Chaos:
    """What the faults need: the live run, its addresses and settings, a seeded rng."""

    run: LiveRun
    rng: np.random.Generator
    replay_address: str
    weights_address: str
    arch: str
    width: int
    loop_mounted: bool
    keys_dir: Path | None = None
    disk_full_s: float = 20.0
    agent_dir: Path | None = None
    """Where the in-process faults are asked for (`chaos_agent`), None if not installed."""
    notes: list[str] = field(default_factory=list)
    extra_acknowledged: int = 0
    """Transitions the faults themselves had acknowledged (spoofed inserts)."""
    destroyed: int = 0
    """Acknowledged transitions a fault destroyed on purpose (a damaged log record)."""
    victim_chunks_dropped: int = 0
    """Chunks of a spoofed actor that the replay dropped as duplicates."""

    def pick(self, role: str) -> Service:
        services = self.run.by_role(role)
        if not services:
            raise RuntimeError(f"the run has no {role}")
        return services[int(self.rng.integers(len(services)))]

    def counter(self, name: str, metric: str, **labels: str) -> float:
        m = self.run.metrics(self.run.service(name)) or {}
        return float(sum(v for lab, v in m.get(metric, [])
                         if all(lab.get(k) == x for k, x in labels.items())))


def client_keys(keys_dir: Path | None, role: str, server: str) -> dict:
    """`{"keys": ...}` for a client of `server` ("replay" or "weights") in `role`, from the
    run's key set; `{}` for a run without keys."""
    if keys_dir is None:
        return {}
    from colloidnav.common.wire.keys import load_client

    return {"keys": load_client(keys_dir, role, server)}


def raw_client(
    ctx: Chaos, kind: int, address: str, keys: ClientKeys | None = None
) -> zmq.Socket[bytes]:
    """A raw client socket, a CURVE client with `keys` if given."""
    sock: zmq.Socket[bytes] = zmq.Context.instance().socket(kind)
    sock.setsockopt(zmq.LINGER, 0)
    if keys is not None:
        from colloidnav.common.wire.keys import secure_client

        secure_client(sock, keys, address)
    sock.connect(address)
    return sock


def wait_new_pid(run: LiveRun, name: str, old: int | None, timeout: float = 90.0) -> int | None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        s = run.service(name)
        if s.pid and s.pid != old and s.alive:
            return s.pid
        time.sleep(0.5)
    return None


def kill(ctx: Chaos, service: Service) -> Evidence:
    before = ctx.run.metrics(service, 1.0) or {}  # its last counters, read just before it dies
    os.kill(service.require_pid(), signal.SIGKILL)
    new = wait_new_pid(ctx.run, service.name, service.pid)
    evidence: Evidence = {"service": service.name, "killed_pid": service.pid, "new_pid": new,
                          "restarts": ctx.run.service(service.name).restarts}
    if service.role == "replay" and new:  # what the restore brought back
        size = "colloidnav_replay_size"
        wait_for(lambda: ctx.run.metrics(ctx.run.service(service.name)) is not None, 30)
        size_before, size_after = total(before, size), ctx.counter(service.name, size)
        evidence.update(size_before=size_before, size_after=size_after,
                        went_on=size_after >= size_before)
    if service.role == "learner" and new:  # the resumed learner's versions go on above
        version = "colloidnav_learner_weights_version"
        version_before = total(before, version)
        wait_for(lambda: ctx.counter(service.name, version) > version_before, 60)
        version_after = ctx.counter(service.name, version)
        evidence.update(version_before=version_before, version_after=version_after,
                        went_on=version_after > version_before)
    return evidence


def kill_service(role: str) -> Callable[[Chaos], tuple[bool, Evidence]]:
    def fault(ctx: Chaos) -> tuple[bool, Evidence]:
        evidence = kill(ctx, ctx.pick(role))
        # a restarted learner that resumed below the versions actors have seen, or a
        # replay that did not restore its size from its log, did not survive
        survived = evidence["new_pid"] is not None and evidence.get("went_on", True) is True
        return survived, evidence
    fault.__doc__ = f"kill -9 of the {role}; the launcher restarts it"
    return fault


def _corrupt(path: Path, rng: np.random.Generator) -> None:
    """Keep the first half of the file, then random bytes to its old length."""
    size = path.stat().st_size
    with open(path, "r+b") as f:
        f.seek(size // 2)
        f.write(rng.bytes(size - size // 2))


def wait_for(predicate: Callable[[], bool], timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.5)
    return predicate()


def wait_count(ctx: Chaos, name: str, metric: str, timeout: float = 60.0,
                **labels: str) -> float:
    """The restarted service's counter once it is at least 1 (or after the timeout)."""
    wait_for(lambda: ctx.counter(name, metric, **labels) >= 1, timeout)
    return ctx.counter(name, metric, **labels)


def _damage_then_kill(ctx: Chaos, path: Path, service: str, errors_metric: str,
                      log_word: str) -> tuple[bool, Evidence]:
    """Damage `path`, kill `service`: its restart must set the file aside, count a restore
    error and fall back to the previous good file."""
    _corrupt(path, ctx.rng)
    evidence = kill(ctx, ctx.run.service(service))
    bad = path.with_name(path.name + BAD_SUFFIX)
    errors = 0.0
    if evidence["new_pid"]:
        errors = wait_count(ctx, service, errors_metric, op="restore")
    evidence.update(set_aside=bad.exists(), restore_errors=errors,
                    **{log_word: last_line(ctx.run.run_dir / "logs" / f"{service}.log",
                                            log_word)})
    return bool(evidence["new_pid"]) and bad.exists() and errors >= 1, evidence


def corrupt_checkpoint(ctx: Chaos) -> tuple[bool, Evidence]:
    """The newest checkpoint damaged, then the learner killed: it must restore the previous."""
    folder = ctx.run.run_dir / "checkpoints"
    listed = lambda: sorted(folder.glob("ckpt-*.pt"))  # noqa: E731
    if not wait_for(lambda: len(listed()) >= 2, 120):
        return False, {"error": "fewer than 2 checkpoints to fall back on"}
    newest = listed()[-1]
    survived, evidence = _damage_then_kill(
        ctx, newest, "learner", "colloidnav_learner_checkpoint_errors_total", "resumed")
    evidence["corrupted"] = newest.name
    return survived, evidence


def corrupt_snapshot(ctx: Chaos) -> tuple[bool, Evidence]:
    """The replay snapshot damaged, then the replay killed: it restores the previous one."""
    path = ctx.run.run_dir / "replay" / "replay-snapshot.npz"
    if not wait_for(path.exists, 60):
        return False, {"error": "no replay snapshot"}
    return _damage_then_kill(ctx, path, "replay", "colloidnav_replay_snapshot_errors_total",
                             "restored")


def last_line(log: Path, word: str) -> str | None:
    try:
        lines = [line for line in log.read_text(errors="replace").splitlines() if word in line]
    except OSError:
        return None
    return lines[-1][-160:] if lines else None


def disk_full(ctx: Chaos) -> tuple[bool, Evidence]:
    """The run folder's filesystem filled for a while, then freed."""
    if not ctx.loop_mounted:
        return False, {"skipped": "the run folder is not on a loop filesystem"}
    filler = ctx.run.run_dir / "filler"
    write_errors = lambda: (  # noqa: E731
        ctx.counter("learner", "colloidnav_learner_checkpoint_errors_total", op="write")
        + ctx.counter("replay", "colloidnav_replay_snapshot_errors_total", op="write"))
    before, during0 = write_errors(), ctx.run.poll()
    try:
        written = fill(filler)
        time.sleep(ctx.disk_full_s)
        during1 = ctx.run.poll()
        after = write_errors()
    finally:
        filler.unlink(missing_ok=True)
    evidence: Evidence = {"filler_mb": round(written / 2**20, 1), "full_s": ctx.disk_full_s,
                "write_errors_counted": after - before, "launcher_alive": ctx.run.running(),
                "updates_while_full": during1["updates"] - during0["updates"],
                "env_steps_while_full": during1["env_steps"] - during0["env_steps"]}
    return ctx.run.running() and after > before, evidence


def _bad_chunks(width: int) -> list[tuple[str, p.TransitionChunk]]:
    n = 8
    chunks = []
    for what in ("reward NaN", "pose inf", "goal NaN", "reward 1e9", "pose x 1e12"):
        zeros = np.zeros((n, width, width), dtype=np.uint8)
        chunk = p.make_chunk(
            ids=np.arange(n) + (1 << 62), actor_id=999, episode_id=np.zeros(n), step=np.arange(n),
            weights_version=0, image=zeros, next_image=zeros, pose=np.zeros((n, 3)),
            next_pose=np.zeros((n, 3)), goal=np.ones((n, 2)), action=0, reward=0.0,
            terminated=False, truncated=False, width=width)
        field_name, value = {"reward NaN": ("reward", np.nan), "pose inf": ("pose", np.inf),
                             "goal NaN": ("goal", np.nan), "reward 1e9": ("reward", 1e9),
                             "pose x 1e12": ("pose", 1e12)}[what]
        getattr(chunk, field_name)[n // 2] = value  # after the constructor's validation
        chunks.append((what, chunk))
    return chunks


def bad_chunks(ctx: Chaos) -> tuple[bool, Evidence]:
    """Chunks with non-finite and absurd values sent to the replay: refused and counted."""
    metric = "colloidnav_replay_rejected_messages_total"
    before = {r: ctx.counter("replay", metric, reason=r) for r in ("non_finite", "bad_value")}
    keys = client_keys(ctx.keys_dir, "actor", "replay").get("keys")
    sock = raw_client(ctx, zmq.DEALER, ctx.replay_address, keys)  # as an actor of the run
    replies: dict[str, str] = {}
    try:
        chunks = _bad_chunks(ctx.width)
        for rid, (_, chunk) in enumerate(chunks, 1):
            sock.send(p.encode(p.InsertRequest(rid, chunk)))
        deadline = time.monotonic() + 10
        while len(replies) < len(chunks) and time.monotonic() < deadline:
            if sock.poll(500):
                msg = p.decode_message(sock.recv())
                if isinstance(msg, p.ErrorReply):
                    replies[chunks[msg.rid - 1][0]] = msg.reason
                elif isinstance(msg, p.Ack):
                    replies[chunks[msg.rid - 1][0]] = "accepted"
    finally:
        sock.close(0)
    after = {r: ctx.counter("replay", metric, reason=r) for r in before}
    counted = sum(after.values()) - sum(before.values())
    refused = len(replies) == len(chunks) and "accepted" not in replies.values()
    return refused and counted >= len(chunks), {"sent": len(chunks), "replies": replies,
                                                "counted": counted}


def wrong_shape_weights(ctx: Chaos) -> tuple[bool, Evidence]:
    """A stand-in learner publishes weights of another network shape for a few seconds.

    The launcher is paused so that it does not restart the learner meanwhile; the learner is
    killed, its weights port taken by the stand-in, then given back."""
    learner = ctx.run.service("learner")
    version = ctx.counter("learner", "colloidnav_learner_weights_version") + 1
    restarts0 = {s.name: s.restarts for s in ctx.run.services()}
    tensors = {k: np.concatenate([v, v], axis=0) if v.ndim else v
               for k, v in state_dict_to_numpy(build_network(ctx.arch, ctx.width)).items()}
    os.kill(ctx.run.launcher_pid, signal.SIGSTOP)
    try:
        os.kill(learner.require_pid(), signal.SIGKILL)
        time.sleep(0.5)
        sock: zmq.Socket[bytes] = zmq.Context.instance().socket(zmq.PUB)
        sock.setsockopt(zmq.LINGER, 0)
        if ctx.keys_dir is not None:  # the stand-in holds the learner's weights key
            from colloidnav.common.wire.keys import load_server, secure_server

            secure_server(sock, load_server(ctx.keys_dir, "weights"))
        try:
            sock.bind(ctx.weights_address)
            for _ in range(20):
                sock.send(p.encode(p.Weights(int(version), ctx.arch, tensors, {"updates": 0})))
                time.sleep(0.2)
        finally:
            sock.close(0)
    finally:
        os.kill(ctx.run.launcher_pid, signal.SIGCONT)
    new = wait_new_pid(ctx.run, "learner", learner.pid)
    time.sleep(2.0)
    crashed = [s.name for s in ctx.run.services()
               if s.role in ("actor", "evaluator") and s.restarts > restarts0.get(s.name, 0)]
    refused = sum(total(m, name) for s in ctx.run.services() if s.role in ("actor", "evaluator")
                  for m in [ctx.run.metrics(s) or {}] for name in m
                  if name.endswith("_weights_refused_total"))
    return new is not None and not crashed and refused >= 1, {
        "published_version": int(version), "shapes": "every tensor's first axis doubled",
        "crashed": crashed, "refusals_counted": refused, "learner_new_pid": new}


def info_answered(sock: zmq.Socket[bytes], wait_ms: int = 3000) -> bool:
    """Ask for the replay's info on `sock`, then close it: whether a reply came in time."""
    try:
        sock.send(p.encode(p.InfoRequest(1)))
        return bool(sock.poll(wait_ms))
    finally:
        sock.close(0)


def unauthorised_client(ctx: Chaos) -> tuple[bool, Evidence]:
    """A client with a key the run does not know asks the replay for its info."""
    if ctx.keys_dir is None:
        answered = info_answered(raw_client(ctx, zmq.DEALER, ctx.replay_address))
        return False, {"served": answered,
                       "note": "no keys: the replay serves any client that reaches its port"}
    from colloidnav.common.wire.keys import ClientKeys

    metric = "colloidnav_replay_auth_refused_total"
    before = ctx.counter("replay", metric)
    public, secret = zmq.curve_keypair()
    server = client_keys(ctx.keys_dir, "actor", "replay")["keys"].server
    keys = ClientKeys("actor", public, secret, server)
    answered = info_answered(raw_client(ctx, zmq.DEALER, ctx.replay_address, keys))
    wait_for(lambda: ctx.counter("replay", metric) > before, 10)
    counted = ctx.counter("replay", metric) - before
    return not answered and counted >= 1, {"served": answered, "refusals_counted": counted,
                                           "key": "a fresh CURVE key pair"}


def sigstop_learner(ctx: Chaos) -> tuple[bool, Evidence]:
    """The learner frozen (SIGSTOP) for some seconds, then resumed (SIGCONT)."""
    learner = ctx.run.service("learner")
    seconds = float(ctx.rng.uniform(3.0, 8.0))
    t0 = ctx.run.poll()
    os.kill(learner.require_pid(), signal.SIGSTOP)
    try:
        time.sleep(seconds)
        t1 = ctx.run.poll()
    finally:
        os.kill(learner.require_pid(), signal.SIGCONT)
    same = ctx.run.service("learner").pid == learner.pid
    return same, {"stopped_s": round(seconds, 1), "pid": learner.pid, "same_process": same,
                  "env_steps_while_stopped": t1["env_steps"] - t0["env_steps"]}
