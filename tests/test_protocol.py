"""Wire messages: round trips, and malformed frames rejected with the right reason."""

import msgpack
import numpy as np
import pytest

from colloidnav.common.wire import protocol as p
from colloidnav.services.bench.replay import synthetic_chunk


@pytest.fixture
def chunk():
    return synthetic_chunk(np.random.default_rng(0), 40)


def wire(transitions, **changes):
    """An insert message as a dict, to corrupt before packing."""
    body = msgpack.unpackb(p.encode(p.InsertRequest(7, transitions)))
    body.update(changes)
    return body


def test_insert_round_trip_keeps_every_field(chunk):
    msg = p.decode_message(p.encode(p.InsertRequest(7, chunk)), width=30)
    assert isinstance(msg, p.InsertRequest) and msg.rid == 7
    for name, a in chunk.arrays().items():
        np.testing.assert_array_equal(getattr(msg.chunk, name), a)
    np.testing.assert_array_equal(msg.chunk.images(), chunk.images())
    assert msg.chunk.radius == chunk.radius


def test_make_chunk_packs_images_and_validates_shapes():
    rng = np.random.default_rng(1)
    images = (rng.random((3, 30, 30)) < 0.5).astype(np.uint8)
    common = dict(
        ids=[1, 2, 3],
        actor_id=5,
        episode_id=[9, 9, 9],
        step=[0, 1, 2],
        weights_version=-1,
        image=images,
        next_image=images,
        pose=np.zeros((3, 3)),
        next_pose=np.zeros((3, 3)),
        goal=np.ones((3, 2)),
        action=[0, 1, 1],
        reward=[0, 0, 1],
        terminated=[False, False, True],
        truncated=[0, 0, 0],
    )
    chunk = p.make_chunk(**common)
    assert chunk.image.shape == (3, p.packed_len(30)) and chunk.actor_id.tolist() == [5, 5, 5]
    np.testing.assert_array_equal(chunk.images(), images)
    with pytest.raises(p.ProtocolError) as err:
        p.make_chunk(**{**common, "pose": np.zeros((3, 2))})
    assert err.value.reason == "bad_shape"
    with pytest.raises(p.ProtocolError) as err:
        p.make_chunk(**{**common, "reward": [0, np.nan, 0]})
    assert err.value.reason == "non_finite"
    with pytest.raises(p.ProtocolError) as err:
        p.make_chunk(**{**common, "action": [0, 2, 1]})
    assert err.value.reason == "bad_value"


def test_weights_heartbeat_and_stats_round_trip():
    tensors = {
        "conv.weight": np.arange(24, dtype=np.float32).reshape(2, 3, 4),
        "bn.count": np.array(3, dtype=np.int64),
    }
    w = p.decode_weights(p.encode(p.Weights(12, "paper", tensors)))
    assert w.version == 12 and w.arch == "paper" and list(w.tensors) == list(tensors)
    for name, t in tensors.items():
        assert w.tensors[name].dtype == t.dtype
        np.testing.assert_array_equal(w.tensors[name], t)
    hb = p.decode_message(p.encode(p.Heartbeat("actor", "actor-3", 12.5, {"steps": 100})))
    assert isinstance(hb, p.Heartbeat) and hb.stats == {"steps": 100} and hb.sender == "actor-3"
    st = p.decode_message(p.encode(p.Stats("learner", "l0", 1.0, {"loss": 0.25})))
    assert isinstance(st, p.Stats) and st.stats["loss"] == 0.25


def test_weights_with_nan_are_rejected():
    bad = {"w": np.array([1.0, np.nan], dtype=np.float32)}
    with pytest.raises(p.ProtocolError) as err:
        p.decode_weights(p.encode(p.Weights(1, "paper", bad)))
    assert err.value.reason == "non_finite"


def corrupt_array(body, name, index, value):
    body["chunk"]["fields"][name][index] = value
    return body


