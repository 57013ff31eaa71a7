"""The `colloidnav` command: one entry point, a subcommand per role.

Subcommands import their module lazily so that `colloidnav --help` is instant and each
service loads only what it needs.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module with `add_arguments(parser)` and `run(args) -> int`, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {}


def register(name: str, module: str, help_text: str) -> None:
    SUBCOMMANDS[name] = (module, help_text)


register("train", "services.train", "run replay, learner, actors and evaluator locally (no Docker)")
register("actor", "services.actor.main", "simulate particles epsilon-greedily, stream transitions")
register("evaluator", "services.evaluator.main", "greedy evaluation of weights or a checkpoint")
register("mdp", "services.mdp", "plan the model-based MDP baseline on a known map and save it")
register("replay", "services.replay.main", "replay server: stores transitions, serves batches")
register("learner", "services.learner.main", "Double-DQN learner: pulls batches, publishes weights")
register("evaluate", "services.report.main",
         "regenerate the paper's figures and report from a run or checkpoint")
register("config", "services.config_cmd", "print the config as commented TOML (defaults)")
register("prometheus-config", "services.prometheus_config", "print a Prometheus scrape config")
register("bench", "services.bench",
         "benchmarks that print figures: sim, replay, learner, actor, training, scaling, imitation")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="colloidnav",
        description="Distributed deep Q-learning for colloidal robots navigating unknown "
        "obstacle fields (Yang, Bevan & Li). Every service also runs alone.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module)
        # Modules are imported to add their own arguments only when that command runs.
        if name in sys.argv[1:2]:
            importlib.import_module(module).add_arguments(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    sys.argv[1:] = argv
    args = build_parser().parse_args(argv)
    return int(importlib.import_module(args._module).run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
