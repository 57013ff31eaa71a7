"""Fig. 4: MSD of directed transport (a goal at infinity along 45 degrees) in free space and
on the sparse and dense periodic maps, for the policy and the paper's rule (Eq. 3): fitted
exponents, the crossover to t^2 and the drift and diffusivity that set it."""

from __future__ import annotations

from typing import Any

import numpy as np

from colloidnav.common.baselines.policies import Policy, RulePolicy, observe
from colloidnav.common.params import PhysicsParams
from colloidnav.common.sim.mapgen import get_map
from colloidnav.common.sim.rollout import advance
from colloidnav.services.report.context import (
    Context,
    finite_or_none,
    new_figure,
    write_csv,
)
from colloidnav.services.report.msd_stats import (
    LEVEL,
    crossover,
    drift_diffusion,
    exponent,
    fit_intersection,
    local_exponent,
    msd_curve,
)

MAPS = ("FreeSpace", "PeriodicSparse", "PeriodicDense")
DIRECTION = np.array([1.0, 1.0]) / np.sqrt(2.0)
FAR = 1000.0
"""The moving goal sits this far (a) ahead along 45 degrees: the proxy goal of a policy
that sees only W = 30 a is then always the 45-degree point on its circle."""
SHORT_WINDOW = (0.5, 5.0)
"""tau: the short-time fit of MSD ~ t^alpha."""
SHORT_WINDOWS = ((0.1, 0.5), (0.5, 5.0), (1.0, 10.0))
"""tau: the short-time windows the sensitivity table tries (the paper names none)."""
LEVELS = (1.8, 1.9, 1.95)
"""local-exponent levels the sensitivity table tries for the crossover."""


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


def measure(xy: np.ndarray, dt: float, long_window: tuple[float, float],
            vmax: float) -> dict[str, Any]:
    """Fig. 4's numbers for one trajectory set, with the sensitivity to windows and levels."""
    t, msd = msd_curve(xy, dt)
    v, diff, t_eq = drift_diffusion(xy, dt)
    drift = float(np.mean((xy[-1] - xy[0]) @ DIRECTION) / ((xy.shape[0] - 1) * dt)) / vmax
    return {
        "short": finite_or_none(exponent(t, msd, SHORT_WINDOW)),
        "long": finite_or_none(exponent(t, msd, long_window)),
        "crossover_tau": finite_or_none(crossover(t, msd)),
        "fit_intersection_tau": finite_or_none(fit_intersection(t, msd, SHORT_WINDOW,
                                                                long_window)),
        "drift_speed_vmax": drift, "v_d": v, "D_eff": diff,
        "equal_terms_tau": finite_or_none(t_eq),
        "level_crossover_model_tau": finite_or_none(t_eq * (LEVEL - 1) / (2 - LEVEL)),
        "short_by_window": {f"{a:g}-{b:g}": finite_or_none(exponent(t, msd, (a, b)))
                            for a, b in SHORT_WINDOWS},
        "crossover_by_level": {f"{lv:g}": finite_or_none(crossover(t, msd, lv))
                               for lv in LEVELS},
        "intersection_by_short_window": {
            f"{a:g}-{b:g}": finite_or_none(fit_intersection(t, msd, (a, b), long_window))
            for a, b in SHORT_WINDOWS},
        "curve": (t, msd),
    }


def build(ctx: Context) -> dict[str, Any]:
    dt = ctx.params.control_interval
    steps = max(2, round(ctx.sizes.msd_time / dt))
    long_window = (ctx.sizes.msd_time / 5, ctx.sizes.msd_time / 2)
    fig, (ax, ax_loc, ax_traj) = new_figure(1, 3, figsize=(18, 5.4))
    summary: dict[str, Any] = {"windows_tau": {"short": list(SHORT_WINDOW),
                                               "long": list(long_window)},
                               "level": LEVEL, "rule": {}}
    rows = []
    data: dict[str, np.ndarray] = {}
    curves: list[tuple[np.ndarray, np.ndarray]] = []
    colours = dict(zip(MAPS, ("tab:blue", "tab:orange", "tab:green"), strict=True))
    for who, policy in (("policy", ctx.policy), ("rule", RulePolicy())):
        for name in MAPS:
            m = get_map(name)
            ctx.progress(f"fig4: {name} ({who}): {ctx.sizes.msd_particles} particles x "
                         f"{steps} steps")
            tag = f"msd/{name}" if who == "policy" else f"msd/{name}/rule"
            xy = directed_runs(policy, m, ctx.sizes.msd_particles, steps, ctx.params,
                               ctx.rng(tag), ctx.progress)
            entry = measure(xy, dt, long_window, ctx.params.vmax)
            t, msd = entry.pop("curve")
            curves.append((t, msd))
            (summary if who == "policy" else summary["rule"])[name] = entry
            rows += [(name, who, a, b) for a, b in zip(t, msd, strict=True)]
            label = ctx.label if who == "policy" else "rule"
            short, long = entry["short"] or float("nan"), entry["long"] or float("nan")
            ax.loglog(t, msd, "o-" if who == "policy" else "--", ms=2.5, color=colours[name],
                      lw=1.2 if who == "policy" else 1,
                      label=f"{name}, {label}: t^{short:.2f} short, t^{long:.2f} long, "
                      f"crossover {entry['crossover_tau'] or float('nan'):.0f} tau")
            mid, slope = local_exponent(t, msd)
            ax_loc.semilogx(mid, slope, "-" if who == "policy" else "--", color=colours[name],
                            lw=1.2 if who == "policy" else 1, label=f"{name}, {label}")
            if entry["crossover_tau"]:
                ax_loc.plot(entry["crossover_tau"], LEVEL, "o" if who == "policy" else "s",
                            color=colours[name], mfc="none")
            if who != "policy":
                continue
            data[f"{name}_xy"] = xy[:, :10].astype(np.float32)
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
    ax.set_title(f"(a) MSD of directed transport along 45 degrees ({ctx.label}: symbols; "
                 "rule of Eq. 3: dashed)", fontsize=9)
    ax.legend(fontsize=6.5)
    ax.grid(alpha=0.3, which="both")
    for level, style in ((LEVEL, "-"), (1.7, ":")):
        ax_loc.axhline(level, color="0.5", ls=style, lw=0.8)
    ax_loc.set_xlabel("t (tau)")
    ax_loc.set_ylabel("local exponent d log MSD / d log t")
    ax_loc.set_title(f"(a') local exponent; open marks: crossover (stays >= {LEVEL:g} after)",
                     fontsize=9)
    ax_loc.legend(fontsize=6.5)
    ax_loc.grid(alpha=0.3, which="both")
    ax_traj.set_aspect("equal")
    ax_traj.set_xlabel("x - x0 (a)")
    ax_traj.set_ylabel("y - y0 (a)")
    shown = min(10, ctx.sizes.msd_particles)
    ax_traj.set_title(f"(b) {shown} trajectories of {ctx.sizes.msd_time:g} tau, PeriodicDense "
                      "(obstacles not shown)", fontsize=10)
    ax_traj.legend(fontsize=8)
    ctx.save(fig, "fig4_msd.png")
    write_csv(ctx.path("fig4_msd.csv"), ("map", "who", "t_tau", "msd_a2"), rows)
    np.savez_compressed(ctx.path("fig4_trajectories.npz"), allow_pickle=False, **data)
    return summary
