"""Command-line helpers shared by every service.

Every flag `--foo-bar` of a service can also be set by the environment variable
`COLLOIDNAV_FOO_BAR` (for compose, Swarm and Kubernetes); an explicit flag wins.
"""

from __future__ import annotations

import argparse
import os

ENV_PREFIX = "COLLOIDNAV_"


def env_name(option: str) -> str:
    return ENV_PREFIX + option.lstrip("-").replace("-", "_").upper()


def apply_env_defaults(parser: argparse.ArgumentParser) -> None:
    """Take defaults from COLLOIDNAV_* variables; show the variable in each flag's help."""
    for action in parser._actions:
        longs = [o for o in action.option_strings if o.startswith("--")]
        # Repeatable flags (--set) read their variable themselves (COLLOIDNAV_SET="a=1;b=2").
        if not longs or action.dest == "help" or isinstance(action, argparse._AppendAction):
            continue
        var = env_name(longs[0])
        action.help = f"{action.help or ''} [env {var}]".strip()
        if var not in os.environ:
            continue
        raw = os.environ[var]
        if isinstance(action, argparse._StoreTrueAction):
            action.default = raw.strip().lower() in ("1", "true", "yes", "on")
        elif isinstance(action, argparse._StoreFalseAction):
            action.default = raw.strip().lower() not in ("1", "true", "yes", "on")
        else:
            action.default = action.type(raw) if callable(action.type) else raw
            action.required = False


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free right now on `host` (for launchers and benchmarks on loopback)."""
    import socket

    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])
