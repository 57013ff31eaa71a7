"""`colloidnav bench WHAT`: dispatches to each part's own benchmark module."""

from __future__ import annotations

import argparse
import importlib

BENCHES = {
    "sim": "common.bench_sim",
    "replay": "services.replay.bench",
    "learner": "services.learner.bench",
    "actor": "services.actor.bench",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("what", choices=sorted(BENCHES), help="what to benchmark")
    parser.add_argument("--json", action="store_true", help="print a JSON object as last line")
    parser.add_argument("--seconds", type=float, default=5.0, help="time budget per figure")


def run(args: argparse.Namespace) -> int:
    return int(importlib.import_module(BENCHES[args.what]).run(args) or 0)
