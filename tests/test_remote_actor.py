"""An actor on another machine joins `colloidnav train --host`: two network namespaces joined
by a veth pair stand for the two machines (root only; the test skips where namespaces cannot
be made). The training binds its veth address with the run's keys; the printed join command,
run in the other namespace, stores transitions in the replay; an actor without keys and one
whose own key was revoked store nothing."""

from __future__ import annotations

import csv
import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from colloidnav.services.launcher.addresses import ServiceAddresses

pytestmark = pytest.mark.slow


def sh(*cmd: str) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=30)


@pytest.fixture
def two_hosts() -> Iterator[tuple[str, str, str]]:
    """(server namespace, actor namespace, the server's address on the link)."""
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root")
    tag = uuid.uuid4().hex[:6]
    server, actor = f"cn-srv-{tag}", f"cn-act-{tag}"
    if sh("ip", "netns", "add", server).returncode != 0:
        pytest.skip("cannot make network namespaces here (ip netns add failed)")
    try:
        steps = [
            ("ip", "netns", "add", actor),
            ("ip", "link", "add", f"vs{tag}", "type", "veth", "peer", "name", f"va{tag}"),
            ("ip", "link", "set", f"vs{tag}", "netns", server),
            ("ip", "link", "set", f"va{tag}", "netns", actor),
            ("ip", "-n", server, "addr", "add", "10.213.7.1/24", "dev", f"vs{tag}"),
            ("ip", "-n", actor, "addr", "add", "10.213.7.2/24", "dev", f"va{tag}"),
            ("ip", "-n", server, "link", "set", f"vs{tag}", "up"),
            ("ip", "-n", actor, "link", "set", f"va{tag}", "up"),
            ("ip", "-n", server, "link", "set", "lo", "up"),
            ("ip", "-n", actor, "link", "set", "lo", "up"),
        ]
        for step in steps:
            done = sh(*step)
            if done.returncode != 0:
                pytest.skip(f"cannot link the namespaces: {' '.join(step)}: {done.stderr}")
        yield server, actor, "10.213.7.1"
    finally:
        sh("ip", "netns", "del", server)
        sh("ip", "netns", "del", actor)


def replay_size(run: Path) -> float:
    path = run / "progress.csv"
    if not path.exists():
        return 0.0
    with open(path) as f:
        rows = [r for r in csv.DictReader(f) if r["replay_size"]]
    return float(rows[-1]["replay_size"]) if rows else 0.0


def in_ns(ns: str, args: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen(["ip", "netns", "exec", ns, *args], stdout=log.open("w"),
                            stderr=subprocess.STDOUT, start_new_session=True)


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def test_an_actor_in_another_namespace_joins_with_the_printed_command(
        two_hosts: tuple[str, str, str], tmp_path: Path) -> None:
    server, actor_ns, address = two_hosts
    run = tmp_path / "run"
    train = in_ns(server, [sys.executable, "-m", "colloidnav", "train", "--host", address,
                           "--replay-port", "45555", "--actors", "0", "--no-evaluator",
                           "--duration", "240", "--run-dir", str(run), "--progress-interval",
                           "1", "--set", "actor.num_envs=8"], tmp_path / "train.log")
    procs = [train]
    try:
        for _ in range(120):
            state = run / "run.json"
            if state.exists() and (run / "progress.csv").exists():
                break
            time.sleep(0.5)
        info = json.loads((run / "run.json").read_text())
        assert info["replay"] == f"tcp://{address}:45555"
        assert info["learner"].startswith(f"tcp://{address}:")
        join = shlex.split(info["join"])
        assert join[:2] == ["colloidnav", "actor"] and address in info["join"]
        actor_cmd = [sys.executable, "-m", "colloidnav", *join[1:], "--actor-id", "7",
                     "--metrics-port", "19100"]

        keyless = [a for a in actor_cmd if a not in ("--keys", info["keys"])]
        thief = in_ns(actor_ns, keyless, tmp_path / "keyless.log")
        procs.append(thief)
        # Until the replay has refused its handshake (a WARNING line in its log, the first at
        # once), rather than a fixed 15 s: then it must still be trying, having stored nothing.
        replay_log = run / "logs" / "replay.log"
        deadline = time.monotonic() + 90
        while "refused a connection" not in (
                replay_log.read_text() if replay_log.exists() else ""):
            assert time.monotonic() < deadline, "the replay never refused the keyless actor"
            assert thief.poll() is None, (tmp_path / "keyless.log").read_text()[-2000:]
            time.sleep(0.5)
        time.sleep(2)  # a few more refused attempts, and a progress row (interval 1 s) after
        assert thief.poll() is None  # it keeps trying: the handshake never completes
        assert replay_size(run) == 0, "an actor without keys stored transitions"
        stop(thief)

        # An actor key of its own, copied to the other machine, then revoked on this one.
        keys = Path(info["keys"])
        for action in ("add-actor", "revoke"):
            done = subprocess.run([sys.executable, "-m", "colloidnav", "keys", action,
                                   "remote-1", "--out", str(keys)], capture_output=True,
                                  text=True, timeout=60)
            assert done.returncode == 0, done.stderr
            if action == "add-actor":
                shutil.copytree(keys, tmp_path / "remote-keys")
        revoked_cmd = [a if a != info["keys"] else str(tmp_path / "remote-keys")
                       for a in actor_cmd] + ["--key-name", "remote-1"]
        revoked = in_ns(actor_ns, revoked_cmd, tmp_path / "revoked.log")
        procs.append(revoked)
        time.sleep(12)  # the replay re-reads its key folder each second
        assert revoked.poll() is None, (tmp_path / "revoked.log").read_text()[-2000:]
        assert replay_size(run) == 0, "an actor with a revoked key stored transitions"
        stop(revoked)

        joined = in_ns(actor_ns, actor_cmd, tmp_path / "actor.log")
        procs.append(joined)
        deadline = time.monotonic() + 120
        while replay_size(run) == 0 and time.monotonic() < deadline:
            assert joined.poll() is None, (tmp_path / "actor.log").read_text()[-2000:]
            time.sleep(1)
        assert replay_size(run) > 0, (tmp_path / "actor.log").read_text()[-2000:]
    finally:
        for proc in reversed(procs):
            stop(proc)


def test_the_addresses_refuse_what_cannot_be_bound() -> None:
    from colloidnav.common.cliutil import UsageError

    with pytest.raises(UsageError, match="IPv4"):
        ServiceAddresses.choose("not-an-address")
    with pytest.raises(UsageError, match="must differ"):
        ServiceAddresses.choose("127.0.0.1", 45000, 45000)
    with pytest.raises(UsageError, match="cannot bind"):
        ServiceAddresses.choose("192.0.2.77")  # TEST-NET-1: not an address of this machine
    every = ServiceAddresses.choose("0.0.0.0", 45001, 45002)
    assert every.replay_bind == "tcp://0.0.0.0:45001"
    assert every.replay_local == "tcp://127.0.0.1:45001"
    assert every.replay_reach == f"tcp://{every.reach_host}:45001"
