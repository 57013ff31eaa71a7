"""Greedy success on fixed-seed tasks at start-target distance 20-40 a, per map."""

from __future__ import annotations

from typing import Any

import numpy as np

from common.mapgen import get_map
from common.policies import censored_mean_time, run_episodes
from services.report.context import Context, finite_or_none, write_csv

MAPS = ("FreeSpace", "Rectangles", "Reentrant", "Moon", "LargeTest")
TEST_MAPS = ("Rectangles", "Reentrant", "Moon", "LargeTest")
SEEN_MAPS = ("TrainA", "TrainB")
"""Training maps, measured the same way: tells a generalisation gap from a learning one."""
DISTANCE = (20.0, 40.0)


def build(ctx: Context) -> dict[str, Any]:
    from common.envs import sample_tasks

    summary: dict[str, Any] = {}
    cap = ctx.sizes.success_max_steps
    for name in MAPS + SEEN_MAPS:
        m = get_map(name)
        rng = ctx.rng(f"success/{name}")
        starts, goals = sample_tasks(m, ctx.sizes.success_episodes, rng, DISTANCE)
        out = run_episodes(ctx.policy, m, starts, goals, ctx.params, rng, max_steps=cap)
        ok = out["success"]
        summary[name] = {
            "success_rate": float(np.mean(ok)), "episodes": int(ok.size),
            "mean_arrival_time_tau": finite_or_none(np.nanmean(out["arrival_time"]))
            if ok.any() else None,
            "censored_mean_time_tau": censored_mean_time(out, cap, ctx.params.control_interval),
            "mean_path_length": float(np.mean(out["path_length"])),
            "seen_in_training": name in SEEN_MAPS,
        }
        ctx.progress(f"success: {name}: {np.mean(ok):.1%} of {ok.size}")
    write_csv(ctx.path("success.csv"),
              ("map", "success_rate", "episodes", "mean_arrival_time_tau", "mean_path_length",
               "seen_in_training"),
              [(k, v["success_rate"], v["episodes"], v["mean_arrival_time_tau"],
                v["mean_path_length"], v["seen_in_training"]) for k, v in summary.items()])
    return {"max_steps": cap, "distance_range": list(DISTANCE), "maps": summary}
