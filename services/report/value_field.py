"""Fig. 5b: the normalised gradient of the orientation-averaged value V_XY (Eq. 5: max Q
averaged over the 8 orientations i pi / 4) on the Rectangles test map, and the share of its
arrows that descend the geodesic distance to the target, by distance against the proxy
radius, beside the same field of the MDP that plans on the map (minus its arrival time)."""

from __future__ import annotations

from typing import Any

import numpy as np

from colloidnav.common.params import PROXY_RADIUS
from colloidnav.common.sim.mapgen import get_map
from colloidnav.services.report.context import Context, finite_or_none, new_figure
from colloidnav.services.report.field_stats import arrow_shares, filled, unit_gradient
from colloidnav.services.report.representation import features_and_values, geodesic_distance

ORIENTATIONS = np.arange(1, 9) * (np.pi / 4)  # Eq. (5): i pi / 4, i = 1..8
NEAR = 3.0
"""arrows closer than this (a, straight line) to the target are left out of the shares."""


def _mdp_field(ctx: Context, m: Any, goal: np.ndarray, pose: np.ndarray) -> np.ndarray | None:
    """-(expected arrival time, control steps) of the MDP planned on the whole map, at each
    pose (N,), or None with --skip-mdp."""
    if ctx.skip_mdp:
        return None
    from colloidnav.common.baselines.mdp import solve_map

    s = ctx.sizes
    ctx.progress("fig5b: planning the MDP on Rectangles")
    plan = solve_map(m, tuple(goal), ctx.params, bins=s.mdp_bins, seed=ctx.seed,
                     jump_samples=s.mdp_jump_samples, resim_samples=s.mdp_resim_samples)
    t = plan.value_at(pose).astype(float)
    return np.where(np.isfinite(t), -t, np.nan)


def _average(v: np.ndarray, free: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """Eq. 5: the mean over the orientations per free point; NaN on obstacles (and where
    any orientation is NaN)."""
    out = np.full(free.size, np.nan)
    out[free] = v.reshape(-1, len(ORIENTATIONS)).mean(axis=1)
    return out.reshape(shape)


def value_field(ctx: Context) -> dict[str, Any]:
    m = get_map("Rectangles")
    step = ctx.sizes.field_step
    goal = np.array([m.width - 10.5, m.height - 10.5])
    if m.blocked(goal):
        goal = m.sample_free(ctx.rng("field"), 1, margin=2.0)[0]
    xs = np.arange(step / 2, m.width, step)
    ys = np.arange(step / 2, m.height, step)
    gx, gy = np.meshgrid(xs, ys)
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    free = ~m.blocked(xy)
    n = len(ORIENTATIONS)
    pose = np.column_stack([np.repeat(xy[free], n, axis=0),
                            np.tile(ORIENTATIONS, int(free.sum()))])
    ctx.progress(f"fig5b: V over {int(free.sum())} positions x {n} orientations")
    _, v = features_and_values(ctx.q_policy, m, pose, np.tile(goal, (len(pose), 1)),
                               hidden=False)
    vxy = _average(v, free, gx.shape)
    geo_cells = geodesic_distance(m.grid, (int(goal[1]), int(goal[0])))
    geo = geo_cells[gy.astype(int), gx.astype(int)]
    geo = np.where(np.isfinite(geo), geo, np.nan)
    arrows = np.isfinite(vxy) & (np.hypot(gx - goal[0], gy - goal[1]) > NEAR)
    agent = arrow_shares(vxy, geo, step, arrows, PROXY_RADIUS)
    mdp_v = _mdp_field(ctx, m, goal, pose)
    mdp = None
    if mdp_v is not None:
        mdp_xy = _average(mdp_v, free, gx.shape)
        mdp = arrow_shares(mdp_xy, geo, step, arrows & np.isfinite(mdp_xy), PROXY_RADIUS)
    u, w = unit_gradient(vxy, step)
    share = agent["share"] if agent["share"] is not None else float("nan")
    fig, ax = new_figure(figsize=(7, 6.4))
    # V under the obstacles is the nearest free value (drawn over): no gaps at their edges
    im = ax.imshow(filled(vxy), origin="lower", extent=(0, m.width, 0, m.height),
                   cmap="viridis", alpha=0.55, interpolation="nearest")
    ax.imshow(np.ma.masked_where(~m.grid, m.grid), origin="lower", cmap="Greys", vmin=0,
              vmax=1.6, extent=(0, m.width, 0, m.height), interpolation="nearest")
    ax.set_aspect("equal")
    ax.set_xlabel("x (a)")
    ax.set_ylabel("y (a)")
    fig.colorbar(im, ax=ax, label="V_XY (orientation average of max Q)")
    ax.quiver(gx, gy, u, w, angles="xy", scale_units="xy", scale=1 / (0.8 * step), width=0.003)
    ax.plot(*goal, "*", color="red", ms=16, mec="k", mew=0.5)
    ax.set_xlim(0, m.width)
    ax.set_ylim(0, m.height)
    ax.set_title(f"Fig. 5b: normalised gradient of V_XY (Eq. 5), Rectangles\n{share:.0%} "
                 "of the arrows descend the geodesic distance to the target", fontsize=9)
    ctx.save(fig, "fig5_value_field.png")
    arrays: dict[str, np.ndarray] = {"x": gx, "y": gy, "v_xy": vxy, "u": u, "w": w,
                                     "geodesic": geo, "target": goal}
    if mdp_v is not None:
        arrays["mdp_v_xy"] = mdp_xy
    np.savez_compressed(ctx.path("fig5_value_field.npz"), **arrays)  # type: ignore[arg-type]
    return {"map": "Rectangles", "target": goal.tolist(), "step": step,
            "orientations": n, "proxy_radius_a": PROXY_RADIUS,
            "geodesic_agreement": finite_or_none(agent["share"]), "agent": agent,
            "mdp": mdp if mdp is not None else {"skipped": "--skip-mdp"}}
