"""`colloidnav bench WHAT`: dispatches to each part's own benchmark module.

Every benchmark takes `--json` (a JSON object as the last line) and `--seconds`; a module
with its own `add_arguments(parser)` gets its extra flags too (`colloidnav bench training
--help`).
"""

from __future__ import annotations

import argparse
import importlib
import sys

BENCHES = {
    "sim": "common.bench_sim",
    "replay": "services.replay.bench",
    "learner": "services.learner.bench",
    "actor": "services.actor.bench",
    "training": "services.bench_training",
    "scaling": "services.bench_scaling",
    "imitation": "services.bench_imitation",
    "teacher": "services.bench_teacher",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("what", choices=sorted(BENCHES), help="what to benchmark")
    parser.add_argument("--json", action="store_true", help="print a JSON object as last line")
    parser.add_argument("--seconds", type=float, default=5.0, help="time budget per figure")
    what = next((a for a in sys.argv[2:] if a in BENCHES), None)
    module = importlib.import_module(BENCHES[what]) if what else None
    if module is not None and hasattr(module, "add_arguments"):
        module.add_arguments(parser)


def run(args: argparse.Namespace) -> int:
    return int(importlib.import_module(BENCHES[args.what]).run(args) or 0)
