"""Every fault kind `colloidnav bench chaos` can inject, by name, and those drawn again once
each kind has had its turn."""

from __future__ import annotations

from collections.abc import Callable

from colloidnav.services.bench.chaos_faults import (
    Chaos,
    Evidence,
    bad_chunks,
    corrupt_checkpoint,
    corrupt_snapshot,
    disk_full,
    kill_service,
    sigstop_learner,
    unauthorised_client,
    wrong_shape_weights,
)
from colloidnav.services.bench.chaos_log_faults import damaged_log_record, fsync_failure
from colloidnav.services.bench.chaos_peer_faults import (
    oversized_message,
    stream_spoofing,
    zap_death,
)

FAULTS: dict[str, Callable[[Chaos], tuple[bool, Evidence]]] = {
    "kill_replay": kill_service("replay"),
    "kill_learner": kill_service("learner"),
    "kill_actor": kill_service("actor"),
    "kill_evaluator": kill_service("evaluator"),
    "corrupt_checkpoint": corrupt_checkpoint,
    "corrupt_snapshot": corrupt_snapshot,
    "disk_full": disk_full,
    "bad_chunks": bad_chunks,
    "wrong_shape_weights": wrong_shape_weights,
    "unauthorised_client": unauthorised_client,
    "sigstop_learner": sigstop_learner,
    "fsync_failure": fsync_failure,
    "damaged_log_record": damaged_log_record,
    "stream_spoofing": stream_spoofing,
    "oversized_message": oversized_message,
    "zap_death": zap_death,
}
REPEATABLE = ("kill_replay", "kill_learner", "kill_actor", "kill_evaluator", "sigstop_learner",
              "bad_chunks", "fsync_failure", "stream_spoofing", "oversized_message", "zap_death")
"""The kinds drawn again once every kind has had its turn."""
