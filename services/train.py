"""`colloidnav train`: placeholder until the training issue lands."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=None, help="seconds to train")


def run(args: argparse.Namespace) -> int:
    print("colloidnav train: the distributed training run is not implemented yet (issue 4).")
    return 0
