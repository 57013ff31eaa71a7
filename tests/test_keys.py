"""Who may talk to the service: key sets, CURVE, the ZAP handler's roles, and bind checks.

Real processes and sockets on loopback: a replay server started with --keys, clients with
the right, an unknown or no key, weight publishers with the learner's and a rogue key.
"""

from __future__ import annotations

import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zmq

from colloidnav.common.cliutil import UsageError, free_port
from colloidnav.common.metrics import scrape
from colloidnav.common.wire import keys as k
from colloidnav.common.wire.replay_client import ReplayClient, ReplayError, ReplayUnavailable
from colloidnav.common.wire.weights import WeightsPublisher, WeightsSubscriber
from colloidnav.services.bench.replay import start_server, synthetic_chunk

from conftest import cli, one_line_error


@pytest.fixture(scope="module")
def key_dir(tmp_path_factory) -> Path:
    directory = tmp_path_factory.mktemp("keys")
    k.make_key_set(directory)
    return directory


def stranger(role: str, server_public: bytes) -> k.ClientKeys:
    """Keys that no key set knows, aimed at the right server."""
    public, secret = zmq.curve_keypair()
    return k.ClientKeys(role, public, secret, server_public)


# ---------------------------------------------------------------- the key set


def test_keys_command_makes_a_set_and_never_overwrites_one_by_accident(tmp_path):
    out = tmp_path / "keys"
    done = cli("keys", "--out", str(out))
    assert done.returncode == 0, done.stderr
    files = sorted(p.name for p in out.iterdir() if p.is_file())
    assert files == sorted(f.name for f in k.key_files(out))
    # and the metrics certificates (tests/test_metrics_tls.py), the CA's key apart
    assert {p.name for p in out.iterdir() if p.is_dir()} == {"metrics", "metrics-ca"}
    for path in k.key_files(out):
        mode = stat.S_IMODE(path.stat().st_mode)
        assert mode == (0o600 if path.suffix == ".key_secret" else 0o644), path
    k.check_key_set(out)  # every file reads back, each secret matches its public key
    publics = {k.read_key(p)[0] for p in out.glob("*.key")}
    assert len(publics) == 5  # a pair per party
    for process, files in k.NEEDS.items():  # the printed layout says who needs what
        assert f"{process:<10} {' '.join(files)}" in done.stdout

    before = (out / "actor.key_secret").read_bytes()
    one_line_error(cli("keys", "--out", str(out)), "holds a key set already", "--force")
    assert (out / "actor.key_secret").read_bytes() == before
    assert cli("keys", "--out", str(out), "--force").returncode == 0
    assert (out / "actor.key_secret").read_bytes() != before

    (tmp_path / "file").write_text("")
    one_line_error(cli("keys", "--out", str(tmp_path / "file" / "keys")), "cannot write")


def test_missing_or_damaged_key_files_stop_a_service_with_exit_2(tmp_path, key_dir):
    partial = tmp_path / "partial"
    partial.mkdir()
    (partial / "replay-server.key_secret").write_bytes(
        (key_dir / "replay-server.key_secret").read_bytes())
    args = ["replay", "--bind", "tcp://127.0.0.1:*", "--metrics-port", "-1"]
    one_line_error(cli(*args, "--keys", str(partial)), "actor.key", "missing")

    damaged = tmp_path / "damaged"
    k.make_key_set(damaged)
    secret = damaged / "replay-server.key_secret"
    secret.write_text(secret.read_text().replace("secret-key", "secret-kez"))
    one_line_error(cli(*args, "--keys", str(damaged)), "damaged", "no secret key")
    other = k.read_key(damaged / "actor.key_secret", secret=True)[1].decode()
    text = (key_dir / "replay-server.key_secret").read_text()
    mine = k.read_key(key_dir / "replay-server.key_secret", secret=True)[1].decode()
    secret.write_text(text.replace(mine, other))
    one_line_error(cli(*args, "--keys", str(damaged)), "does not match")


# ---------------------------------------------------------------- the replay's roles


@pytest.fixture(scope="module")
def keyed_replay(key_dir):
    proc, endpoint, metrics_port = start_server(
        ["--keys", str(key_dir), "--metrics-port", "0", "--min-size", "1",
         "--samples-per-insert", "0", "--snapshot-dir", str(key_dir.parent / "snapshots")])
    yield endpoint, f"http://127.0.0.1:{metrics_port}/metrics"
    proc.terminate()
    proc.wait(timeout=30)


def counter(url: str, name: str, **labels: str) -> float:
    samples = scrape(url).get(name, [])
    return sum(v for lab, v in samples if all(lab.get(a) == b for a, b in labels.items()))


