"""Faults from the peers of the replay under `colloidnav bench chaos`: an actor that spoofs
another's chunk stream, an authenticated peer that sends a message above the frame cap, and
the death of the ZAP handler that admits every peer.

- stream_spoofing: a new actor key is added to the run (the replay reads it within
  seconds), and its holder inserts chunks under the (stream, seq) ids a real actor is about
  to use next, learnt as the learner learns them. The real actor's chunks must all still be
  stored: the replay's ledger keys each chunk by its sender's key as well, so none of the
  victim's is dropped as a duplicate (`Chaos.victim_chunks_dropped` counts any that is).
- oversized_message: with the actors' key, one message above the frame cap. ZeroMQ drops
  that connection before the message reaches the replay; the replay, same process, goes on
  answering.
- zap_death: the chaos agent ends the replay's ZAP handler thread with an exception. The
  replay restarts the handler within a second (colloidnav_replay_zap_restarts_total) and
  new connections are admitted again.
"""

from __future__ import annotations

import time

import numpy as np
import zmq

from colloidnav.common.wire import protocol as p
from colloidnav.common.wire.replay_client import ReplayClient
from colloidnav.services.bench.chaos_faults import (
    Chaos,
    Evidence,
    info_answered,
    raw_client,
    wait_for,
)
from colloidnav.services.bench.replay import synthetic_chunk

DUPLICATES = "colloidnav_replay_duplicate_chunks_total"
SPOOFED_CHUNKS = 12
LEAD = 20
"""How far ahead of the victim's newest seq the spoofed ones start (it sends a few a
second: they are still ahead of it when they arrive)."""


LIVE_WAIT_S = 20.0
"""How long, after the first 2 s, the fault waits for a stream to grow before it finds no
live victim."""


def _streams(ctx: Chaos) -> list[dict]:
    """The replay's chunk streams, as the learner (the one role shown them) reads them."""
    from colloidnav.common.wire.keys import load_client

    assert ctx.keys_dir is not None
    keys = load_client(ctx.keys_dir, "learner", "replay")
    with ReplayClient(ctx.replay_address, timeout_s=5.0, keys=keys) as client:
        return list(client.info(max_wait_s=5.0).get("streams", []))


def _victim(rows: list[dict], sender: str, stream: int) -> dict | None:
    return next((r for r in rows if r["sender"] == sender and r["stream"] == stream), None)


def stream_spoofing(ctx: Chaos) -> tuple[bool, Evidence]:
    """An actor of the run's own inserts under another actor's next (stream, seq) ids."""
    if ctx.keys_dir is None:
        return False, {"skipped": "a run without keys has no actor identities to spoof"}
    from colloidnav.common.wire.keys import add_actor_key, load_client

    name = f"spoofer-{int(ctx.rng.integers(1 << 30))}"
    add_actor_key(ctx.keys_dir, name)
    earlier = {(r["sender"], r["stream"]): r["seq_high"] for r in _streams(ctx)}
    time.sleep(2.0)  # the replay re-reads the key folder about once a second
    deadline = time.monotonic() + LIVE_WAIT_S
    while True:  # streams still growing: a killed actor's is not (one waiting for credits,
        live = [r for r in _streams(ctx)  # or reconnecting, sends nothing for a while)
                if r["seq_high"] > earlier.get((r["sender"], r["stream"]), r["seq_high"])]
        if live or time.monotonic() >= deadline:
            break
        time.sleep(1.0)
    if not live:
        return False, {"error": "no live actor stream to spoof"}
    victim = max(live, key=lambda r: r["chunks"])
    low = int(victim["seq_high"])  # (not seq_low: a chunk destroyed by an earlier fault
    # leaves a gap that holds seq_low below the stream's newest seq for good)
    dups = ctx.counter("replay", DUPLICATES)
    sock = raw_client(ctx, zmq.DEALER, ctx.replay_address,
                      load_client(ctx.keys_dir, "actor", "replay", name=name))
    acked = 0
    try:
        for i in range(SPOOFED_CHUNKS):
            chunk = synthetic_chunk(ctx.rng, 16, ctx.width)
            chunk.id[:] = (1 << 61) + int(ctx.rng.integers(1 << 40)) * 16 + np.arange(16)
            chunk.stream, chunk.seq = int(victim["stream"]), low + LEAD + i
            sock.send(p.encode(p.InsertRequest(i + 1, chunk)))
        deadline = time.monotonic() + 15
        replies = 0
        while replies < SPOOFED_CHUNKS and time.monotonic() < deadline:
            if sock.poll(500):
                msg = p.decode_message(sock.recv())
                replies += 1
                acked += msg.n if isinstance(msg, p.Ack) else 0
    finally:
        sock.close(0)
    ctx.extra_acknowledged += acked
    def victim_high() -> int:
        row = _victim(_streams(ctx), victim["sender"], victim["stream"])
        return int(row["seq_high"]) if row else 0

    passed = wait_for(lambda: victim_high() >= low + LEAD + SPOOFED_CHUNKS, 90)
    dropped = int(ctx.counter("replay", DUPLICATES) - dups)
    ctx.victim_chunks_dropped += dropped
    return passed and dropped == 0, {
        "spoofer": name, "victim_sender": victim["sender"], "spoofed_seq_from": low + LEAD,
        "spoofed_chunks": SPOOFED_CHUNKS, "spoofed_transitions_acknowledged": acked,
        "victim_went_past_them": passed, "victim_chunks_dropped": dropped}


def oversized_message(ctx: Chaos) -> tuple[bool, Evidence]:
    """One message of the frame cap plus 1 MiB, sent with the actors' key."""
    from colloidnav.common.wire.keys import load_client

    keys = load_client(ctx.keys_dir, "actor", "replay") if ctx.keys_dir else None
    replay = ctx.run.service("replay")
    size = p.MAX_FRAME_BYTES + 2**20
    sock = raw_client(ctx, zmq.DEALER, ctx.replay_address, keys)
    try:
        sock.send(bytes(size))
        answered_it = bool(sock.poll(3000))
    finally:
        sock.close(0)
    fresh = raw_client(ctx, zmq.DEALER, ctx.replay_address,
                       load_client(ctx.keys_dir, "evaluator", "replay") if ctx.keys_dir else None)
    served = info_answered(fresh, 10_000)
    same = ctx.run.service("replay").pid == replay.pid
    return served and same and not answered_it, {
        "bytes": size, "answered_the_oversized": answered_it, "same_process": same,
        "info_served_after": served}


def zap_death(ctx: Chaos) -> tuple[bool, Evidence]:
    """The replay's ZAP handler thread ended by an exception raised in it."""
    if ctx.keys_dir is None or ctx.agent_dir is None:
        return False, {"skipped": "needs the run's keys and the chaos agent"}
    from colloidnav.common.wire.keys import load_client

    metric = "colloidnav_replay_zap_restarts_total"
    before = ctx.counter("replay", metric)
    replay = ctx.run.service("replay")
    request = ctx.agent_dir / "kill-thread.replay.zap"
    request.touch()
    killed = wait_for(lambda: not request.exists(), 10)
    restarted = wait_for(lambda: ctx.counter("replay", metric) > before, 15)
    fresh = raw_client(ctx, zmq.DEALER, ctx.replay_address,
                       load_client(ctx.keys_dir, "evaluator", "replay"))
    served = info_answered(fresh, 10_000)
    request.unlink(missing_ok=True)
    same = ctx.run.service("replay").pid == replay.pid
    return killed and restarted and served and same, {
        "thread_killed": killed, "restarts_counted": ctx.counter("replay", metric) - before,
        "new_connection_served": served, "same_process": same}
