"""`colloidnav bench WHAT`: dispatches to each part's own benchmark module.

Every benchmark takes `--json` (a JSON object as the last line) and `--seconds`; a module
with its own `add_arguments(parser)` gets its extra flags too (`colloidnav bench training
--help`); `colloidnav bench --help` lists every kind's flags.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import textwrap

from colloidnav.common.cliutil import HelpFormatter

BENCHES = {what: f"colloidnav.services.bench.{what}" for what in (
    "sim", "replay", "learner", "actor", "training", "scaling", "imitation", "teacher", "chaos",
    "soak")}


class _RawEpilogFormatter(argparse.RawDescriptionHelpFormatter, HelpFormatter):
    """Defaults shown, the epilog (each kind's flags) kept as laid out."""


def kinds_help() -> str:
    """Each kind's own flags, as its `--help` shows them (imports every benchmark module)."""
    parts = ["flags of each kind (after `colloidnav bench KIND`):"]
    for what in sorted(BENCHES):
        module = importlib.import_module(BENCHES[what])
        p = argparse.ArgumentParser(prog=f"colloidnav bench {what}", add_help=False,
                                    formatter_class=HelpFormatter)
        if hasattr(module, "add_arguments"):
            module.add_arguments(p)
        formatter = p._get_formatter()
        formatter.add_arguments(p._actions)
        flags = textwrap.indent(formatter.format_help().rstrip(), "    ")
        parts.append(f"\n  {what}:\n{flags}" if flags else f"\n  {what}: --json and --seconds only")
    return "\n".join(parts)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("what", choices=sorted(BENCHES), help="what to benchmark")
    parser.add_argument("--json", action="store_true", help="print a JSON object as last line")
    parser.add_argument("--seconds", type=float, default=5.0, help="time budget per figure")
    what = next((a for a in sys.argv[2:] if a in BENCHES), None)
    module = importlib.import_module(BENCHES[what]) if what else None
    if module is not None and hasattr(module, "add_arguments"):
        module.add_arguments(parser)
    elif what is None and {"-h", "--help"} & set(sys.argv[2:]):
        parser.formatter_class = _RawEpilogFormatter
        parser.epilog = kinds_help()


def run(args: argparse.Namespace) -> int:
    return int(importlib.import_module(BENCHES[args.what]).run(args) or 0)
