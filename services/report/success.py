"""Greedy success on fixed-seed tasks at start-goal distance 20-40 a, per map, beside the
reference policies (the rule of Eq. 3 and the geodesic teacher) and an optional baseline agent
on the same tasks."""

from __future__ import annotations

from typing import Any

import numpy as np

from colloidnav.common.baselines.policies import censored_mean_time, run_episodes
from colloidnav.common.sim.mapgen import get_map
from colloidnav.services.report.context import (
    Context,
    draw_map,
    finite_or_none,
    new_figure,
    write_csv,
)
from colloidnav.services.report.references import REFERENCE_LABELS, REFERENCES, reference_policy

MAPS = ("FreeSpace", "Rectangles", "Reentrant", "Moon", "LargeTest")
SEEN_MAPS = ("TrainA", "TrainB")
"""Training maps, measured the same way: tells a generalisation gap from a learning one."""
FAILURE_MAPS = ("Rectangles", "Reentrant", "Moon", "TrainA")
"""Maps whose failed runs `fig_success_failures.png` draws (up to MAX_DRAWN each)."""
MAX_DRAWN = 25
DISTANCE = (20.0, 40.0)


def _score(out: dict[str, np.ndarray], cap: int, tc: float, seen: bool) -> dict[str, Any]:
    ok = out["success"]
    return {
        "success_rate": float(np.mean(ok)), "episodes": int(ok.size),
        "mean_arrival_time_tau": finite_or_none(np.nanmean(out["arrival_time"]))
        if ok.any() else None,
        "censored_mean_time_tau": censored_mean_time(out, cap, tc),
        "mean_path_length": float(np.mean(out["path_length"])),
        "seen_in_training": seen,
    }


def build(ctx: Context) -> dict[str, Any]:
    """The policy's success per map, and beside it, on the same tasks: the reference policies
    (`services.report.references`) and the `--baseline` agent when there is one."""
    from colloidnav.common.sim.tasks import sample_tasks

    summary: dict[str, Any] = {}
    others: dict[str, dict[str, Any]] = {who: {} for who in REFERENCES}
    if ctx.baseline is not None:
        others["baseline"] = {}
    failures: dict[str, Any] = {}
    cap, tc = ctx.sizes.success_max_steps, ctx.params.control_interval
    rows = []
    for name in MAPS + SEEN_MAPS:
        m = get_map(name)
        seen = name in SEEN_MAPS
        rng = ctx.rng(f"success/{name}")
        starts, goals = sample_tasks(m, ctx.sizes.success_episodes, rng, DISTANCE)
        out = run_episodes(ctx.policy, m, starts, goals, ctx.params, rng, max_steps=cap,
                           record=name in FAILURE_MAPS)
        ok = out["success"]
        if name in FAILURE_MAPS:
            failed = np.flatnonzero(~ok)[:MAX_DRAWN]
            failures[name] = (m, out["trajectories"][:, failed, :2], starts[failed],
                              goals[failed], int((~ok).sum()))
        summary[name] = _score(out, cap, tc, seen)
        rows.append((name, "policy", ctx.agent_label, *_csv_fields(summary[name])))
        line = [f"{ctx.label} {np.mean(ok):.1%}"]
        for who in others:
            if who == "baseline":
                assert ctx.baseline is not None  # "baseline" is among `others` only then
                policy = ctx.baseline
            else:
                policy = reference_policy(who, m)
            res = run_episodes(policy, m, starts, goals, ctx.params,
                               ctx.rng(f"success/{name}/{who}"), max_steps=cap)
            others[who][name] = _score(res, cap, tc, seen)
            label = ctx.baseline_label if who == "baseline" else REFERENCE_LABELS[who]
            rows.append((name, who, label, *_csv_fields(others[who][name])))
            line.append(f"{who} {np.mean(res['success']):.1%}")
        ctx.progress(f"success: {name}: {', '.join(line)} of {ok.size}")
    _failure_figure(ctx, failures, summary)
    write_csv(ctx.path("success.csv"),
              ("map", "who", "label", "success_rate", "episodes", "mean_arrival_time_tau",
               "mean_path_length", "seen_in_training"), rows)
    result: dict[str, Any] = {
        "max_steps": cap, "distance_range": list(DISTANCE), "label": ctx.agent_label,
        "maps": summary,
        "references": {who: {"label": REFERENCE_LABELS[who], "maps": others[who]}
                       for who in REFERENCES},
    }
    if "baseline" in others:
        result["baseline"] = {"label": ctx.baseline_label, "method": ctx.baseline_method,
                              "maps": others["baseline"]}
    return result


def _csv_fields(v: dict[str, Any]) -> tuple[Any, ...]:
    return (v["success_rate"], v["episodes"], v["mean_arrival_time_tau"], v["mean_path_length"],
            v["seen_in_training"])


def _failure_figure(ctx: Context, failures: dict[str, Any], summary: dict[str, Any]) -> None:
    """Where the failed runs went: each one's path over the whole cap, start dot, goal star."""
    import matplotlib.pyplot as plt

    fig, axes = new_figure(1, len(failures), figsize=(4.2 * len(failures), 4.6))
    for ax, (name, (m, xy, starts, goals, failed)) in zip(np.atleast_1d(axes),
                                                           failures.items(), strict=True):
        draw_map(ax, m)
        for i in range(xy.shape[1]):
            colour = plt.cm.tab20(i % 20)
            ax.plot(xy[:, i, 0], xy[:, i, 1], color=colour, lw=0.6)
            ax.plot(*starts[i, :2], "o", color=colour, ms=3)
            ax.plot(*goals[i], "*", color=colour, ms=9, mec="k", mew=0.4)
        ax.set_title(f"{name}: {failed} of {summary[name]['episodes']} failed" +
                     (f" ({xy.shape[1]} drawn)" if xy.shape[1] < failed else ""), fontsize=9)
        ax.set_xlim(0, m.width)
        ax.set_ylim(0, m.height)
    fig.suptitle(f"failed runs ({ctx.label}): start o, target *, "
                 f"the whole {ctx.sizes.success_max_steps}-step path")
    ctx.save(fig, "fig_success_failures.png")
