"""The replay's write-ahead log under `colloidnav bench chaos`: an fsync that fails (the
disk lies about its writeback) and a damaged record in the middle of the log.

- fsync_failure: the chaos agent (`chaos_agent`) makes os.fsync raise EIO in the replay for
  a few seconds. The replay must refuse what waited for those syncs (queue_full, resent by
  the actors), set the log aside, start a new one and count it
  (colloidnav_replay_snapshot_errors_total{op="wal"}), without a restart.
- damaged_log_record: with the launcher paused, the replay is killed and one byte of a
  record in the middle of its current log flipped. The restarted replay must skip just that
  record, replay the ones after it and count the damage (op="restore"). The transitions of
  that record are acknowledged and gone by design: the fault adds them to `Chaos.destroyed`,
  which the benchmark's `acknowledged_lost` leaves out.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

from colloidnav.common.wire.protocol import InsertRequest
from colloidnav.services.bench.chaos_faults import (
    Chaos,
    Evidence,
    last_line,
    wait_count,
    wait_for,
    wait_new_pid,
)
from colloidnav.services.replay.wal import (
    WAL_NAME,
    LogReading,
    decode_record,
    read_records,
    record_spans,
)

ERRORS = "colloidnav_replay_snapshot_errors_total"


def fsync_failure(ctx: Chaos) -> tuple[bool, Evidence]:
    """fsync fails with EIO in the replay for 2-5 s."""
    if ctx.agent_dir is None:
        return False, {"skipped": "the chaos agent is not installed in the run"}
    replay = ctx.run.service("replay")
    seconds = float(ctx.rng.uniform(2.0, 5.0))
    before = ctx.counter("replay", ERRORS, op="wal")
    flag = ctx.agent_dir / "fsync-fail.replay"
    flag.touch()
    try:
        time.sleep(seconds)
    finally:
        flag.unlink(missing_ok=True)
    wait_for(lambda: ctx.counter("replay", ERRORS, op="wal") > before, 10)
    failed = ctx.counter("replay", ERRORS, op="wal") - before
    same = ctx.run.service("replay").pid == replay.pid
    segments = sorted(p.name for p in (ctx.run.run_dir / "replay").glob("replay-wal*.s*-*.log"))
    return failed >= 1 and same, {
        "failing_s": round(seconds, 1), "failed_syncs_counted": failed, "same_process": same,
        "segments_set_aside": len(segments),
        "log": last_line(ctx.run.run_dir / "logs" / "replay.log", "fsync failed")}


def _flip_middle_record(path: Path, width: int) -> tuple[int, int, int]:
    """Flip the last byte of the middle whole record of the log at `path` (its CRC then
    fails): (its offset, the records before it, its transitions)."""
    spans = record_spans(path)
    if len(spans) < 3:
        raise RuntimeError(f"{len(spans)} records in the log: too few to damage one between")
    index = len(spans) // 2
    _, _, frame = list(read_records(path, LogReading()))[index]  # the same order as spans
    msg = decode_record(frame, width)
    offset, size = spans[index]
    with open(path, "r+b") as f:
        f.seek(offset + size - 1)
        last = f.read(1)
        f.seek(offset + size - 1)
        f.write(bytes([last[0] ^ 0xFF]))
        f.flush()
        os.fsync(f.fileno())
    return offset, index, msg.chunk.n if isinstance(msg, InsertRequest) else 0


def damaged_log_record(ctx: Chaos) -> tuple[bool, Evidence]:
    """One record in the middle of the replay's log damaged while the replay is down."""
    path = ctx.run.run_dir / "replay" / WAL_NAME
    if not wait_for(lambda: path.exists() and len(record_spans(path)) >= 3, 60):
        return False, {"error": "the replay's log has fewer than 3 records"}
    replay = ctx.run.service("replay")
    before = ctx.counter("replay", ERRORS, op="restore")
    os.kill(ctx.run.launcher_pid, signal.SIGSTOP)  # no restart before the damage is done
    try:
        os.kill(replay.require_pid(), signal.SIGKILL)
        time.sleep(0.5)
        offset, index, lost = _flip_middle_record(path, ctx.width)
    finally:
        os.kill(ctx.run.launcher_pid, signal.SIGCONT)
    ctx.destroyed += lost
    new = wait_new_pid(ctx.run, "replay", replay.pid)
    counted = wait_count(ctx, "replay", ERRORS, op="restore") - before if new else 0.0
    return bool(new) and counted >= 1, {
        "record": index, "offset": offset, "transitions_destroyed": lost, "new_pid": new,
        "damage_counted": counted,
        "log": last_line(ctx.run.run_dir / "logs" / "replay.log", "damaged")}
