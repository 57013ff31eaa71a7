"""Fig. 2a-d: one navigation per map, red while ON and gold while OFF, with the shortest path."""

from __future__ import annotations

from typing import Any

import numpy as np

from colloidnav.common.baselines.policies import run_episodes
from colloidnav.common.sim.mapgen import get_map
from colloidnav.services.report.context import (
    OFF_COLOUR,
    ON_COLOUR,
    PATH_COLOUR,
    Context,
    draw_map,
    finite_or_none,
    new_figure,
)
from colloidnav.services.report.tasks import pick_task

MAPS = ("FreeSpace", "Rectangles", "Reentrant", "Moon")


def draw_trajectory(ax: Any, xy: np.ndarray, actions: np.ndarray) -> None:
    """Segments between control updates coloured by the action taken over them."""
    from matplotlib.collections import LineCollection

    n = int(np.sum(actions >= 0))
    segments = np.stack([xy[:n], xy[1 : n + 1]], axis=1)
    colours = [ON_COLOUR if a == 1 else OFF_COLOUR for a in actions[:n]]
    ax.add_collection(LineCollection(list(segments), colors=colours, linewidths=1.0))


def build(ctx: Context) -> dict[str, Any]:
    fig, axes = new_figure(1, len(MAPS), figsize=(4.2 * len(MAPS), 4.4))
    data: dict[str, np.ndarray] = {}
    summary: dict[str, Any] = {}
    for ax, (panel, name) in zip(axes, zip("abcd", MAPS, strict=True), strict=True):
        m = get_map(name)
        rng = ctx.rng(f"trajectories/{name}")
        start, goal, length, path = pick_task(m, rng, (40.0, 60.0))
        pose = np.array([[*start, rng.uniform(0, 2 * np.pi)]])
        out = run_episodes(ctx.policy, m, pose, goal[None], ctx.params, rng,
                           max_steps=ctx.sizes.trajectory_steps, record=True)
        xy, actions = out["trajectories"][:, 0, :2], out["actions"][:, 0]
        draw_map(ax, m)
        ax.plot(*path.T, ls="--", color=PATH_COLOUR, lw=1.2, label="shortest path")
        draw_trajectory(ax, xy, actions)
        ax.plot(*start, "o", color="tab:green", ms=7, label="start")
        ax.plot(*goal, "*", color="red", ms=16, mec="k", mew=0.5, label="target")
        if m.unbounded:
            lo = np.minimum(xy.min(axis=0), goal) - 5
            hi = np.maximum(xy.max(axis=0), goal) + 5
            side = float(np.max(hi - lo))
            ax.set_xlim(lo[0], lo[0] + side)
            ax.set_ylim(lo[1], lo[1] + side)
        else:
            ax.set_xlim(0, m.width)
            ax.set_ylim(0, m.height)
        t = out["arrival_time"][0]
        status = f"T = {t:.1f} tau" if out["success"][0] else f"not reached in {len(actions)} steps"
        ax.set_title(f"({panel}) {name}: L_s = {length:.0f} a, {status}", fontsize=9)
        data[f"{name}_xy"], data[f"{name}_actions"] = xy, actions
        data[f"{name}_start"], data[f"{name}_goal"], data[f"{name}_path"] = start, goal, path
        summary[name] = {"L_s": finite_or_none(length), "success": bool(out["success"][0]),
                         "arrival_time_tau": finite_or_none(t),
                         "path_length": float(out["path_length"][0])}
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=ON_COLOUR, label="ON"),
               Line2D([], [], color=OFF_COLOUR, label="OFF"),
               *axes[0].get_legend_handles_labels()[0]]
    axes[0].legend(handles=handles, fontsize=7, loc="best")
    fig.suptitle(f"Fig. 2a-d: navigation by the {ctx.label} policy", fontsize=11)
    ctx.save(fig, "fig2_trajectories.png")
    np.savez_compressed(ctx.path("fig2_trajectories.npz"), allow_pickle=False, **data)
    return summary
