"""The free-space rule read off the policy: on a grid of body-frame goal offsets, where
does its action switch; fit (d_c, alpha_c) of Eq. (3) to maximise agreement with it, and the
same fit to the paper's rule (a check of the fit) and to the geodesic teacher's cone."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from colloidnav.common.baselines.policies import Policy, RulePolicy, observe
from colloidnav.common.params import SENSOR_WIDTH, TARGET_RADIUS
from colloidnav.common.sim.mapgen import get_map
from colloidnav.services.report.context import (
    OFF_COLOUR,
    ON_COLOUR,
    Context,
    finite_or_none,
    new_figure,
)

PAPER_D_C_VMAX_TAU = 0.4
PAPER_ALPHA_C_DEG = 30.0


def body_frame_actions(policy: Policy, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Offsets (N, 2) (forward, left) in a, inside the sensor circle and outside the goal
    radius, and the policy's action (N,) for a particle at the origin heading +x in free
    space with its goal at each offset."""
    r = float(SENSOR_WIDTH)
    g = np.arange(-r, r + step / 2, step)
    f, lat = np.meshgrid(g, g)
    offsets = np.column_stack([f.ravel(), lat.ravel()])
    d = np.hypot(*offsets.T)
    offsets = offsets[(d <= r) & (d >= TARGET_RADIUS)]
    pose = np.zeros((len(offsets), 3))
    actions = np.asarray(policy(observe(policy, get_map("FreeSpace"), pose, offsets), pose,
                                offsets))
    return offsets, actions.astype(np.int64)


def rule_actions(offsets: np.ndarray, d_c: float, alpha_c: float) -> np.ndarray:
    """Eq. (3) on body-frame offsets: ON if d_n >= d_c or |alpha_n| <= alpha_c."""
    alpha = np.abs(np.arctan2(offsets[:, 1], offsets[:, 0]))
    return ((offsets[:, 0] >= d_c) | (alpha <= alpha_c)).astype(np.int64)


def fit_rule(offsets: np.ndarray, actions: np.ndarray) -> tuple[float, float, float]:
    """(d_c in a, alpha_c in rad, agreement) maximising the fraction of matching actions over
    d_c in [0, W] (0.25 a steps) and alpha_c in [0, 180] degrees (1 degree steps)."""
    d_grid = np.arange(0.0, SENSOR_WIDTH + 0.125, 0.25)
    a_grid = np.radians(np.arange(0.0, 181.0))
    alpha = np.abs(np.arctan2(offsets[:, 1], offsets[:, 0]))
    cone = alpha[None, :] <= a_grid[:, None]  # (A, N)
    on = actions.astype(bool)
    agree = np.array([np.mean((cone | (offsets[:, 0] >= d_c)[None, :]) == on[None, :], axis=1)
                      for d_c in d_grid])  # (D, A)
    best = float(agree.max())
    # a finite grid of offsets leaves a plateau of equally good parameters: take the tied
    # pair nearest its centroid (its middle when the plateau is a rectangle)
    tied = np.argwhere(agree >= best - 1e-12).astype(float)
    scale = np.array([len(d_grid), len(a_grid)], dtype=float)
    i, j = tied[np.argmin(np.sum(((tied - tied.mean(axis=0)) / scale) ** 2, axis=1))]
    return float(d_grid[int(i)]), float(a_grid[int(j)]), best


def build(ctx: Context) -> dict[str, Any]:
    offsets, actions = body_frame_actions(ctx.policy, ctx.sizes.rule_step)
    d_c, alpha_c, agreement = fit_rule(offsets, actions)
    paper_d = PAPER_D_C_VMAX_TAU * ctx.vmax_tau
    paper = float(np.mean(rule_actions(offsets, paper_d, math.radians(PAPER_ALPHA_C_DEG))
                          == actions))
    fig, ax = new_figure(figsize=(6.2, 6))
    colours = np.where(actions == 1, ON_COLOUR, OFF_COLOUR)
    ax.scatter(-offsets[:, 1], offsets[:, 0], c=colours, s=(6.5 * ctx.sizes.rule_step) ** 2,
               marker="s", lw=0)
    for dc, ac, style, label in ((d_c, alpha_c, "-", "fitted"),
                                 (paper_d, math.radians(PAPER_ALPHA_C_DEG), "--", "paper")):
        # boundary of Eq. (3): the line d_n = d_c beyond the cone, and the cone's edges
        lat = np.sqrt(max(SENSOR_WIDTH**2 - dc**2, 0.0))
        reach = min(dc / max(math.cos(ac), 1e-9), SENSOR_WIDTH) if ac < math.pi / 2 else 0.0
        ax.plot([-lat, lat], [dc, dc], "k" + style, lw=1,
                label=f"{label}: d_c = {dc:.1f} a, alpha_c = {math.degrees(ac):.0f} deg")
        for sgn in (-1, 1):
            ax.plot([0, sgn * reach * math.sin(ac)], [0, reach * math.cos(ac)], "k" + style,
                    lw=1)
    ax.plot([0], [0], marker=(3, 0, 0), color="k", ms=12)
    ax.scatter([], [], c=ON_COLOUR, marker="s", label="ON")
    ax.scatter([], [], c=OFF_COLOUR, marker="s", label="OFF")
    ax.set_aspect("equal")
    ax.set_xlabel("target offset to the right (a)")
    ax.set_ylabel("forward target offset d_n (a; heading up)")
    ax.set_title(f"Free-space action of the {ctx.label} policy by target position\n"
                 f"fitted rule agrees on {agreement:.1%}, the paper's on {paper:.1%}",
                 fontsize=10)
    ax.legend(fontsize=7, loc="lower left")
    ctx.save(fig, "fig_rule.png")
    np.savez_compressed(ctx.path("fig_rule.npz"), offsets=offsets, actions=actions)
    return {**reference_fits(ctx), "d_c_a": d_c, "d_c_vmax_tau": d_c / ctx.vmax_tau,
            "alpha_c_deg": math.degrees(alpha_c), "agreement": finite_or_none(agreement),
            "paper_rule_agreement": paper, "on_fraction": float(np.mean(actions)),
            "grid_step_a": ctx.sizes.rule_step}


def reference_fits(ctx: Context) -> dict[str, Any]:
    """Eq. (3) fitted to the paper's rule (d_c = 0.4 vmax tau, alpha_c = 30 degrees: the fit
    must return them) and to the geodesic teacher, whose cone is the free-space MDP's."""
    from colloidnav.services.report.references import reference_policy

    out: dict[str, Any] = {}
    for who, policy in (("rule", RulePolicy(d_c=PAPER_D_C_VMAX_TAU * ctx.vmax_tau,
                                            alpha_c=math.radians(PAPER_ALPHA_C_DEG))),
                        ("geodesic", reference_policy("geodesic", get_map("FreeSpace")))):
        offsets, actions = body_frame_actions(policy, ctx.sizes.rule_step)
        d_c, alpha_c, agreement = fit_rule(offsets, actions)
        out[who] = {"d_c_vmax_tau": d_c / ctx.vmax_tau, "alpha_c_deg": math.degrees(alpha_c),
                    "agreement": agreement}
    return out
