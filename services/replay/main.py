"""`colloidnav replay`: the replay server as a process (flags or COLLOIDNAV_* variables).

Its write-ahead log (`replay.wal`, on by default) lives in the snapshot folder, so without
`--snapshot-dir` the server refuses to start unless the log is switched off (`--wal off` or
`--set replay.wal=false`); it then starts with a warning that acknowledgements are not
durable.
"""

from __future__ import annotations

import argparse
import logging
import signal
from pathlib import Path

from colloidnav.common.cliutil import UsageError, apply_env_defaults
from colloidnav.common.config import add_config_arguments, load_config
from colloidnav.common.logsetup import add_logging_arguments, setup_logging
from colloidnav.common.metrics import serve_metrics
from colloidnav.common.wire.keys import add_key_arguments, check_bind, load_server
from colloidnav.services.replay.buffer import SamplingConfig
from colloidnav.services.replay.server import ReplayServer
from colloidnav.services.replay.server_config import (
    DEFAULT_BIND,
    DEFAULT_MAX_FRAME_BYTES,
    ServerConfig,
)

log = logging.getLogger("colloidnav.replay")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Settings left unset come from the config's [replay] section (`colloidnav config`)."""
    add_config_arguments(parser)
    a = parser.add_argument
    a("--bind", default=DEFAULT_BIND,
      help="ZeroMQ endpoint (port * = any free; tcp://0.0.0.0:PORT: every interface)")
    a("--metrics-port", type=int, default=0, help="Prometheus port (0 = any free; -1 = off)")
    a("--snapshot-dir", type=Path, default=None,
      help="snapshot folder (restored on start), also the write-ahead log's; needed unless "
      "--wal off")
    a("--snapshot-interval", type=float, default=None, help="seconds between snapshots")
    a(
        "--wal", choices=("on", "off"), default=None,
        help="write-ahead log in the snapshot folder: acknowledge a chunk only once it is "
        "fsynced there (off: a kill -9 loses what came after the last snapshot)",
    )
    a("--wal-fsync-ms", type=float, default=None,
      help="longest an acknowledgement waits for the log's fsync under steady input")
    a("--capacity", type=int, default=None, help="transitions kept (FIFO eviction)")
    a("--width", type=int, default=None, help="sensor width W of the images")
    a(
        "--sampling",
        choices=("prioritized", "uniform"),
        default=None,
        help="proportional prioritised or uniform sampling",
    )
    a("--alpha", type=float, default=None, help="priority exponent")
    a("--beta", type=float, default=None, help="importance-weight exponent")
    a("--her-k", type=float, default=None, help="HER future ratio k (relabel k/(k+1)); 0 = off")
    a(
        "--n-step", type=int, default=None,
        help="n-step returns built at sample time, HER-compatible (1 = one-step)",
    )
    a("--gamma", type=float, default=None, help="discount of the n-step returns")
    a(
        "--shaping", type=float, default=None,
        help="weight k of the potential k exp(-d / scale) on the goal distance d; 0 = off. "
        "Geodesic d needs actors with replay.shaping > 0 in their config; else the straight line",
    )
    a("--shaping-scale", type=float, default=None, help="length scale of the potential (a)")
    a("--min-size", type=int, default=None, help="transitions stored before sampling starts")
    a(
        "--samples-per-insert",
        type=float,
        default=None,
        help="target samples per inserted transition; 0 = no rate limit",
    )
    a(
        "--error-buffer",
        type=float,
        default=None,
        help="tolerance around the ratio, in sampled transitions",
    )
    a(
        "--max-frame-bytes",
        type=int,
        default=DEFAULT_MAX_FRAME_BYTES,
        help="larger frames are rejected (reason oversized)",
    )
    a("--seed", type=int, default=None, help="seed of the sampler")
    add_key_arguments(parser)
    add_logging_arguments(parser)
    apply_env_defaults(parser)


def resolve_from_config(args: argparse.Namespace) -> None:
    """Fill every flag left unset from the config file / COLLOIDNAV_SET / --set."""
    config = load_config(args.config, args.set)
    r = config.replay
    defaults = {
        "snapshot_interval": r.snapshot_interval_s,
        "wal": "on" if r.wal else "off",
        "wal_fsync_ms": r.wal_fsync_ms,
        "wal_max_mb": r.wal_max_mb,
        "capacity": r.capacity,
        "width": config.env.sensor_width,
        "sampling": "prioritized" if r.prioritized else "uniform",
        "alpha": r.alpha,
        "beta": r.beta,
        "her_k": r.her_k,
        "n_step": r.n_step,
        "gamma": config.learner.gamma,
        "shaping": r.shaping,
        "shaping_scale": r.shaping_scale,
        "min_size": r.min_size,
        "samples_per_insert": r.samples_per_insert,
        "error_buffer": r.error_buffer,
    }
    for name, value in defaults.items():
        if getattr(args, name, None) is None:
            setattr(args, name, value)


def check_durability(args: argparse.Namespace) -> None:
    """UsageError for the write-ahead log on without a folder to keep it in; with the log
    off and no folder, a warning: nothing the server acknowledges outlives it."""
    if args.snapshot_dir is not None:
        return
    if args.wal == "on":
        raise UsageError(
            "the write-ahead log (replay.wal, on by default) needs a folder: pass "
            "--snapshot-dir DIR, or --wal off (--set replay.wal=false) to run without durable "
            "acknowledgements")
    log.warning("no --snapshot-dir and the write-ahead log off: acknowledgements are not "
                "durable, a restart or crash loses every stored transition")


def run(args: argparse.Namespace) -> int:
    setup_logging("replay", args.log_level, args.log_format)
    resolve_from_config(args)
    keys = load_server(args.keys, "replay") if args.keys is not None else None
    check_bind(args.bind, keys=keys is not None, insecure=args.insecure, what="the replay server")
    if args.metrics_port >= 0:
        check_bind(args.metrics_addr, keys=keys is not None, insecure=args.insecure,
                   what="the metrics endpoint")
    check_durability(args)
    config = ServerConfig(
        bind=args.bind,
        capacity=args.capacity,
        width=args.width,
        sampling=SamplingConfig(
            prioritized=args.sampling == "prioritized",
            alpha=args.alpha,
            beta=args.beta,
            her_k=args.her_k,
            n_step=args.n_step,
            gamma=args.gamma,
            shaping=args.shaping,
            shaping_scale=args.shaping_scale,
        ),
        min_size=args.min_size,
        samples_per_insert=args.samples_per_insert,
        error_buffer=args.error_buffer,
        snapshot_dir=args.snapshot_dir,
        snapshot_interval_s=args.snapshot_interval,
        wal=args.wal == "on",
        wal_fsync_ms=args.wal_fsync_ms,
        wal_max_mb=args.wal_max_mb,
        max_frame_bytes=args.max_frame_bytes,
        seed=args.seed,
        keys=keys,
    )
    log.info("config %s", config)
    server = ReplayServer(config)
    server.restore()
    signal.signal(signal.SIGTERM, lambda *_: server.request_stop())
    signal.signal(signal.SIGINT, lambda *_: server.request_stop())
    if args.metrics_port >= 0:
        port = serve_metrics(args.metrics_port, server.metrics.registry, args.metrics_addr)
        log.info("metrics port=%d", port)
    server.bind()
    try:
        server.serve()
    finally:
        server.close()
    return 0
