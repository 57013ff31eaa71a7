"""Command-line helpers shared by every service.

Every flag `--foo-bar` of a service can also be set by the environment variable
`COLLOIDNAV_FOO_BAR` (for compose, Swarm and Kubernetes); an explicit flag wins.
"""

from __future__ import annotations

import argparse
import os

ENV_PREFIX = "COLLOIDNAV_"


class UsageError(Exception):
    """A mistake of the user's (a missing file, a wrong name): `colloidnav` prints the
    message as one line on stderr and exits 2, as argparse does for a wrong flag."""


class HelpFormatter(argparse.HelpFormatter):
    """Help that shows each option's default, unless it is unset (None, False, []) or the
    help text already names it."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        default = action.default
        if (
            not action.option_strings
            or default is None
            or default is False
            or default == argparse.SUPPRESS
            or default == ""
            or (isinstance(default, list | tuple) and not default)
            or "(default" in text
            or "%(default)" in text
        ):
            return action.help
        return f"{text} (default: %(default)s)".strip()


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
