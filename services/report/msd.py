"""Fig. 4: MSD of directed transport (a goal at infinity along 45 degrees) in free space and
on the sparse and dense periodic maps, with fitted exponents; ten long trajectories."""

from __future__ import annotations

from typing import Any

import numpy as np

from colloidnav.common.baselines.policies import Policy, observe
from colloidnav.common.params import PhysicsParams
from colloidnav.common.sim.mapgen import get_map
from colloidnav.common.sim.rollout import advance
from colloidnav.services.report.context import (
    Context,
    finite_or_none,
    new_figure,
    save_figure,
    write_csv,
)

MAPS = ("FreeSpace", "PeriodicSparse", "PeriodicDense")
DIRECTION = np.array([1.0, 1.0]) / np.sqrt(2.0)
FAR = 1000.0
"""The moving goal sits this far (a) ahead along 45 degrees: the proxy goal of a policy
that sees only W = 30 a is then always the 45-degree point on its circle."""
SHORT_WINDOW = (0.5, 5.0)
"""tau: the short-time fit of MSD ~ t^alpha."""


def directed_runs(policy: Policy, obstacle_map: Any, n: int, steps: int, params: PhysicsParams,
                  rng: np.random.Generator, progress: Any = None) -> np.ndarray:
    """Unwrapped positions (steps + 1, n, 2) of n particles chasing a goal at infinity."""
    if obstacle_map.unbounded:
        xy = rng.uniform(0, 100, (n, 2))
    else:
        xy = obstacle_map.sample_free(rng, n, margin=1.5)
    pose = np.column_stack([xy, rng.uniform(0, 2 * np.pi, n)])
    out = np.empty((steps + 1, n, 2))
    out[0] = xy
    report = max(1, steps // 10)
    for t in range(steps):
        goal = pose[:, :2] + FAR * DIRECTION
        actions = np.asarray(policy(observe(policy, obstacle_map, pose, goal), pose, goal))
        pose, _ = advance(obstacle_map, pose, actions, params, rng)
        out[t + 1] = pose[:, :2]
        if progress is not None and (t + 1) % report == 0:
            progress(f"fig4: {getattr(obstacle_map, 'name', '')}: step {t + 1}/{steps}")
    return out


def msd_curve(xy: np.ndarray, dt: float, points: int = 40) -> tuple[np.ndarray, np.ndarray]:
    """Time- and ensemble-averaged MSD at log-spaced lags up to half the run: (t, MSD)."""
    steps = xy.shape[0] - 1
    lags = np.unique(np.geomspace(1, max(1, steps // 2), points).astype(int))
    msd = np.array([np.mean(np.sum((xy[k:] - xy[:-k]) ** 2, axis=-1)) for k in lags])
    return lags * dt, msd


def exponent(t: np.ndarray, msd: np.ndarray, window: tuple[float, float]) -> float:
    """Slope of log MSD against log t over the lags in `window` (nan if fewer than two)."""
    sel = (t >= window[0]) & (t <= window[1]) & (msd > 0)
    if sel.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(t[sel]), np.log(msd[sel]), 1)[0])


def crossover(t: np.ndarray, msd: np.ndarray, level: float = 1.9) -> float:
    """The first lag after which the local exponent stays >= level (nan if never)."""
    local = np.gradient(np.log(msd), np.log(t))
    below = np.flatnonzero(local < level)
    if below.size == 0:
        return float(t[0])
    if below[-1] + 1 >= t.size:
        return float("nan")
    return float(t[below[-1] + 1])


def build(ctx: Context) -> dict[str, Any]:
    dt = ctx.params.control_interval
    steps = max(2, round(ctx.sizes.msd_time / dt))
    long_window = (ctx.sizes.msd_time / 5, ctx.sizes.msd_time / 2)
    fig, (ax, ax_traj) = new_figure(1, 2, figsize=(12, 5.2))
    summary: dict[str, Any] = {"windows_tau": {"short": list(SHORT_WINDOW),
                                               "long": list(long_window)}}
    rows = []
    data: dict[str, np.ndarray] = {}
    curves: list[tuple[np.ndarray, np.ndarray]] = []
    for name in MAPS:
        m = get_map(name)
        ctx.progress(f"fig4: {name}: {ctx.sizes.msd_particles} particles x {steps} steps")
        xy = directed_runs(ctx.policy, m, ctx.sizes.msd_particles, steps, ctx.params,
                           ctx.rng(f"msd/{name}"), ctx.progress)
        t, msd = msd_curve(xy, dt)
        curves.append((t, msd))
        short, long = exponent(t, msd, SHORT_WINDOW), exponent(t, msd, long_window)
        drift = float(np.mean((xy[-1] - xy[0]) @ DIRECTION) / (steps * dt))
        summary[name] = {"short": finite_or_none(short), "long": finite_or_none(long),
                         "crossover_tau": finite_or_none(crossover(t, msd)),
                         "drift_speed_vmax": drift / ctx.params.vmax}
        rows += [(name, a, b) for a, b in zip(t, msd, strict=True)]
        data[f"{name}_xy"] = xy[:, :10].astype(np.float32)
        ax.loglog(t, msd, "o-", ms=3, label=f"{name}: t^{short:.2f} short, t^{long:.2f} long")
        if name == "PeriodicDense":
            for i in range(min(10, xy.shape[1])):
                ax_traj.plot(*(xy[:, i] - xy[0, i]).T, lw=0.7)
            reach = float(np.max(np.abs(xy[-1] - xy[0]))) if xy.size else 1.0
            ax_traj.plot([0, reach], [0, reach], "k--", lw=1, label="45-degree ray")
    # guides through the lowest curve's value at the start of the short window, shifted down
    t_ref = np.array([SHORT_WINDOW[0], ctx.sizes.msd_time / 2])
    anchor = 0.3 * min(float(np.interp(t_ref[0], t, c)) for t, c in curves)
    ax.loglog(t_ref, anchor * (t_ref / t_ref[0]) ** 2, color="0.5", ls=":", label="t^2")
    ax.loglog(t_ref, anchor * (t_ref / t_ref[0]) ** 1.7, color="0.5", ls="-.", label="t^1.7")
    ax.set_xlabel("t (tau)")
    ax.set_ylabel("MSD (a^2)")
    ax.set_title(f"(a) MSD of directed transport along 45 degrees ({ctx.label})", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    ax_traj.set_aspect("equal")
    ax_traj.set_xlabel("x - x0 (a)")
    ax_traj.set_ylabel("y - y0 (a)")
    shown = min(10, ctx.sizes.msd_particles)
    ax_traj.set_title(f"(b) {shown} trajectories of {ctx.sizes.msd_time:g} tau, PeriodicDense "
                      "(obstacles not shown)", fontsize=10)
    ax_traj.legend(fontsize=8)
    save_figure(fig, ctx.path("fig4_msd.png"))
    write_csv(ctx.path("fig4_msd.csv"), ("map", "t_tau", "msd_a2"), rows)
    np.savez_compressed(ctx.path("fig4_trajectories.npz"), allow_pickle=False, **data)
    return summary
