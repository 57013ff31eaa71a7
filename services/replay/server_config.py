"""The replay server's settings. Those of the config's [replay] section keep its names and
take its defaults (`common.config.ReplayConfig`, the one source of them); the sampling's
discount is the learner's gamma."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from colloidnav.common.config import REPLAY_ADDRESS, Config, ReplayConfig
from colloidnav.common.learning import SamplingConfig
from colloidnav.common.params import SENSOR_WIDTH
from colloidnav.common.wire import keys as k

_REPLAY = ReplayConfig()
DEFAULT_BIND = REPLAY_ADDRESS
DEFAULT_MAX_FRAME_BYTES = 16 * 1024 * 1024


@dataclass(frozen=True)
class ServerConfig:
    bind: str = DEFAULT_BIND
    capacity: int = _REPLAY.capacity
    width: int = SENSOR_WIDTH
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    min_size: int = _REPLAY.min_size
    """Transitions stored before any sample is served."""
    samples_per_insert: float = _REPLAY.samples_per_insert
    ratio_tolerance: float = _REPLAY.ratio_tolerance
    snapshot_dir: Path | None = None
    snapshot_interval_s: float = _REPLAY.snapshot_interval_s
    """Seconds between snapshots; 0 snapshots only on SIGTERM and on request."""
    max_frame_bytes: int = DEFAULT_MAX_FRAME_BYTES
    max_pending_bytes: int = 256 * 1024 * 1024
    """Held-back inserts beyond this are refused with reason queue_full."""
    max_pending_inserts: int = 65_536
    """Most held-back inserts (each actor holds at most a few in flight); then queue_full."""
    max_pending_samples: int = 1024
    """Most held-back sample requests; the oldest is answered queue_full to make room."""
    max_heartbeats: int = 4096
    """Most heartbeat senders remembered; the one heard from longest ago is dropped first."""
    max_clients: int = 4096
    """Most actor (and learner) connections tracked for the connected-clients gauges."""
    wal: bool = _REPLAY.wal
    """Log each stored chunk before acknowledging it (needs snapshot_dir)."""
    wal_fsync_ms: float = _REPLAY.wal_fsync_ms
    """Longest an acknowledgement waits for its fsync while input keeps arriving."""
    wal_max_mb: float = _REPLAY.wal_max_mb
    """A log this long (in MB, 10**6 bytes) triggers a snapshot (which empties it)."""
    seed: int | None = None
    keys: k.ServerKeys | None = None
    """CURVE keys (common.wire.keys): only known clients connect, each limited to its role's
    requests; None: plain, and every client may ask anything."""

    @classmethod
    def from_config(cls, config: Config, **settings: object) -> ServerConfig:
        """The server a run's config describes: its [replay] section, the sensor width of
        [env] and the sampling's discount (learner.gamma); `settings` are the server's own
        (bind, snapshot_dir, keys, ...)."""
        r = config.replay
        return cls(
            capacity=r.capacity, width=config.env.sensor_width,
            sampling=SamplingConfig.from_config(config), min_size=r.min_size,
            samples_per_insert=r.samples_per_insert, ratio_tolerance=r.ratio_tolerance,
            snapshot_interval_s=r.snapshot_interval_s, wal=r.wal, wal_fsync_ms=r.wal_fsync_ms,
            wal_max_mb=r.wal_max_mb, **settings,  # type: ignore[arg-type]
        )

    @property
    def wal_max_bytes(self) -> int:
        return int(self.wal_max_mb * 1e6)
