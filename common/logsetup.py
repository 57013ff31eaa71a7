"""One logging setup for every service: `--log-level` and `--log-format text|json`.

The flags default to the variables COLLOIDNAV_LOG_LEVEL and COLLOIDNAV_LOG_FORMAT (set by the
compose, Swarm and Kubernetes files); an explicit flag wins. `plain` is accepted as another
name of `text`. The json format writes one object a line (time, level, service, logger,
message, and the traceback when there is one), for log collectors.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from typing import IO, Any

from colloidnav.common.cliutil import UsageError

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")
LOG_FORMATS = ("text", "json")
_FORMAT_ALIASES = {"plain": "text", "txt": "text", "jsonl": "json"}


def log_level(value: str) -> str:
    """`info` -> `INFO` (argparse type; the choices check follows)."""
    return str(value).strip().upper()


def log_format(value: str) -> str:
    """`plain` / `TEXT` -> `text`, `JSON` -> `json` (argparse type; the choices check follows)."""
    name = str(value).strip().lower()
    return _FORMAT_ALIASES.get(name, name)


def add_logging_arguments(parser: argparse.ArgumentParser) -> None:
    """`--log-level` and `--log-format`, their defaults read from the environment."""
    parser.add_argument(
        "--log-level", type=log_level, choices=LOG_LEVELS,
        default=log_level(os.environ.get("COLLOIDNAV_LOG_LEVEL", "INFO")),
        help="logging level",
    )
    parser.add_argument(
        "--log-format", type=log_format, choices=LOG_FORMATS,
        default=log_format(os.environ.get("COLLOIDNAV_LOG_FORMAT", "text")),
        help="text: one readable line per record; json: one JSON object per line",
    )


class JsonFormatter(logging.Formatter):
    """One JSON object per record."""

    def __init__(self, service: str) -> None:
        super().__init__()
        self.service = service

    def format(self, record: logging.LogRecord) -> str:
        out: dict[str, Any] = {
            "time": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created))
            + f".{int(record.msecs):03d}Z",
            "level": record.levelname,
            "service": self.service,
            "logger": record.name,
            "message": record.getMessage(),
        }
        if record.exc_info:
            out["exc_info"] = self.formatException(record.exc_info)
        return json.dumps(out)


def make_formatter(service: str, fmt: str) -> logging.Formatter:
    if fmt == "json":
        return JsonFormatter(service)
    return logging.Formatter(f"%(asctime)s {service} %(levelname)s %(message)s")


def setup_logging(
    service: str, level: str = "INFO", fmt: str = "text", stream: IO[str] | None = None
) -> None:
    """Configure the root logger for `service` (replaces any handler set before)."""
    level, fmt = log_level(level), log_format(fmt)
    if level not in LOG_LEVELS:
        raise UsageError(f"log level {level!r}: choose one of {', '.join(LOG_LEVELS)}")
    if fmt not in LOG_FORMATS:
        raise UsageError(f"log format {fmt!r}: choose text or json (COLLOIDNAV_LOG_FORMAT)")
    handler = logging.StreamHandler(sys.stderr if stream is None else stream)
    handler.setFormatter(make_formatter(service, fmt))
    logging.basicConfig(level=level, handlers=[handler], force=True)
