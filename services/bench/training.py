"""`colloidnav bench training`: learning curves of the embedded default over several seeds.

Runs `colloidnav train` once per seed (sequentially: the machine's cores are the budget),
reads each run's eval.jsonl and prints, per seed and map, the first time greedy success
reached the bar and whether it held from then on. Writes curves to OUT/curves.png and
OUT/curves.json. It takes seeds x duration.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from colloidnav.common.runfolder import read_eval_log


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seeds", type=int, default=3, help="independent runs")
    parser.add_argument("--duration", type=float, default=300.0, help="seconds per run")
    parser.add_argument("--actors", type=int, default=2, help="actors per run")
    parser.add_argument("--bar", type=float, default=0.95, help="success bar to report")
    parser.add_argument("--out", default="runs/bench-training", help="output folder")
    parser.add_argument("--set", action="append", default=[], help="config overrides")


def first_time_at(curve: list[tuple[float, float]], bar: float) -> tuple[float | None, bool]:
    """First time the success rate reached `bar`, and whether every later point held it."""
    for i, (t, rate) in enumerate(curve):
        if rate >= bar:
            return t, all(r >= bar for _, r in curve[i:])
    return None, False


def read_curves(run_dir: Path) -> dict[str, list[tuple[float, float]]]:
    curves: dict[str, list[tuple[float, float]]] = {}
    path = run_dir / "eval.jsonl"
    if not path.exists():
        return curves
    for record in read_eval_log(path):  # a torn last line is skipped
        for name, res in record["results"].items():
            curves.setdefault(name, []).append((record["time_s"], res["success_rate"]))
    return curves


def plot(all_curves: dict[int, dict[str, list[tuple[float, float]]]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted({n for c in all_curves.values() for n in c})
    fig, axes = plt.subplots(1, len(names), figsize=(4 * len(names), 3.2), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        for seed, curves in all_curves.items():
            if name in curves:
                t, r = zip(*curves[name], strict=True)
                ax.plot(t, r, marker=".", label=f"seed {seed}")
        ax.axhline(0.95, color="grey", ls="--", lw=0.8)
        ax.set_title(name)
        ax.set_xlabel("wall time (s)")
        ax.set_ylim(0, 1.02)
    axes[0][0].set_ylabel("greedy success rate")
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    all_curves: dict[int, dict[str, list[tuple[float, float]]]] = {}
    summary: dict[str, dict] = {}
    for seed in range(args.seeds):
        run_dir = out / f"seed-{seed}"
        if run_dir.exists():
            subprocess.run(["rm", "-rf", str(run_dir)], check=True)
        cmd = [sys.executable, "-m", "colloidnav", "train", "--actors", str(args.actors),
               "--duration", str(args.duration), "--run-dir", str(run_dir), "--seed", str(seed)]
        for item in args.set:
            cmd += ["--set", item]
        print(f"seed {seed}: {' '.join(cmd[2:])}", flush=True)
        t0 = time.monotonic()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        curves = read_curves(run_dir)
        all_curves[seed] = curves
        summary[str(seed)] = {}
        for name, curve in curves.items():
            t, held = first_time_at(curve, args.bar)
            summary[str(seed)][name] = {"time_to_bar_s": t, "held": held,
                                        "final": curve[-1][1] if curve else None}
            print(f"  {name:10s} first >= {args.bar:.0%} at {t} s, held: {held}, "
                  f"final {curve[-1][1]:.0%}", flush=True)
        print(f"  ({time.monotonic() - t0:.0f} s)", flush=True)
    (out / "curves.json").write_text(json.dumps({"curves": all_curves, "summary": summary}))
    plot(all_curves, out / "curves.png")
    print(f"curves: {out / 'curves.png'}")
    print(json.dumps(summary))
    return 0
