"""The replay server as a real process: snapshots survive kill -9, malformed frames bounce."""

import os
import signal
import time
import urllib.request

import msgpack
import numpy as np
import pytest
import zmq

from colloidnav.common.wire import protocol as p
from colloidnav.common.wire.replay_client import ReplayClient, ReplayError
from colloidnav.services.bench.replay import start_server, synthetic_chunk

from conftest import PLAIN_REPLAY as PLAIN
from conftest import numbered_chunks

V = p.PROTOCOL_VERSION


def good_chunks(k0, k1, size=200):
    """Chunks with ids k*size.., reproducible from k alone."""
    return numbered_chunks(range(k0, k1), size)


def expected_rows(chunks):
    return {
        int(i): (c.image[j].tobytes(), int(c.action[j]), float(c.reward[j]))
        for c in chunks
        for j, i in enumerate(c.id)
    }


def stored_rows(client, n_expected):
    """Every stored transition, by uniform sampling until all have been seen."""
    seen = {}
    for _ in range(40):
        b = client.sample(4096)
        bits = p.pack_images(b.image)
        for j, i in enumerate(b.ids.tolist()):
            seen[i] = (bits[j].tobytes(), int(b.action[j]), float(b.reward[j]))
        if len(seen) >= n_expected:
            break
    return seen


def stop(proc):
    if proc.poll() is None:
        proc.kill()
    proc.wait(10)


def test_snapshots_survive_sigterm_and_kill_9(tmp_path):
    args = [*PLAIN, "--snapshot-dir", str(tmp_path), "--snapshot-interval", "0.5"]
    proc, ep, _ = start_server(args)
    try:
        with ReplayClient(ep, timeout_s=10) as client:
            for chunk in good_chunks(0, 4):
                client.insert(chunk)
            client.flush()
        proc.send_signal(signal.SIGTERM)  # snapshots on the way out
        assert proc.wait(30) == 0
        proc, ep, _ = start_server(args)
        with ReplayClient(ep, timeout_s=10) as client:
            assert client.info()["size"] == 800
            for chunk in good_chunks(4, 9):
                client.insert(chunk)
            client.flush()
            deadline = time.monotonic() + 20
            while client.info()["snapshot_inserted"] < 1800 and time.monotonic() < deadline:
                time.sleep(0.1)
            assert client.info()["snapshot_inserted"] == 1800
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        proc, ep, _ = start_server(args)
        with ReplayClient(ep, timeout_s=10) as client:
            assert client.info()["size"] == 1800
            assert stored_rows(client, 1800) == expected_rows(good_chunks(0, 9))
    finally:
        stop(proc)


# ------------------------------------------------------------------ fuzzing

FLOAT_FIELDS = ["pose", "next_pose", "goal", "reward"]


def pick(rng, items):
    return items[int(rng.integers(len(items)))]


def mutate(body, rng):
    """A copy of a valid insert body with one thing wrong."""
    body = msgpack.unpackb(msgpack.packb(body))
    fields = body["chunk"]["fields"]
    name = pick(rng, sorted(fields))
    kind = rng.integers(12)
    if kind == 0:
        wrong = [d for d in ["<f4", "<i8", "|O", ">f8", "<U3", "x", "<u8"] if d != fields[name][0]]
        fields[name][0] = pick(rng, wrong)
    elif kind == 1:
        fields[name][1] = [int(v) for v in rng.integers(-3, 10**6, rng.integers(0, 4))]
    elif kind == 2:
        fields[name][2] = fields[name][2][: rng.integers(0, len(fields[name][2]))]
    elif kind == 3:
        f = pick(rng, FLOAT_FIELDS)
        a = np.frombuffer(fields[f][2], dtype=fields[f][0]).copy()
        a.reshape(-1)[rng.integers(a.size)] = pick(rng, [np.nan, np.inf, -np.inf])
        fields[f][2] = a.tobytes()
    elif kind == 4:  # a required field (the goal distances may be absent)
        del fields[pick(rng, sorted(set(fields) - set(p.OPTIONAL_FIELDS)))]
    elif kind == 5:
        fields["extra"] = fields[name]
    elif kind == 6:
        body["chunk"]["n"] = pick(rng, [0, -1, 39, 10**9, p.MAX_CHUNK_LEN + 1])
    elif kind == 7:
        body["chunk"]["width"] = pick(rng, [0, 29, 31, 10**6])
    elif kind == 8:
        body["chunk"]["radius"] = pick(rng, [float("nan"), float("inf"), -1.0, "30", 30])
    elif kind == 9:
        body["v"] = pick(rng, [0, 1, 2, 4, str(V), None, float(V)])
    elif kind == 10:
        body["type"] = pick(rng, ["pickle", "", "INSERT", 7, None, "ack"])
    else:
        a = np.frombuffer(fields["action"][2], dtype="u1").copy()
        a[rng.integers(a.size)] = rng.integers(2, 256)
        fields["action"][2] = a.tobytes()
    return msgpack.packb(body)