def test_only_known_keys_store_transitions(keyed_replay, key_dir):
    endpoint, metrics = keyed_replay
    chunk = synthetic_chunk(np.random.default_rng(0), 64)
    actor = k.load_client(key_dir, "actor", "replay")
    with ReplayClient(endpoint, timeout_s=10.0, keys=actor) as client:
        size = client.info()["size"]

    refused = counter(metrics, "colloidnav_replay_auth_refused_total")
    for keys in (None, stranger("actor", actor.server)):
        with (ReplayClient(endpoint, timeout_s=1.0, keys=keys) as client,
              pytest.raises(ReplayUnavailable)):
            client.insert(chunk)
            client.flush()
    assert counter(metrics, "colloidnav_replay_auth_refused_total", reason="handshake") >= 1
    assert counter(metrics, "colloidnav_replay_auth_refused_total", reason="unknown_key") >= 1
    assert counter(metrics, "colloidnav_replay_auth_refused_total") >= refused + 2

    with ReplayClient(endpoint, timeout_s=10.0, keys=actor) as client:
        assert client.info()["size"] == size  # the refused clients stored nothing
        client.insert(chunk)
        client.flush(max_wait_s=10.0)
        assert client.info()["size"] == size + 64


def test_each_role_may_make_only_its_own_requests(keyed_replay, key_dir):
    endpoint, metrics = keyed_replay
    actor = k.load_client(key_dir, "actor", "replay")
    learner = k.load_client(key_dir, "learner", "replay")
    evaluator = k.load_client(key_dir, "evaluator", "replay")
    with ReplayClient(endpoint, timeout_s=10.0, keys=actor) as client:
        client.insert(synthetic_chunk(np.random.default_rng(1), 64))
        client.flush(max_wait_s=10.0)
        client.heartbeat("actor", "7")
        assert client.info()["size"] >= 64  # info is for everyone
        for call in (lambda: client.sample(32, max_wait_s=10.0),
                     lambda: client.snapshot(max_wait_s=10.0)):
            with pytest.raises(ReplayError) as refused:
                call()
            assert refused.value.reason == "forbidden"
        client.update_priorities(np.arange(4, dtype=np.uint64), np.ones(4))  # no reply
        client.info()  # the update above has been handled by now
    applied = "colloidnav_replay_priority_updates_total"
    assert counter(metrics, applied) == 0
    with ReplayClient(endpoint, timeout_s=10.0, keys=learner) as client:
        batch = client.sample(32, max_wait_s=10.0)
        assert len(batch) == 32
        client.update_priorities(batch.ids, np.ones(32))
        assert client.snapshot(max_wait_s=30.0)["size"] >= 64
    with ReplayClient(endpoint, timeout_s=10.0, keys=evaluator) as client:
        assert client.info()["size"] >= 64
        with pytest.raises(ReplayError, match="forbidden"):
            client.insert(synthetic_chunk(np.random.default_rng(2), 64))
            client.flush(max_wait_s=10.0)
    name = "colloidnav_replay_forbidden_requests_total"
    for role, request in (("actor", "SampleRequest"), ("actor", "SnapshotRequest"),
                          ("actor", "PriorityUpdate"), ("evaluator", "InsertRequest")):
        assert counter(metrics, name, role=role, request=request) >= 1, (role, request)
    assert counter(metrics, name, role="learner") == 0
    assert counter(metrics, applied, result="applied") > 0  # the learner's


# ---------------------------------------------------------------- weights


