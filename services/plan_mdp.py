"""`colloidnav mdp`: plan the model-based MDP baseline on a known map and save it.

    colloidnav mdp --map Rectangles --target 40,40 --out runs/mdp-rect.npz

The file holds the policy and values per (cell, orientation bin); `make_policy("mdp",
path=FILE)` drives the continuous simulator with it like any other policy.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time

from colloidnav.common.baselines.mdp import describe, solve_map
from colloidnav.common.cliutil import apply_env_defaults
from colloidnav.common.params import PRESETS, physics_preset
from colloidnav.common.sim.mapgen import get_map


def _pair(text: str, kind: type = float) -> tuple:
    parts = text.split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected two comma-separated numbers, got {text!r}")
    return tuple(kind(p) for p in parts)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--map", required=True, help="map name (e.g. Rectangles) or map file")
    parser.add_argument("--target", required=True, type=_pair, help="target X,Y in a")
    parser.add_argument("--out", required=True, help="output .npz (policy, values, grid, ...)")
    parser.add_argument("--bins", type=int, default=16, help="orientation bins (default 16)")
    parser.add_argument(
        "--size", type=lambda t: _pair(t, int), default=None,
        help="COLS,ROWS: lattice extent; required for FreeSpace (walls at its edges), crops "
        "other maps",
    )
    parser.add_argument("--physics", default="default", choices=sorted(PRESETS),
                        help="physics preset (default 'default')")
    parser.add_argument("--seed", type=int, default=0, help="Monte Carlo seed (default 0)")
    parser.add_argument("--jump-samples", type=int, default=4000,
                        help="free-space Monte Carlo runs per orientation bin (default 4000)")
    parser.add_argument("--resim-samples", type=int, default=64,
                        help="runs per state re-simulated near obstacles (default 64)")
    parser.add_argument(
        "--resim-threshold", type=float, default=0.02,
        help="re-simulate states whose free-space jumps are blocked with at least this "
        "probability; negative: never (blocked jumps stay put) (default 0.02)",
    )
    parser.add_argument("--tol", type=float, default=1e-3,
                        help="value iteration stops below this change, in steps (default 1e-3)")
    parser.add_argument("--max-iter", type=int, default=20_000, help="value iteration cap")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    apply_env_defaults(parser)


def run(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    try:
        obstacle_map = get_map(args.map)
        result = solve_map(
            obstacle_map, args.target, physics_preset(args.physics), bins=args.bins,
            size=args.size, seed=args.seed, jump_samples=args.jump_samples,
            resim_threshold=None if args.resim_threshold < 0 else args.resim_threshold,
            resim_samples=args.resim_samples, tol=args.tol, max_iter=args.max_iter,
            verbose=not args.quiet,
        )
    except (KeyError, ValueError, FileNotFoundError) as err:
        print(f"colloidnav mdp: {err}", file=sys.stderr)
        return 2
    result.save(args.out)
    peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(describe(result), file=sys.stderr)
    summary = {
        "out": args.out, "map": args.map, "target": list(args.target),
        "lattice": list(result.grid.shape), "bins": result.bins,
        "seconds": round(time.perf_counter() - t0, 2), "peak_rss_mib": round(peak_mib, 1),
        **result.stats,
    }
    print(json.dumps(summary))
    return 0
