"""Fig. 4 against obstacle cover: the MSD crossover, exponents, drift and diffusivity of the
policy and the paper's rule on periodic lattices of discs from empty to half covered, so that
a sparse and a dense lattice can be told apart."""

from __future__ import annotations

from typing import Any

import numpy as np

from colloidnav.common.baselines.policies import RulePolicy
from colloidnav.common.sim.maps import ObstacleMap
from colloidnav.common.sim.shapes import ellipse
from colloidnav.services.report.context import Context, new_figure, write_csv
from colloidnav.services.report.msd import directed_runs, measure
from colloidnav.services.report.msd_stats import LEVEL

UNIT = 20
"""a: the lattice's unit cell, one disc per cell, as on PeriodicSparse."""
RADII = (0.0, 3.3, 5.0, 6.5, 8.0)
"""a: disc radii; 3.3 is PeriodicSparse's, 8.0 leaves 4 a channels between discs."""


def disc_lattice(radius: float, tiles: int = 4) -> ObstacleMap:
    """A periodic square lattice of discs of `radius` a, one per UNIT x UNIT a cell."""
    n = UNIT * tiles
    grid = np.zeros((n, n), dtype=bool)
    if radius > 0:
        for i in range(tiles):
            for j in range(tiles):
                grid |= np.asarray(ellipse((n, n), (i + 0.5) * UNIT, (j + 0.5) * UNIT,
                                           radius, radius), dtype=bool)
    return ObstacleMap(grid, periodic=True, name=f"DiscLattice{radius:g}")


def build(ctx: Context) -> dict[str, Any]:
    dt = ctx.params.control_interval
    steps = max(2, round(ctx.sizes.msd_time / dt))
    long_window = (ctx.sizes.msd_time / 5, ctx.sizes.msd_time / 2)
    n = max(2, ctx.sizes.msd_particles // 2)
    out: dict[str, Any] = {"radii_a": list(RADII), "unit_a": UNIT, "particles": n,
                           "time_tau": ctx.sizes.msd_time, "policy": [], "rule": []}
    rows = []
    for radius in RADII:
        m = disc_lattice(radius)
        cover = float(m.grid.mean())
        for who, policy in (("policy", ctx.policy), ("rule", RulePolicy())):
            ctx.progress(f"fig4 cover: r = {radius:g} a, cover {cover:.0%} ({who})")
            xy = directed_runs(policy, m, n, steps, ctx.params,
                               ctx.rng(f"msd_cover/{radius:g}/{who}"))
            entry = measure(xy, dt, long_window, ctx.params.vmax)
            entry.pop("curve")
            entry["cover"] = cover
            out[who].append(entry)
            rows.append((radius, cover, who, entry["short"], entry["long"],
                         entry["crossover_tau"], entry["equal_terms_tau"], entry["v_d"],
                         entry["D_eff"]))
    write_csv(ctx.path("fig4_cover.csv"), ("radius_a", "cover", "who", "short", "long",
                                           "crossover_tau", "equal_terms_tau", "v_d", "D_eff"),
              rows)
    fig, (ax, ax2) = new_figure(1, 2, figsize=(11, 4.4))
    for who, style, colour, label in (("policy", "o-", "tab:blue", ctx.label),
                                      ("rule", "s--", "tab:orange", "rule (Eq. 3)")):
        covers = [e["cover"] for e in out[who]]
        ax.plot(covers, [e["crossover_tau"] for e in out[who]], style, color=colour,
                label=f"{label}: local exponent reaches {LEVEL:g}")
        ax.plot(covers, [e["equal_terms_tau"] for e in out[who]], style, color=colour,
                mfc="none", lw=0.8, label=f"{label}: 4 D_eff / v_d^2")
        ax2.plot(covers, [e["short"] for e in out[who]], style, color=colour,
                 label=f"{label}: short")
    ax.axhline(10, color="0.6", ls=":", lw=1)
    ax.axhline(100, color="0.6", ls=":", lw=1)
    ax.set_yscale("log")
    ax.set_xlabel("obstacle cover")
    ax.set_ylabel("crossover (tau)")
    ax.set_title("(a) crossover against cover (paper: ~10 sparse, ~100 dense)", fontsize=10)
    ax.legend(fontsize=7)
    ax2.axhline(1.7, color="0.6", ls=":", lw=1)
    ax2.set_xlabel("obstacle cover")
    ax2.set_ylabel("short-time exponent")
    ax2.set_title("(b) short-time MSD exponent against cover (paper: 1.7)", fontsize=10)
    ax2.legend(fontsize=7)
    for a in (ax, ax2):
        a.grid(alpha=0.3, which="both")
    ctx.save(fig, "fig4_cover.png")
    return out
