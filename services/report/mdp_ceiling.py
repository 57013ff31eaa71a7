"""Greedy success of the policy beside the MDP baseline's on the same tasks (a few goals
on Reentrant and Moon, starts 20-40 a away, the success cap). The MDP knows the whole map,
so its success is what ON/OFF control under this noise can reach at all: where it arrives
and the agent does not, the shortfall is the agent's local view and learning, not physics."""

from __future__ import annotations

from typing import Any

import numpy as np

from colloidnav.common.baselines.mdp import MDPPolicy, solve_map
from colloidnav.common.baselines.policies import run_episodes
from colloidnav.common.params import SENSOR_WIDTH
from colloidnav.common.sim.mapgen import get_map
from colloidnav.services.report.context import Context, write_csv
from colloidnav.services.report.success import DISTANCE

MAPS = ("Reentrant", "Moon")
GOALS, STARTS = 4, 30
QUICK_GOALS, QUICK_STARTS, QUICK_CROP, QUICK_DISTANCE = 1, 4, 30, (5.0, 15.0)


def build(ctx: Context) -> dict[str, Any]:
    if ctx.skip_mdp:
        return {"skipped": "--skip-mdp"}
    s = ctx.sizes
    n_goals, n_starts = (QUICK_GOALS, QUICK_STARTS) if ctx.quick else (GOALS, STARTS)
    distance = QUICK_DISTANCE if ctx.quick else DISTANCE
    out: dict[str, Any] = {"max_steps": s.success_max_steps, "distance_range": list(distance),
                           "maps": {},
                           "view_width": getattr(ctx.policy, "sensor_width", SENSOR_WIDTH)}
    rows = []
    for name in MAPS:
        m = get_map(name)
        rng = ctx.rng(f"mdp_ceiling/{name}")
        size = (QUICK_CROP, QUICK_CROP) if ctx.quick else None
        bound = np.array(size if size else (m.width, m.height), dtype=float)
        ok: dict[str, list[np.ndarray]] = {"policy": [], "mdp": []}
        for k in range(n_goals):
            cands = m.sample_free(rng, 4000, margin=1.5)
            cands = cands[(cands < bound - 1.5).all(axis=1)]
            goal = cands[0]
            d = np.hypot(*(cands[1:] - goal).T)
            starts = cands[1:][(d >= distance[0]) & (d <= distance[1])][:n_starts]
            pose = np.column_stack([starts, rng.uniform(0, 2 * np.pi, len(starts))])
            goals = np.repeat(goal[None], len(starts), axis=0)
            ctx.progress(f"mdp_ceiling: {name}: planning goal {k + 1}/{n_goals}")
            plan = solve_map(m, tuple(goal), ctx.params, bins=s.mdp_bins, size=size,
                             seed=ctx.seed + k, jump_samples=s.mdp_jump_samples,
                             resim_samples=s.mdp_resim_samples)
            for who, policy in (("policy", ctx.policy), ("mdp", MDPPolicy(plan))):
                res = run_episodes(policy, m, pose, goals, ctx.params,
                                   ctx.rng(f"mdp_ceiling/{name}/{k}/{who}"),
                                   max_steps=s.success_max_steps)
                ok[who].append(res["success"])
                rows.append((name, k, float(goal[0]), float(goal[1]), who,
                             float(res["success"].mean()), len(starts)))
        out["maps"][name] = {who: float(np.concatenate(v).mean()) for who, v in ok.items()}
        out["maps"][name]["tasks"] = int(sum(len(v) for v in ok["mdp"]))
        ctx.progress(f"mdp_ceiling: {name}: {ctx.label} {out['maps'][name]['policy']:.1%}, "
                     f"MDP {out['maps'][name]['mdp']:.1%}")
    write_csv(ctx.path("mdp_ceiling.csv"),
              ("map", "target_index", "target_x", "target_y", "who", "success_rate", "tasks"),
              rows)
    return out
