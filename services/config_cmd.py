"""`colloidnav config`: print the config (defaults, or a file with overrides) as commented TOML."""

from __future__ import annotations

import argparse

from colloidnav.common.config import add_config_arguments, load_config, to_toml


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)


def run(args: argparse.Namespace) -> int:
    print(to_toml(load_config(args.config, args.set)), end="")
    return 0
