"""`colloidnav bench chaos` and `bench soak` at tiny scale: real runs, real faults, JSON out."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from colloidnav.services.bench.loopfs import loop_mounts_work

FAST = ["--set", "replay.min_size=500", "--set", "evaluator.episodes=8"]


def bench(*args: str, timeout: float = 400.0) -> tuple[int, dict | None, str]:
    proc = subprocess.run([sys.executable, "-m", "colloidnav", "bench", *args],
                          capture_output=True, text=True, timeout=timeout)
    lines = proc.stdout.strip().splitlines()
    result = json.loads(lines[-1]) if proc.returncode == 0 and lines else None
    return proc.returncode, result, proc.stdout + proc.stderr


@pytest.mark.slow
def test_soak_reports_memory_and_descriptors_per_service() -> None:
    code, result, out = bench("soak", "--duration", "12", "--actors", "1", "--interval", "2",
                              "--json", *FAST)
    assert code == 0, out
    assert "warm-up 6 s: half the duration" in out  # a short soak says so
    assert set(result["services"]) == {"replay", "learner", "actor-0", "evaluator"}
    for figures in result["services"].values():
        for key in ("rss_mb_start", "rss_mb_end", "rss_growth_ratio", "fd_growth"):
            assert isinstance(figures[key], int | float), (key, figures)
        assert figures["rss_mb_start"] > 10  # a Python process with numpy at least
    assert result["learner_updates"] > 0 and result["actor_env_steps"] > 0
    assert result["rss_growth_ratio_is"] == "rss_mb_end / rss_mb_start - 1"


NEW_KINDS = ("fsync_failure", "damaged_log_record", "stream_spoofing", "oversized_message",
             "zap_death")


@pytest.mark.slow
def test_chaos_faults_are_survived_and_reported() -> None:
    """One run, ten kinds of fault: kill -9 of an actor, the learner and the replay, bad,
    spoofed and oversized input, a dead ZAP thread, a damaged log, a disk that fails its
    fsyncs and (where a loop filesystem mounts here) a full one."""
    # Probed here, in a folder of its own, not at import: every xdist worker imports this
    # file at the same time, and their probes would share /tmp/probe.img and /tmp/probe.
    with tempfile.TemporaryDirectory() as probe:
        loop = loop_mounts_work(Path(probe))
    kinds = ("kill_actor", "kill_learner", "kill_replay", "bad_chunks", *NEW_KINDS,
             *(("disk_full",) if loop else ()))
    disk = (["--disk-full-s", "10", "--loop-mb", "160", "--set", "replay.capacity=40000"]
            if loop else ["--no-loop"])
    code, result, out = bench("chaos", "--faults", str(len(kinds)), "--duration", "30",
                              "--actors", "1", "--kinds", ",".join(kinds), *disk,
                              "--seed", "3", "--json", *FAST)
    assert code == 0, out
    for key in ("faults_injected", "faults_survived", "acknowledged_lost",
                "victim_chunks_dropped", "nonfinite_updates_applied", "faults"):
        assert key in result, key
    assert result["faults_injected"] == len(kinds)
    assert result["faults_survived"] == len(kinds), result["faults"]
    assert {f["kind"] for f in result["faults"]} == set(kinds)
    assert result["acknowledged_lost"] == 0 and result["victim_chunks_dropped"] == 0
    evidence = {f["kind"]: f["evidence"] for f in result["faults"]}
    for fault in evidence.values():
        assert fault["updates_after"] > 0
        assert fault["env_steps_after"] > 0
    for role in ("actor", "learner", "replay"):  # kill -9: restarted as a new process
        killed = evidence[f"kill_{role}"]
        assert killed["new_pid"] not in (None, killed["killed_pid"]) and killed["restarts"] >= 1
    learner, replay = evidence["kill_learner"], evidence["kill_replay"]
    assert learner["version_after"] > learner["version_before"]  # resumed, versions go on
    assert replay["size_after"] >= replay["size_before"] > 0  # restored from its log
    chunks = evidence["bad_chunks"]
    assert chunks["counted"] >= chunks["sent"] == 5  # every one refused and counted
    assert "accepted" not in chunks["replies"].values()
    assert evidence["fsync_failure"]["failed_syncs_counted"] >= 1
    assert evidence["fsync_failure"]["same_process"]
    damaged = evidence["damaged_log_record"]
    assert damaged["damage_counted"] >= 1 and "1 record" in damaged["log"]
    assert result["destroyed_by_faults"] == damaged["transitions_destroyed"] > 0
    spoof = evidence["stream_spoofing"]
    assert spoof["spoofed_transitions_acknowledged"] > 0 and spoof["victim_went_past_them"]
    assert not evidence["oversized_message"]["answered_the_oversized"]
    assert evidence["zap_death"]["restarts_counted"] >= 1
    assert result["nonfinite_updates_applied"] == 0
    assert result["acknowledged_lost"] >= 0 and result["acknowledged"] > 0
    assert result["loop_filesystem"] is loop
    if loop:
        assert evidence["disk_full"]["write_errors_counted"] >= 1  # checkpoints refused
        assert "colloidnav-chaos-" not in Path("/proc/mounts").read_text()  # unmounted again


def test_chaos_unknown_kind_is_a_usage_error() -> None:
    code, _, out = bench("chaos", "--kinds", "kill_everything", timeout=30)
    assert code == 2
    assert "kill_everything" in out and len(out.strip().splitlines()) == 1