def malformed_frames(rng, n):
    valid = msgpack.unpackb(p.encode(p.InsertRequest(1, synthetic_chunk(rng, 40))))
    for i in range(n):
        kind = i % 6
        if kind == 0:
            yield [rng.bytes(int(rng.integers(0, 300)))]
        elif kind == 1:  # valid msgpack, wrong schema
            yield [
                msgpack.packb(
                    pick(
                        rng,
                        [
                            [1, 2],
                            {"v": V},
                            {"v": V, "type": "sample", "rid": 1, "batch_size": -5},
                            {"v": V, "type": "sample", "rid": 2, "batch_size": 10**9},
                            {"v": V, "type": "priorities", "ids": [1, 2], "priorities": None},
                            {"v": V, "type": "insert", "rid": 3, "chunk": [1, 2, 3]},
                            "hello",
                            None,
                            3.5,
                        ],
                    )
                )
            ]
        elif kind == 2:
            yield [p.encode(p.PriorityUpdate(np.array([1, 2], dtype=np.uint64),
                                            np.array([np.nan, 1.0])))]
        elif kind == 3:
            yield [b"part one", b"part two"]  # a DEALER adds the identity: three frames
        else:
            yield [mutate(valid, rng)]
    for _ in range(3):
        yield [b"\x00" * (1024 * 1024 + 1)]  # above --max-frame-bytes


def expected_reason(frames):
    if len(frames) != 1:
        return "bad_frames"
    try:
        msg = p.decode_message(frames[0], max_frame_bytes=1024 * 1024, width=30)
    except p.ProtocolError as error:
        return error.reason
    assert isinstance(msg, p.Ack), f"fuzz frame unexpectedly valid: {msg!r}"[:200]
    return "unknown_type"  # a reply sent to the server


def rejected_counts(metrics_port):
    text = urllib.request.urlopen(f"http://127.0.0.1:{metrics_port}/metrics", timeout=5).read()
    counts = {}
    for line in text.decode().splitlines():
        if line.startswith("colloidnav_replay_rejected_messages_total{"):
            reason = line.split('reason="')[1].split('"')[0]
            counts[reason] = float(line.rsplit(" ", 1)[1])
    return counts


def test_fuzzed_frames_are_rejected_while_a_good_client_keeps_working():
    proc, ep, metrics_port = start_server(
        [*PLAIN, "--metrics-port", "0", "--max-frame-bytes", str(1024 * 1024)]
    )
    ctx = zmq.Context.instance()
    fuzzer = ctx.socket(zmq.DEALER)
    fuzzer.setsockopt(zmq.LINGER, 0)
    fuzzer.connect(ep)
    rng = np.random.default_rng(123)
    try:
        assert sum(rejected_counts(metrics_port).values()) == 0
        expected = {}
        with ReplayClient(ep, timeout_s=10) as client:
            frames = list(malformed_frames(rng, 3000))
            good = good_chunks(0, 10)
            for k in range(10):
                for f in frames[k * len(frames) // 10 : (k + 1) * len(frames) // 10]:
                    fuzzer.send_multipart(f)
                    reason = expected_reason(f)
                    expected[reason] = expected.get(reason, 0) + 1
                client.insert(next(good))  # the well-behaved client keeps going meanwhile
                assert len(client.sample(64)) == 64
            client.flush()
            fuzzer.send(p.encode(p.Ping(99)))  # one connection is ordered: the pong comes last
            reply = None
            while not isinstance(reply, p.Pong):  # error replies to fuzz frames with a rid
                assert fuzzer.poll(20_000), "server stopped answering"
                reply = p.decode_message(fuzzer.recv())
            assert client.info()["size"] == 2000
            assert stored_rows(client, 2000) == expected_rows(good_chunks(0, 10))
        counts = rejected_counts(metrics_port)
        assert {r: int(c) for r, c in counts.items() if c} == expected
        for reason in (
            "not_msgpack",
            "bad_schema",
            "bad_dtype",
            "bad_shape",
            "non_finite",
            "bad_version",
            "unknown_type",
            "oversized",
            "bad_frames",
            "bad_value",
        ):
            assert expected.get(reason, 0) > 0, reason
        assert proc.poll() is None
    finally:
        fuzzer.close(0)
        stop(proc)


def test_a_chunk_of_the_wrong_sensor_width_is_refused_with_an_error():
    proc, ep, _ = start_server(PLAIN)
    try:
        with ReplayClient(ep, timeout_s=10) as client:
            client.insert(synthetic_chunk(np.random.default_rng(0), 10, width=20))
            with pytest.raises(ReplayError, match="bad_value"):
                client.flush()
            assert client.info()["size"] == 0
    finally:
        stop(proc)
