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
from colloidnav.common.config import Config, add_config_arguments, config_field, load_config
from colloidnav.common.logsetup import add_logging_arguments, setup_logging
from colloidnav.common.metrics import endpoint_tls, serve_metrics
from colloidnav.common.wire.keys import (
    add_key_arguments,
    check_bind,
    check_metrics_bind,
    load_server,
)
from colloidnav.services.replay.server import ReplayServer
from colloidnav.services.replay.server_config import (
    DEFAULT_BIND,
    DEFAULT_MAX_FRAME_BYTES,
    ServerConfig,
)

log = logging.getLogger("colloidnav.replay")


CONFIG_FLAGS = {
    "capacity": "replay.capacity", "width": "env.sensor_width",
    "priority_exponent": "replay.priority_exponent",
    "importance_exponent": "replay.importance_exponent", "her_k": "replay.her_k",
    "n_step": "replay.n_step", "gamma": "learner.gamma", "min_size": "replay.min_size",
    "samples_per_insert": "replay.samples_per_insert", "ratio_tolerance": "replay.ratio_tolerance",
    "snapshot_interval": "replay.snapshot_interval_s", "wal_fsync_ms": "replay.wal_fsync_ms",
}
"""Flags that are shorthands for one config key each (`--capacity N` = `--set
replay.capacity=N`); their types, defaults and help are the config's."""
FLAG_ALIASES = {"priority_exponent": "--alpha", "importance_exponent": "--beta",
                "ratio_tolerance": "--error-buffer"}
"""The names these flags had before their config keys were renamed."""
SWITCH_FLAGS = {
    "sampling": ("replay.prioritized", {"prioritized": "true", "uniform": "false"}),
    "wal": ("replay.wal", {"on": "true", "off": "false"}),
}
"""Flags that name a boolean config key's two values."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Settings left unset come from the config (`colloidnav config`)."""
    add_config_arguments(parser)
    parser.add_argument("--bind", default=DEFAULT_BIND,
                        help="ZeroMQ endpoint (port * = any free; tcp://0.0.0.0:PORT: every "
                        "interface)")
    parser.add_argument("--metrics-port", type=int, default=0,
                        help="Prometheus port (0 = any free; -1 = off)")
    parser.add_argument("--snapshot-dir", type=Path, default=None,
                        help="snapshot folder (restored on start), also the write-ahead log's; "
                        "needed unless --wal off")
    for flag, key in CONFIG_FLAGS.items():
        kind, doc = config_field(key)
        names = ["--" + flag.replace("_", "-"), *([FLAG_ALIASES[flag]] if flag in FLAG_ALIASES
                                                  else [])]
        parser.add_argument(*names, dest=flag, type=kind, default=None, help=f"{doc} (sets {key})")
    for flag, (key, values) in SWITCH_FLAGS.items():
        parser.add_argument("--" + flag, choices=tuple(values), default=None,
                            help=f"{config_field(key)[1]} (sets {key})")
    parser.add_argument("--max-frame-bytes", type=int, default=DEFAULT_MAX_FRAME_BYTES,
                        help="larger frames are rejected (reason oversized)")
    parser.add_argument("--seed", type=int, default=None, help="seed of the sampler")
    add_key_arguments(parser)
    add_logging_arguments(parser)
    apply_env_defaults(parser)


def resolve_config(args: argparse.Namespace) -> Config:
    """The config file / COLLOIDNAV_SET / --set, then the flags given, which win."""
    sets = list(args.set)
    for flag, key in CONFIG_FLAGS.items():
        if getattr(args, flag, None) is not None:
            sets.append(f"{key}={getattr(args, flag)}")
    for flag, (key, values) in SWITCH_FLAGS.items():
        if getattr(args, flag, None) is not None:
            sets.append(f"{key}={values[getattr(args, flag)]}")
    return load_config(args.config, sets)


def check_durability(args: argparse.Namespace, config: Config) -> None:
    """UsageError for the write-ahead log on without a folder to keep it in; with the log
    off and no folder, a warning: nothing the server acknowledges outlives it."""
    if args.snapshot_dir is not None:
        return
    if config.replay.wal:
        raise UsageError(
            "the write-ahead log (replay.wal, on by default) needs a folder: pass "
            "--snapshot-dir DIR, or --wal off (--set replay.wal=false) to run without durable "
            "acknowledgements")
    log.warning("no --snapshot-dir and the write-ahead log off: acknowledgements are not "
                "durable, a restart or crash loses every stored transition")


def run(args: argparse.Namespace) -> int:
    setup_logging("replay", args.log_level, args.log_format)
    run_config = resolve_config(args)
    keys = load_server(args.keys, "replay") if args.keys is not None else None
    check_bind(args.bind, keys=keys is not None, insecure=args.insecure, what="the replay server")
    if args.metrics_port >= 0:
        check_metrics_bind(args)
    tls = endpoint_tls(args)
    check_durability(args, run_config)
    config = ServerConfig.from_config(
        run_config, bind=args.bind, snapshot_dir=args.snapshot_dir,
        max_frame_bytes=args.max_frame_bytes, seed=args.seed, keys=keys,
    )
    log.info("config %s", config)
    server = ReplayServer(config)
    server.restore()
    signal.signal(signal.SIGTERM, lambda *_: server.request_stop())
    signal.signal(signal.SIGINT, lambda *_: server.request_stop())
    if args.metrics_port >= 0:
        port = serve_metrics(args.metrics_port, server.metrics.registry, args.metrics_addr,
                             tls=tls)
        log.info("metrics port=%d", port)
    server.bind()
    try:
        server.serve()
    finally:
        server.close()
    return 0