@pytest.mark.parametrize(
    ("make", "reason"),
    [
        (lambda c: b"\xc1not msgpack", "not_msgpack"),
        (lambda c: msgpack.packb([1, 2, 3]), "bad_schema"),
        (lambda c: msgpack.packb(wire(c, v=99)), "bad_version"),
        (lambda c: msgpack.packb(wire(c, type="pickle")), "unknown_type"),
        (lambda c: msgpack.packb(wire(c, rid="x")), "bad_schema"),
        (lambda c: msgpack.packb(corrupt_array(wire(c), "pose", 0, "<f4")), "bad_dtype"),
        (lambda c: msgpack.packb(corrupt_array(wire(c), "pose", 0, "|O")), "bad_dtype"),
        (lambda c: msgpack.packb(corrupt_array(wire(c), "pose", 1, [40, 2])), "bad_shape"),
        (lambda c: msgpack.packb(corrupt_array(wire(c), "pose", 2, b"\x00" * 8)), "bad_shape"),
        (
            lambda c: msgpack.packb(
                corrupt_array(wire(c), "reward", 2, np.full(40, np.inf, "<f4").tobytes())
            ),
            "non_finite",
        ),
        (lambda c: msgpack.packb(corrupt_array(wire(c), "action", 2, b"\x07" * 40)), "bad_value"),
        (lambda c: msgpack.packb(wire(c, chunk={**wire(c)["chunk"], "width": 20})), "bad_value"),
        (lambda c: b"\x00" * (p.MAX_FRAME_BYTES + 1), "oversized"),
    ],
)
def test_malformed_frames_are_rejected_by_reason(chunk, make, reason):
    with pytest.raises(p.ProtocolError) as err:
        p.decode_message(make(chunk), width=30)
    assert err.value.reason == reason


def test_rejected_request_keeps_its_rid_for_an_error_reply(chunk):
    frame = msgpack.packb(corrupt_array(wire(chunk), "pose", 0, "<f4"))
    with pytest.raises(p.ProtocolError) as err:
        p.decode_message(frame)
    assert err.value.rid == 7


def test_images_are_one_bit_plane_and_a_pixel_one_bit_cannot_hold_is_refused():
    chunk = synthetic_chunk(np.random.default_rng(2), 40)
    assert chunk.image.shape == (40, p.packed_len(30)) == (40, 113)
    msg = p.decode_message(p.encode(p.InsertRequest(3, chunk)), width=30)
    np.testing.assert_array_equal(msg.chunk.images(), chunk.images())
    images = chunk.images()
    images[0, 0, 0] = 2  # not an obstacle pixel: refused, not silently turned into one
    with pytest.raises(p.ProtocolError) as err:
        p.pack_images(images)
    assert err.value.reason == "bad_value"
    for planes in (2, 9):  # a sender that packs more than one plane is refused
        with pytest.raises(p.ProtocolError) as err:
            p.decode_message(msgpack.packb(wire(chunk, chunk={**wire(chunk)["chunk"],
                                                              "planes": planes})))
        assert err.value.reason == "bad_value"


def test_every_message_type_round_trips_frame_for_frame(chunk):
    """Each type declared once (its dataclass's wire specs) encodes and decodes to the same
    frame; a batch is sent packed and received unpacked."""
    arrays = {name: np.zeros((2, *(p.packed_len(30) if d == "bits" else d for d in trail)), dt)
              for name, (dt, trail) in p.BATCH_FIELDS.items()}
    examples = [
        p.InsertRequest(1, chunk), p.SampleRequest(2, 64),
        p.PriorityUpdate(np.arange(3, dtype=np.uint64), np.ones(3)), p.InfoRequest(3),
        p.Ping(4), p.SnapshotRequest(5), p.Ack(6, 40, 1000, 9),
        p.BatchReply(7, p.PackedBatch(arrays, 30), 9), p.InfoReply(8, {"size": 1}),
        p.Pong(9, 9), p.ErrorReply(10, "bad_value", "why"),
        p.Weights(11, "strided", {"w": np.ones(2, np.float32)}, {"updates": 1.0}),
        p.Heartbeat("actor", "a", 1.5, {"steps": 2}, "h:1"), p.Stats("learner", "l", 2.5, {}),
    ]
    assert sorted(type(m).TYPE for m in examples) == sorted(p.MESSAGE_TYPES)
    for msg in examples:
        frame = p.encode(msg)
        got = p.decode_message(frame, width=30)
        assert type(got) is type(msg)
        if isinstance(got, p.BatchReply):
            assert got.batch.image.shape == (2, 30, 30) and got.batch.action.dtype == np.int64
            continue
        assert p.encode(got) == frame
