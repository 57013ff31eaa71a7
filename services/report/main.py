"""`colloidnav report`: regenerate the paper's figures, summary.json and report.md.

    colloidnav report --run runs/exp1 --out reports/exp1       # newest checkpoint of a run
    colloidnav report --checkpoint runs/exp1/checkpoints/ckpt-00050000.pt --out rep
    colloidnav report --policy rule --out reports/rule           # no trained run needed
    colloidnav report --policy rule --quick --out /tmp/smoke     # seconds
    colloidnav report --run runs/teacher --baseline runs/paper --out rep   # two agents

Beside the policy, the success and Fig. 3 steps score two reference policies on the same
tasks: the rule of Eq. 3 (no map) and the geodesic teacher (knows the map; a ceiling).

Each step writes its PNG and data (CSV/NPZ) to OUT; a step that fails is reported in
summary.json and report.md and the others still run (exit status 1).
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

from colloidnav.common.cliutil import apply_env_defaults
from colloidnav.common.params import PRESETS, physics_preset
from colloidnav.services.report.context import DEFAULT, QUICK, Context, Progress

STEPS = ("trajectories", "displacements", "length_time", "msd", "msd_cover", "representation",
         "rule_fit", "success", "trap_size", "mdp_ceiling", "training")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group()
    src.add_argument("--run", help="run folder: its newest checkpoint, and eval.jsonl for the "
                     "training curve")
    src.add_argument("--checkpoint", help="checkpoint file or folder (ckpt-*.pt)")
    parser.add_argument("--out", required=True, help="output folder (created)")
    parser.add_argument("--policy", default="drl", choices=("drl", "rule", "always-on"),
                        help="what to evaluate: the checkpoint's greedy Q (default), or a "
                        "reference policy (no trained run needed)")
    parser.add_argument("--baseline", default=None, metavar="RUN_OR_CHECKPOINT",
                        help="a second trained agent (run folder or checkpoint), typically the "
                        "paper's method (actor.teacher=none, learner.margin_weight=0), scored "
                        "on the success maps beside the evaluated one")
    parser.add_argument("--physics", default=None, choices=sorted(PRESETS),
                        help="physics preset (default: the run's, else 'default')")
    parser.add_argument("--quick", action="store_true",
                        help="tiny sizes (seconds): tests and smoke runs, not a report")
    parser.add_argument("--skip-mdp", action="store_true",
                        help="no MDP baseline in Fig. 3 and no MDP beside the success rates "
                        "(saves their planning time, 2-3 of the report's 5.5 minutes)")
    parser.add_argument("--only", default=None,
                        help=f"comma-separated steps to run, of: {', '.join(STEPS)}")
    parser.add_argument("--seed", type=int, default=0, help="evaluation seed (default 0)")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    apply_env_defaults(parser)


def _agent(source: str) -> tuple[Any, dict[str, Any], dict[str, Any], str | None]:
    """(policy, provenance, training setup, physics preset) of a run or checkpoint; the
    provenance names the run folder, the checkpoint in it, the commit and the config
    without machine paths (`provenance.provenance`)."""
    import torch

    from colloidnav.common.agent.policy import find_checkpoint, load_checkpoint_payload, load_policy
    from colloidnav.services.report.provenance import provenance
    from colloidnav.services.report.references import training_setup

    torch.set_num_threads(1)
    path = find_checkpoint(source)
    payload = load_checkpoint_payload(path)
    config = payload.get("config", {})
    env = config.get("env", {}) if isinstance(config, dict) else {}
    physics = env.get("physics") if isinstance(env, dict) else None
    return load_policy(path), provenance(path, payload), training_setup(config), physics


def _policy(args: argparse.Namespace) -> tuple[Any, dict[str, Any] | None,
                                               dict[str, Any] | None, str | None]:
    """(policy, its provenance, its training setup, physics preset named by its config)."""
    from colloidnav.common.baselines.policies import make_policy

    if args.policy != "drl":
        return make_policy(args.policy), None, None, None
    source = args.checkpoint or args.run
    if source is None:
        raise ValueError("--policy drl needs --run or --checkpoint (or use --policy rule)")
    return _agent(source)


def _steps(ctx: Context, run_dir: Path | None) -> dict[str, Callable[[], dict[str, Any]]]:
    from colloidnav.services.report import (
        displacements,
        length_time,
        mdp_ceiling,
        msd,
        msd_cover,
        representation,
        rule_fit,
        success,
        training,
        trajectories,
        trap_size,
    )

    steps: dict[str, Callable[[], dict[str, Any]]] = {
        "trajectories": lambda: trajectories.build(ctx),
        "displacements": lambda: displacements.build(ctx),
        "length_time": lambda: length_time.build(ctx),
        "msd": lambda: msd.build(ctx),
        "msd_cover": lambda: msd_cover.build(ctx),
        "representation": lambda: representation.build(ctx),
        "rule_fit": lambda: rule_fit.build(ctx),
        "success": lambda: success.build(ctx),
        "trap_size": lambda: trap_size.build(ctx),
        "mdp_ceiling": lambda: mdp_ceiling.build(ctx),
    }
    if run_dir is not None:
        steps["training"] = lambda: training.build(ctx, run_dir)
    return steps


def _command(args: argparse.Namespace) -> str:
    """The command line that reproduces this report, its paths written without the machine's
    folders (relative to the working folder, or the folder's name: `provenance.shown_path`)."""
    from colloidnav.services.report.provenance import shown_path, shown_source

    parts = ["colloidnav", "report"]
    for flag in ("run", "checkpoint", "baseline", "out", "policy", "physics", "only"):
        value = getattr(args, flag)
        if value is not None and not (flag == "policy" and value == "drl"):
            if flag in ("run", "checkpoint", "baseline"):
                value = shown_source(value)
            elif flag == "out":
                value = shown_path(value)
            parts += [f"--{flag}", str(value)]
    parts += ["--quick"] * args.quick + ["--skip-mdp"] * args.skip_mdp
    if args.seed:
        parts += ["--seed", str(args.seed)]
    return shlex.join(parts)


def _json_safe(value: Any) -> Any:
    """numpy scalars to Python, nan/inf to None, recursively."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if hasattr(value, "item") and not isinstance(value, str):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def run(args: argparse.Namespace) -> int:
    from colloidnav.services.report import paper_check
    from colloidnav.services.report.report import headline, write_report

    t0 = time.perf_counter()
    progress = Progress(args.quiet)
    try:
        policy, source, setup, run_physics = _policy(args)
        baseline = baseline_source = baseline_setup = None
        if args.baseline is not None:
            baseline, baseline_source, baseline_setup, _ = _agent(args.baseline)
        physics = args.physics or run_physics or "default"
        params = physics_preset(physics)
        wanted = STEPS if args.only is None else tuple(x.strip() for x in args.only.split(","))
        unknown = sorted(set(wanted) - set(STEPS))
        if unknown:
            raise ValueError(f"unknown steps {unknown}; choose from {', '.join(STEPS)}")
    except (ValueError, FileNotFoundError) as err:
        print(f"colloidnav report: {err}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sizes = QUICK if args.quick else DEFAULT
    ctx = Context(policy=policy, policy_name=args.policy, params=params, out=out, sizes=sizes,
                  seed=args.seed, skip_mdp=args.skip_mdp, quick=args.quick, progress=progress,
                  method=setup["method"] if setup else None, baseline=baseline,
                  baseline_method=baseline_setup["method"] if baseline_setup else None)
    steps = _steps(ctx, Path(args.run) if args.run else None)
    sections: dict[str, Any] = {}
    seconds: dict[str, float] = {}
    errors: dict[str, str] = {}
    for name in wanted:
        if name not in steps:
            continue
        progress(f"{name}: start")
        t_step = time.perf_counter()
        try:
            sections[name] = steps[name]()
        except Exception as err:  # one broken figure must not cost the whole report
            traceback.print_exc(file=sys.stderr)
            errors[name] = f"{type(err).__name__}: {err}"
        seconds[name] = round(time.perf_counter() - t_step, 1)
        progress(f"{name}: done in {seconds[name]:.1f} s")
    summary: dict[str, Any] = {
        "command": _command(args),
        "policy": args.policy, "provenance": source, "physics": physics,
        "training": setup, "label": ctx.agent_label,
        "baseline": {"provenance": baseline_source, "training": baseline_setup,
                     "label": ctx.baseline_label} if baseline is not None else None,
        "vmax": params.vmax, "control_interval_tau": params.control_interval,
        "trans_diffusivity": params.trans_diffusivity,
        "quick": args.quick, "seed": args.seed, "wanted_L_s": list(sizes.lengths),
        "runtime_s": round(time.perf_counter() - t0, 1), "section_seconds": seconds,
        "errors": errors, "sections": sections,
    }
    summary.update(headline(sections))
    summary["paper_comparison"] = paper_check.rows(summary)
    summary = _json_safe(summary)
    (out / "summary.json").write_text(json.dumps(summary, indent=1, allow_nan=False))
    write_report(summary, out)
    progress(f"wrote {out / 'summary.json'} and {out / 'report.md'}")
    return 1 if errors else 0