def test_a_subscriber_hears_only_the_learners_key(key_dir):
    actor = k.load_client(key_dir, "actor", "weights")
    server = k.load_server(key_dir, "weights")
    rogue_public, rogue_secret = zmq.curve_keypair()
    rogue = k.ServerKeys("weights-server", rogue_public, rogue_secret, server.clients)
    refusals: list[str] = []
    ports = {name: free_port() for name in ("learner", "rogue", "plain")}
    publishers = {
        "learner": WeightsPublisher(f"tcp://127.0.0.1:{ports['learner']}", keys=server,
                                    on_refused=refusals.append),
        "rogue": WeightsPublisher(f"tcp://127.0.0.1:{ports['rogue']}", keys=rogue),
        "plain": WeightsPublisher(f"tcp://127.0.0.1:{ports['plain']}"),
    }
    subscribers = {
        "actor": WeightsSubscriber(f"tcp://127.0.0.1:{ports['learner']}", keys=actor),
        "stranger": WeightsSubscriber(f"tcp://127.0.0.1:{ports['learner']}",
                                      keys=stranger("actor", actor.server)),
        "no keys": WeightsSubscriber(f"tcp://127.0.0.1:{ports['learner']}"),
        "to rogue": WeightsSubscriber(f"tcp://127.0.0.1:{ports['rogue']}", keys=actor),
        "to plain": WeightsSubscriber(f"tcp://127.0.0.1:{ports['plain']}", keys=actor),
    }
    got: dict[str, int] = {}
    try:
        deadline = time.monotonic() + 10.0
        quiet_until = None
        while time.monotonic() < deadline:
            for name, pub in publishers.items():  # the rogue's versions are higher
                pub.publish({"learner": 1, "rogue": 99, "plain": 98}[name], "goal-overlay",
                            {"w": np.zeros(3, np.float32)})
            for name, sub in subscribers.items():
                weights = sub.poll(timeout_ms=20)
                if weights is not None:
                    got[name] = weights.version
            if "actor" in got and quiet_until is None:
                quiet_until = time.monotonic() + 1.0  # the others had as long, and more
            if quiet_until is not None and time.monotonic() > quiet_until:
                break
    finally:
        for sock in (*publishers.values(), *subscribers.values()):
            sock.close()
    assert got == {"actor": 1}
    assert "unknown_key" in refusals and "handshake" in refusals


# ---------------------------------------------------------------- binding


def test_metrics_off_loopback_need_their_own_opt_in_even_with_keys(tmp_path):
    """HTTP metrics are plain whatever the ZeroMQ sockets use: --keys does not open them."""
    keys = tmp_path / "keys"
    assert cli("keys", "--out", str(keys)).returncode == 0
    one_line_error(cli("replay", "--keys", str(keys), "--metrics-addr", "0.0.0.0",
                       "--wal", "off"), "metrics", "--metrics-public")


def test_a_non_loopback_bind_needs_keys_or_insecure():
    port = free_port()
    args = ["replay", "--bind", f"tcp://0.0.0.0:{port}", "--metrics-port", "-1"]
    one_line_error(cli(*args), "0.0.0.0", "--keys", "--insecure")
    one_line_error(cli("replay", "--metrics-addr", "0.0.0.0"), "metrics", "--metrics-public")
    one_line_error(cli("learner", "--bind", f"tcp://0.0.0.0:{port}"), "weight broadcast")
    proc = subprocess.Popen([sys.executable, "-m", "colloidnav", *args, "--insecure", "--wal=off"],
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        line = ""
        while time.monotonic() < deadline and "listening" not in line:
            line = proc.stderr.readline()
            if not line:
                break
        assert f"tcp://0.0.0.0:{port}" in line and "listening" in line, line
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def test_loopback_addresses_are_told_apart():
    for address in ("tcp://127.0.0.1:5555", "tcp://localhost:1", "tcp://[::1]:5", "ipc:///x",
                    "inproc://a", "127.0.0.1", "::1"):
        k.check_bind(address, keys=False, insecure=False, what="x")
    for address in ("tcp://0.0.0.0:5555", "tcp://*:5555", "tcp://10.0.0.1:1", "0.0.0.0",
                    "tcp://eth0:5555"):
        with pytest.raises(UsageError):
            k.check_bind(address, keys=False, insecure=False, what="x")
        k.check_bind(address, keys=True, insecure=False, what="x")
        k.check_bind(address, keys=False, insecure=True, what="x")


# ---------------------------------------------------------------- train


def test_train_makes_the_runs_keys_hands_them_to_every_child_and_resume_reuses_them(tmp_path):
    from colloidnav.services.cli import build_parser
    from colloidnav.services.launcher.train import Launcher

    def launcher(*extra: str) -> Launcher:
        args = build_parser("train").parse_args(["train", "--run-dir", str(tmp_path), *extra])
        return Launcher(args)

    first = launcher()
    keys = tmp_path / "keys"
    k.check_key_set(keys)
    for child in first.children:
        assert child.args[child.args.index("--keys") + 1] == str(keys), child.name
    assert first.join_command().endswith(f"--keys {keys}")
    secrets = {p.name: p.read_bytes() for p in keys.glob("*.key_secret")}
    first.lock.release()  # as a stopped launcher does
    (tmp_path / "progress.csv").write_text("time_s\n1\n")  # a run that was stopped
    second = launcher("--resume")
    assert {p.name: p.read_bytes() for p in keys.glob("*.key_secret")} == secrets
    assert second.keys_dir == keys
    second.lock.release()

    (keys / "learner.key").unlink()  # a damaged set is a user error, never silently replaced
    done = cli("train", "--resume", "--run-dir", str(tmp_path), "--duration", "1")
    one_line_error(done, "learner.key", "missing")
