"""Greedy success against the size of the traps: maps of one trap family (U-shaped
rectangles, moons) at a few sizes, tasks at 20-40 a as in `success`.

The agent sees W x W a around itself (W = 30 by default) and remembers nothing. Standing at
the mouth of a pocket deeper than half the view (15 a by default), it cannot see that the
pocket is closed, so a memoryless policy can cycle in and out; this step measures how much
that costs."""

from __future__ import annotations

from typing import Any

import numpy as np

from colloidnav.common.baselines.policies import run_episodes
from colloidnav.common.params import SENSOR_WIDTH
from colloidnav.common.sim.mapgen import trap_family_map
from colloidnav.common.sim.tasks import sample_tasks
from colloidnav.services.report.context import Context, new_figure, write_csv
from colloidnav.services.report.success import DISTANCE

KINDS = {"u": "U-shaped rectangles (sides)", "moon": "moons (diameter)"}
BINS = ((8.0, 12.0), (12.0, 16.0), (16.0, 20.0), (20.0, 24.0))
QUICK_BINS = ((8.0, 12.0), (16.0, 20.0))
MAP_SEED = 77


def build(ctx: Context) -> dict[str, Any]:
    bins = QUICK_BINS if ctx.quick else BINS
    cap = ctx.sizes.success_max_steps
    out: dict[str, Any] = {"max_steps": cap, "distance_range": list(DISTANCE),
                           "view_half_width": getattr(ctx.policy, "sensor_width", SENSOR_WIDTH) / 2,
                           "kinds": {}}
    rows = []
    for kind in KINDS:
        entry: dict[str, Any] = {"size_lo": [], "size_hi": [], "success": [], "cover": []}
        for lo, hi in bins:
            m = trap_family_map(MAP_SEED, kind, (lo, hi))
            rng = ctx.rng(f"trap_size/{kind}/{lo:g}")
            starts, goals = sample_tasks(m, ctx.sizes.success_episodes, rng, DISTANCE)
            rate = float(np.mean(run_episodes(ctx.policy, m, starts, goals, ctx.params, rng,
                                              max_steps=cap)["success"]))
            for key, value in zip(entry, (lo, hi, rate, m.cover), strict=True):
                entry[key].append(value)
            rows.append((kind, lo, hi, m.cover, rate, ctx.sizes.success_episodes))
            ctx.progress(f"trap_size: {m.name}: {rate:.1%}")
        out["kinds"][kind] = entry
    write_csv(ctx.path("trap_size.csv"),
              ("kind", "size_lo_a", "size_hi_a", "cover", "success_rate", "episodes"), rows)
    _figure(ctx, out)
    return out


def _figure(ctx: Context, out: dict[str, Any]) -> None:
    fig, ax = new_figure(figsize=(5.5, 3.8))
    for kind, label in KINDS.items():
        e = out["kinds"][kind]
        mid = [(a + b) / 2 for a, b in zip(e["size_lo"], e["size_hi"], strict=True)]
        ax.plot(mid, [100 * v for v in e["success"]], "o-", label=label)
    ax.axhline(95, color="0.5", ls="--", lw=1, label="95% bar")
    half = out["view_half_width"]
    ax.axvline(half, color="0.3", ls=":", lw=1, label=f"half the view ({half:g} a)")
    ax.set_xlabel("trap size (a)")
    ax.set_ylabel(f"greedy success (%), {ctx.label}")
    ax.set_title("success against trap size (tasks 20-40 a)")
    ax.legend(fontsize=8)
    ctx.save(fig, "fig_trap_size.png")
