"""`colloidnav plot RUN`: a run's learning curves against env steps, as PNG.

Writes two figures into RUN/plots (or --out):
- success.png: the greedy success rate of each evaluation map (eval.jsonl), each evaluation
  placed at the env steps progress.csv had reached at its time;
- training.png: env steps/s, updates/s, loss, mean Q, epsilon and replay size
  (progress.csv).
Works on a running run as well as a finished one.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from colloidnav.common.cliutil import UsageError
from colloidnav.common.runfolder import SUCCESS_PREFIX, read_eval_log, read_progress

TRAINING_PANELS = (
    ("env_steps_per_s", "env steps / s", "simulation rate"),
    ("updates_per_s", "updates / s", "gradient updates rate"),
    ("loss", "loss", "loss of the latest update"),
    ("mean_q", "mean Q(s, a)", "mean Q of the latest batch"),
    ("epsilon", "epsilon", "mean exploration epsilon of the actors"),
    ("replay_size", "transitions", "replay size"),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", help="run folder")
    parser.add_argument("--out", default=None, help="folder for the PNGs (default: RUN/plots)")


def _column(rows: list[dict], key: str) -> np.ndarray:
    return np.array([np.nan if r.get(key) is None else r[key] for r in rows], dtype=float)


def success_curves(run_dir: Path, rows: list[dict]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """map -> (env steps, success rate). From eval.jsonl when there is one, each evaluation
    at progress.csv's env steps for its time (else the steps it recorded); from progress.csv's
    success columns when there is no eval.jsonl."""
    records = read_eval_log(run_dir / "eval.jsonl")
    curves: dict[str, tuple[list[float], list[float]]] = {}
    if records:
        t = _column(rows, "time_s")
        steps = _column(rows, "env_steps")
        ok = np.isfinite(t) & np.isfinite(steps)
        for rec in records:
            when = rec.get("time_s")
            if ok.sum() >= 2 and when is not None:
                x = float(np.interp(float(when), t[ok], steps[ok]))
            elif isinstance(rec.get("env_steps"), int | float) and rec["env_steps"] >= 0:
                x = float(rec["env_steps"])
            else:
                continue
            for name, res in rec["results"].items():
                rate = res.get("success_rate") if isinstance(res, dict) else None
                if rate is not None:
                    xs, ys = curves.setdefault(name, ([], []))
                    xs.append(x)
                    ys.append(float(rate))
    else:
        names = [k for k in (rows[0] if rows else {}) if k.startswith(SUCCESS_PREFIX)]
        for key in names:
            xs, ys = [], []
            for r in rows:
                if r.get(key) is not None and r.get("env_steps") is not None:
                    xs.append(r["env_steps"])
                    ys.append(r[key])
            if xs:
                curves[key[len(SUCCESS_PREFIX):]] = (xs, ys)
    return {k: (np.asarray(x), np.asarray(y)) for k, (x, y) in curves.items()}


def plot_run(run_dir: Path, out: Path | None = None) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise UsageError(f"no run folder {run_dir}")
    rows = read_progress(run_dir / "progress.csv")
    curves = success_curves(run_dir, rows)
    if not rows and not curves:
        raise UsageError(f"{run_dir} has no progress.csv or eval.jsonl to plot yet")
    out = Path(out) if out is not None else run_dir / "plots"
    out.mkdir(parents=True, exist_ok=True)
    written = []

    fig, ax = plt.subplots(figsize=(7, 4.5), constrained_layout=True)
    for name, (x, y) in curves.items():
        ax.plot(x, y, "o-", ms=3, label=name)
    ax.set_xlabel("env steps")
    ax.set_ylabel("greedy success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    if curves:
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no evaluation yet", ha="center", transform=ax.transAxes)
    ax.set_title(f"{run_dir.name}: success per evaluation map")
    written.append(out / "success.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    if rows:
        x = _column(rows, "env_steps")
        fig, axes = plt.subplots(2, 3, figsize=(14, 7.5), constrained_layout=True)
        for ax, (key, ylabel, title) in zip(axes.ravel(), TRAINING_PANELS, strict=True):
            y = _column(rows, key)
            if np.isfinite(y).any():
                ax.plot(x, y, lw=1)
            ax.set_xlabel("env steps")
            ax.set_ylabel(ylabel)
            ax.set_title(title, fontsize=10)
            ax.grid(alpha=0.3)
        fig.suptitle(f"{run_dir.name}: {len(rows)} progress rows", fontsize=11)
        written.append(out / "training.png")
        fig.savefig(written[-1], dpi=110)
        plt.close(fig)
    return written


def run(args: argparse.Namespace) -> int:
    for path in plot_run(Path(args.run), None if args.out is None else Path(args.out)):
        print(path)
    return 0
