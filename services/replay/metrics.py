"""Prometheus metrics of the replay server (prefix colloidnav_replay_)."""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram

from colloidnav.common.metrics import register_service_metrics
from colloidnav.common.wire.keys import REFUSAL_REASONS
from colloidnav.common.wire.protocol import REASONS

_LATENCY_BUCKETS = (1e-4, 2.5e-4, 5e-4, 1e-3, 2.5e-3, 5e-3, 1e-2, 2.5e-2, 5e-2, 0.1, 0.5, 1.0)


class ReplayMetrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        r, p = self.registry, "colloidnav_replay_"
        register_service_metrics(r)
        self.size = Gauge(p + "size", "transitions stored", registry=r)
        self.capacity = Gauge(p + "capacity", "transitions the buffer can hold", registry=r)
        self.inserts = Counter(p + "inserts", "transitions inserted", registry=r)
        self.samples = Counter(p + "samples", "transitions sampled", registry=r)
        self.relabelled = Counter(p + "relabelled", "sampled transitions relabelled", registry=r)
        self.priority_updates = Counter(
            p + "priority_updates", "priority updates applied", ["result"], registry=r
        )
        self.rejected = Counter(
            p + "rejected_messages", "malformed messages rejected", ["reason"], registry=r
        )
        for reason in REASONS:
            self.rejected.labels(reason=reason)
        self.auth_refused = Counter(
            p + "auth_refused",
            "connections refused at the CURVE handshake: reason=unknown_key (a client key "
            "not in the key set) or handshake (no keys, or another server's public key)",
            ["reason"], registry=r,
        )
        for reason in REFUSAL_REASONS:
            self.auth_refused.labels(reason=reason)
        self.zap_restarts = Counter(
            p + "zap_restarts", "ZAP handler threads restarted after they died (handshakes "
            "meanwhile are refused; connected clients are not affected)", registry=r,
        )
        self.forbidden = Counter(
            p + "forbidden_requests", "requests refused for the sender's role (answered "
            "forbidden where they carry a request id)", ["role", "request"], registry=r,
        )
        self.insert_latency = Histogram(
            p + "insert_latency_seconds",
            "time to store one chunk",
            buckets=_LATENCY_BUCKETS,
            registry=r,
        )
        self.sample_latency = Histogram(
            p + "sample_latency_seconds",
            "time to draw and encode one batch",
            buckets=_LATENCY_BUCKETS,
            registry=r,
        )
        self.blocked = Counter(
            p + "rate_limiter_blocked_seconds",
            "time requests waited for the rate limiter",
            ["op"],
            registry=r,
        )
        self.pending = Gauge(p + "pending_requests", "requests held back", ["op"], registry=r)
        self.actors = Gauge(p + "connected_actors", "clients that inserted lately", registry=r)
        self.learners = Gauge(p + "connected_learners", "clients that sampled lately", registry=r)
        self.snapshot_seconds = Gauge(
            p + "snapshot_seconds", "duration of the last snapshot", registry=r
        )
        self.snapshot_errors = Counter(
            p + "snapshot_errors",
            "snapshot files that failed: op=write (e.g. a full disk), op=restore (damaged "
            "file set aside), op=wal (a write-ahead log append or fsync failed)",
            ["op"],
            registry=r,
        )
        for op in ("write", "restore", "wal"):
            self.snapshot_errors.labels(op=op)
        self.duplicates = Counter(
            p + "duplicate_chunks",
            "chunks received again (resent) whose id the replay holds: acknowledged, not stored",
            registry=r,
        )
        self.wal_sync_latency = Histogram(
            p + "wal_fsync_seconds",
            "time of one write-ahead log fsync (acknowledgements wait for it)",
            buckets=_LATENCY_BUCKETS,
            registry=r,
        )
        self.wal_bytes = Gauge(
            p + "wal_bytes", "bytes in the current write-ahead log (rotated by each snapshot)",
            registry=r,
        )
        self.evicted = Counter(
            p + "evicted_entries",
            "entries dropped from a full per-client table (oldest first)",
            ["table"],
            registry=r,
        )
        for table in ("heartbeats", "pending_samples", "actors", "learners"):
            self.evicted.labels(table=table)
