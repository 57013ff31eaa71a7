"""The `colloidnav` command: one entry point, a subcommand per role.

Subcommands import their module lazily so that `colloidnav --help` is instant and each
service loads only what it needs.

A user's mistake (a bad `--set` value, an unknown choice, a missing file) is one line on
stderr and exit status 2, as argparse does for a wrong flag; COLLOIDNAV_TRACEBACK=1 shows the
traceback instead.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from colloidnav.common.cliutil import HelpFormatter, UsageError

# name -> (module under colloidnav.services with `add_arguments(parser)` and `run(args) ->
# int`, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {}
# old name -> the subcommand it now stands for: it works the same, with a note on stderr
DEPRECATED: dict[str, str] = {}


def register(name: str, module: str, help_text: str) -> None:
    SUBCOMMANDS[name] = (f"colloidnav.services.{module}", help_text)


def deprecate(old: str, new: str) -> None:
    """Keep `old` as an alias of subcommand `new` (for one release)."""
    DEPRECATED[old] = new


register("train", "launcher.train",
         "run replay, learner, actors and evaluator locally (no Docker)")
register("status", "status", "how a run stands: processes, counters, last evaluation")
register("plot", "plot", "plot a run's learning curves against env steps (PNG)")
register("render", "render_cmd", "watch a trained agent: greedy episodes on a map as GIF or MP4")
register("actor", "actor.main", "simulate particles epsilon-greedily, stream transitions")
register("evaluator", "evaluator.main", "greedy evaluation of weights or a checkpoint")
register("mdp", "plan_mdp", "plan the model-based MDP baseline on a known map and save it")
register("replay", "replay.main", "replay server: stores transitions, serves batches")
register("learner", "learner.main", "Double-DQN learner: pulls batches, publishes weights")
register("report", "report.main",
         "regenerate the paper's figures and report from a run or checkpoint")
deprecate("evaluate", "report")
register("keys", "keys_cmd",
         "make a key set (CURVE keys of the servers and of each client role)")
register("export", "export_cmd",
         "write a run's greedy policy as an ONNX or TorchScript file, with its observation spec")
register("config", "config_cmd", "print the config as commented TOML (defaults)")
register("prometheus-config", "prometheus_config", "print a Prometheus scrape config")
register("bench", "bench",
         "benchmarks that print figures: sim, replay, learner, actor, training, scaling, "
         "imitation, teacher, soak, chaos")


def version() -> str:
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as package_version

    try:
        return package_version("colloidnav")
    except PackageNotFoundError:  # run from a source tree that was never installed
        return "unknown"


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; only `command`'s module (default: the one named in sys.argv) is imported."""
    if command is None:
        command = sys.argv[1] if len(sys.argv) > 1 else None
    parser = argparse.ArgumentParser(
        prog="colloidnav",
        description="Distributed deep Q-learning for colloidal robots navigating unknown "
        "obstacle fields (Yang, Bevan & Li). Every service also runs alone.",
        formatter_class=HelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"colloidnav {version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module, help_text) in SUBCOMMANDS.items():
        aliases = [old for old, new in DEPRECATED.items() if new == name]
        p = sub.add_parser(name, aliases=aliases, help=help_text, description=help_text,
                           formatter_class=HelpFormatter)
        p.set_defaults(_module=module)
        # Modules are imported to add their own arguments only when that command runs.
        if name == command or command in aliases:
            importlib.import_module(module).add_arguments(p)
    return parser


def user_error_types() -> tuple[type[BaseException], ...]:
    from colloidnav.common.config import ConfigError
    from colloidnav.common.sim.maps import MapFormatError

    return (UsageError, ConfigError, MapFormatError, FileNotFoundError, NotADirectoryError,
            IsADirectoryError)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    sys.argv[1:] = argv
    command = argv[0] if argv else None
    if command in DEPRECATED:
        print(f"colloidnav: 'colloidnav {command}' is deprecated in favour of "
              f"'colloidnav {DEPRECATED[command]}'", file=sys.stderr)
    try:
        args = build_parser(command).parse_args(argv)
        return int(importlib.import_module(args._module).run(args) or 0)
    except SystemExit:  # --help, --version, argparse's usage errors: before the clause below
        raise  # imports (numba, scipy) to name the types it catches
    except user_error_types() as e:
        if os.environ.get("COLLOIDNAV_TRACEBACK"):
            raise
        message = str(e) if not isinstance(e, OSError) or not e.filename else (
            f"{e.strerror or e}: {e.filename}")
        prog = f"colloidnav {command}" if command else "colloidnav"
        print(f"{prog}: error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
