"""Fig. 2e-h: displacements along and across the start-goal line at t = tau, 2 tau, 5 tau,
many runs from one start with random initial orientations, for the policy and the paper's
rule (Eq. 3); the far mode at t = tau and how it moves with the histogram's bins."""

from __future__ import annotations

from typing import Any

import numpy as np

from colloidnav.common.baselines.policies import AlwaysOnPolicy, Policy, RulePolicy, run_episodes
from colloidnav.common.params import PhysicsParams
from colloidnav.common.sim.mapgen import get_map
from colloidnav.services.report.context import (
    Context,
    finite_or_none,
    new_figure,
    write_csv,
)
from colloidnav.services.report.tasks import pick_task

MAPS = ("FreeSpace", "Rectangles")
TIMES_TAU = (1.0, 2.0, 5.0)
FAR_FROM = 0.25
"""The far mode is the histogram's peak beyond this many vmax tau (the near mode sits at 0)."""
WIDTH = 0.05
"""vmax tau: the far mode's bin width."""
WIDTHS = (0.025, 0.05, 0.1)
FAR_FROMS = (0.15, 0.25, 0.35)
"""bin widths and lower cuts (vmax tau) the sensitivity table tries (the paper names none)."""


def displacement_samples(
    policy: Policy,
    obstacle_map: Any,
    start: np.ndarray,
    goal: np.ndarray,
    thetas: np.ndarray,
    times_tau: tuple[float, ...],
    params: PhysicsParams,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Parallel and perpendicular displacement (len(times), N) in a, relative to the unit
    vector from start to goal, of N runs that start at `start` with the given orientations."""
    steps = [round(t / params.control_interval) for t in times_tau]
    n = len(thetas)
    starts = np.column_stack([np.tile(start, (n, 1)), thetas])
    out = run_episodes(policy, obstacle_map, starts, np.tile(goal, (n, 1)), params, rng,
                       max_steps=max(steps), record=True)
    d = out["trajectories"][steps, :, :2] - start
    u = (goal - start) / np.linalg.norm(goal - start)
    parallel = d @ u
    perpendicular = d @ np.array([-u[1], u[0]])
    return parallel, perpendicular


def far_mode(parallel: np.ndarray, unit: float, width: float = WIDTH,
             far_from: float = FAR_FROM) -> float:
    """Centre (in `unit`) of the most populated bin of `width` beyond `far_from` units, over
    every run (those still waiting at the start included); nan if none is beyond."""
    x = parallel / unit
    x = x[x > far_from]
    if x.size == 0:
        return float("nan")
    edges = np.arange(far_from, x.max() + width, width)
    counts, edges = np.histogram(x, bins=edges)
    i = int(np.argmax(counts))
    return float(0.5 * (edges[i] + edges[i + 1]))


def build(ctx: Context) -> dict[str, Any]:
    unit = ctx.vmax_tau
    fig, axes = new_figure(2, len(MAPS), figsize=(5.2 * len(MAPS), 7.0))
    summary: dict[str, Any] = {}
    rows = []
    for j, name in enumerate(MAPS):
        m = get_map(name)
        rng = ctx.rng(f"displacements/{name}")
        start, goal, _, _ = pick_task(m, rng, (45.0, 60.0), detour=False)
        thetas = rng.uniform(0, 2 * np.pi, ctx.sizes.displacement_runs)
        par, perp = displacement_samples(ctx.policy, m, start, goal, thetas, TIMES_TAU,
                                         ctx.params, rng)
        mode = far_mode(par[0], unit)
        summary[name] = {"far_mode_vmax_tau": finite_or_none(mode), "runs": len(thetas),
                         "start": start.tolist(), "target": goal.tolist(),
                         "distance": float(np.linalg.norm(goal - start)),
                         **mode_table(par[0], unit, (par > 0.5 * unit).mean(axis=1))}
        u = (goal - start) / np.linalg.norm(goal - start)
        for who, policy, angles in (
                ("rule", RulePolicy(), thetas),
                ("always_on_aligned", AlwaysOnPolicy(), np.full(thetas.size,
                                                                np.arctan2(u[1], u[0])))):
            ref, _ = displacement_samples(policy, m, start, goal, angles, TIMES_TAU, ctx.params,
                                          ctx.rng(f"displacements/{name}/{who}"))
            summary[name][who] = {"far_mode_vmax_tau": finite_or_none(far_mode(ref[0], unit)),
                                  "mean_vmax_tau": float(np.mean(ref[0]) / unit),
                                  **mode_table(ref[0], unit, (ref > 0.5 * unit).mean(axis=1))}
            if who == "rule":
                rule_par = ref
        for k, t in enumerate(TIMES_TAU):
            for a, b in zip(par[k], perp[k], strict=True):
                rows.append((name, t, a, b))
        for row, (values, what) in enumerate(((par, "parallel"), (perp, "perpendicular"))):
            ax = axes[row, j]
            lo, hi = float(values.min() / unit), float(values.max() / unit)
            bins = np.linspace(min(lo, -0.1), max(hi, 0.1), 50)
            for k, t in enumerate(TIMES_TAU):
                ax.hist(values[k] / unit, bins=bins, density=True, histtype="step", lw=1.4,
                        label=f"t = {t:g} tau")
            if row == 0:
                ax.hist(rule_par[0] / unit, bins=bins, density=True, histtype="step", lw=1,
                        ls="--", color="k", label="t = tau, rule (Eq. 3)")
            panel = "efgh"[2 * row + j]
            ax.set_title(f"({panel}) {name}, {what}", fontsize=10)
            ax.set_xlabel(f"{what} displacement (vmax tau = {unit:g} a)")
            ax.set_ylabel("probability density")
            if row == 0 and np.isfinite(mode):
                ax.axvline(mode, color="k", ls=":", lw=1)
                ax.text(mode, ax.get_ylim()[1] * 0.9, f" far mode {mode:.2f}", fontsize=8)
            ax.legend(fontsize=8)
    fig.suptitle(f"Fig. 2e-h: displacements w.r.t. the start-target line ({ctx.label}, "
                 f"{ctx.sizes.displacement_runs} runs per map)", fontsize=11)
    ctx.save(fig, "fig2_displacements.png")
    write_csv(ctx.path("fig2_displacements.csv"),
              ("map", "t_tau", "parallel_a", "perpendicular_a"), rows)
    return summary


def mode_table(parallel: np.ndarray, unit: float, beyond_half: np.ndarray) -> dict[str, Any]:
    """The far mode at each bin width and lower cut, and the share of runs beyond 0.5 vmax
    tau at each of TIMES_TAU; the far population's median, its share of the runs, and the
    tallest bin over the median bin beyond FAR_FROM (near 1: a flat shelf, no mode)."""
    x = parallel / unit
    far = x[x > FAR_FROM]
    median = peak = None
    if far.size:
        counts, _ = np.histogram(far, bins=np.arange(FAR_FROM, far.max() + WIDTH, WIDTH))
        median = float(np.median(far))
        peak = float(counts.max() / np.median(counts[counts > 0]))
    return {"far_median_vmax_tau": median, "far_share": float(far.size / max(1, x.size)),
            "peak_to_shelf": peak,
            "far_mode_by_width": {f"{w:g}": finite_or_none(far_mode(parallel, unit, w))
                                  for w in WIDTHS},
            "far_mode_by_cut": {f"{c:g}": finite_or_none(far_mode(parallel, unit, far_from=c))
                                for c in FAR_FROMS},
            "share_beyond_half": [float(x) for x in beyond_half]}
