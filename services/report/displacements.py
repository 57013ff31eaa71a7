"""Fig. 2e-h: displacements along and across the start-goal line at t = tau, 2 tau, 5 tau,
many runs from one start with random initial orientations; the far mode at t = tau."""

from __future__ import annotations

from typing import Any

import numpy as np

from colloidnav.common.baselines.policies import Policy, run_episodes
from colloidnav.common.params import PhysicsParams
from colloidnav.common.sim.mapgen import get_map
from colloidnav.services.report.context import (
    Context,
    finite_or_none,
    new_figure,
    save_figure,
    write_csv,
)
from colloidnav.services.report.tasks import pick_task

MAPS = ("FreeSpace", "Rectangles")
TIMES_TAU = (1.0, 2.0, 5.0)
FAR_FROM = 0.25
"""The far mode is the histogram's peak beyond this many vmax tau (the near mode sits at 0)."""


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


def far_mode(parallel: np.ndarray, unit: float, width: float = 0.05) -> float:
    """Centre (in `unit`) of the most populated bin beyond FAR_FROM units; nan if empty."""
    x = parallel / unit
    x = x[x > FAR_FROM]
    if x.size == 0:
        return float("nan")
    edges = np.arange(FAR_FROM, x.max() + width, width)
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
                         "distance": float(np.linalg.norm(goal - start))}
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
    save_figure(fig, ctx.path("fig2_displacements.png"))
    write_csv(ctx.path("fig2_displacements.csv"),
              ("map", "t_tau", "parallel_a", "perpendicular_a"), rows)
    return summary
