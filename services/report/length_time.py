"""Fig. 3: mean path length <L> and mean first-arrival time <T> against L_s, for the policy
under test and the MDP baseline planned on the known map, in free space and on an obstacle
map (a crop of LargeTest, small enough for the MDP to solve in minutes). The rule of Eq. 3 (no
map), the explorer (remembers what it has seen) and the geodesic teacher (knows the map) run
the same tasks as reference curves."""

from __future__ import annotations

from typing import Any

import numpy as np

from colloidnav.common.baselines.mdp import MDPPolicy, MDPResult, describe, solve_map
from colloidnav.common.baselines.policies import Policy, censored_mean_time, run_episodes
from colloidnav.common.sim.mapgen import get_map
from colloidnav.common.sim.maps import ObstacleMap, fill_pockets
from colloidnav.services.report.context import (
    Context,
    draw_map,
    finite_or_none,
    new_figure,
    write_csv,
)
from colloidnav.services.report.references import REFERENCE_LABELS, REFERENCES, reference_policy
from colloidnav.services.report.tasks import starts_by_length
from colloidnav.services.report.trajectories import draw_trajectory

RUNS_DRAWN = 4
"""Runs of the policy drawn from each obstacle-map start in fig3_obstacle_runs.png."""

FREE_MARGIN = 20
"""Free space has no extent; the MDP plans in a box this far (a) beyond the tasks (half as far
with --quick)."""


def obstacle_crop(side: int) -> ObstacleMap:
    """The lower-left side x side a of LargeTest, sealed pockets filled."""
    grid = get_map("LargeTest").grid[:side, :side]
    return ObstacleMap(fill_pockets(grid), name=f"LargeTestCrop{side}")


def _tasks(ctx: Context, name: str) -> tuple[ObstacleMap, np.ndarray, np.ndarray, np.ndarray,
                                               tuple[int, int] | None]:
    """map, goal (2,), starts (M, 2), their L_s (M,), and the MDP lattice size."""
    lengths = ctx.sizes.lengths
    if name == "FreeSpace":
        m = get_map("FreeSpace")
        margin = FREE_MARGIN // 2 if ctx.quick else FREE_MARGIN
        goal = np.array([margin + 0.5, margin + 0.5])
        ls = np.array(lengths)
        starts = np.column_stack([goal[0] + ls, np.full(ls.size, goal[1])])
        size = (int(max(lengths)) + 2 * margin + 1, 2 * margin + 1)
        return m, goal, starts, ls, size
    m = obstacle_crop(ctx.sizes.obstacle_crop)
    rng = ctx.rng(f"length_time/{name}")
    cands = m.sample_free(rng, 200, margin=2.0)
    corner = np.full(2, 0.2 * ctx.sizes.obstacle_crop)
    goal = cands[int(np.argmin(np.hypot(*(cands - corner).T)))]
    starts, ls = starts_by_length(m, goal, lengths, rng)
    return m, goal, starts, ls, None


def _measure(policy: Policy, m: Any, goal: np.ndarray, starts: np.ndarray, runs: int,
             ctx: Context, tag: str) -> dict[str, list]:
    rng = ctx.rng(tag)
    n = len(starts) * runs
    pose = np.column_stack([np.repeat(starts, runs, axis=0), rng.uniform(0, 2 * np.pi, n)])
    cap = ctx.sizes.length_max_steps
    out = run_episodes(policy, m, pose, np.tile(goal, (n, 1)), ctx.params, rng, max_steps=cap)
    res: dict[str, list] = {"T": [], "L": [], "success": []}
    for i in range(len(starts)):
        sel = slice(i * runs, (i + 1) * runs)
        part = {k: v[sel] for k, v in out.items()}
        res["T"].append(censored_mean_time(part, cap, ctx.params.control_interval))
        res["L"].append(float(np.mean(part["path_length"])))
        res["success"].append(float(np.mean(part["success"])))
    return res


def _plan(ctx: Context, m: Any, goal: np.ndarray, size: tuple[int, int] | None,
          name: str) -> MDPResult:
    """Solve the MDP, or reuse the one saved by an earlier run of the same settings."""
    s = ctx.sizes
    path = ctx.path(f"fig3_mdp_{name}.npz")
    if path.exists():
        old = MDPResult.load(path)
        same = (old.bins == s.mdp_bins and np.allclose(old.target, goal)
                and old.params == ctx.params and old.stats.get("jump_samples") == s.mdp_jump_samples
                and (size is None or old.grid.shape == (size[1], size[0])))
        if same:
            ctx.progress(f"fig3: reusing the MDP solution in {path.name}")
            return old
    result = solve_map(m, tuple(goal), ctx.params, bins=s.mdp_bins, size=size, seed=ctx.seed,
                       jump_samples=s.mdp_jump_samples, resim_samples=s.mdp_resim_samples,
                       verbose=not ctx.quick and not ctx.progress.quiet)
    result.stats["jump_samples"] = s.mdp_jump_samples
    result.save(path)
    ctx.progress(f"fig3: {name}: {describe(result)}")
    return result


def _ratio(res: dict[str, list], mdp: dict[str, list]) -> list[float]:
    return [a / b for a, b in zip(res["T"], mdp["T"], strict=True)]


def speed(res: dict[str, list], vmax: float) -> float:
    """Least-squares slope of <L> against <T> through the origin, in vmax."""
    t, length = np.asarray(res["T"]), np.asarray(res["L"])
    return float(np.sum(length * t) / np.sum(t * t) / vmax) if t.size else float("nan")


def build(ctx: Context) -> dict[str, Any]:
    summary: dict[str, Any] = {}
    examples: dict[str, Any] = {}
    rows = []
    for name in ("FreeSpace", "Obstacles"):
        m, goal, starts, ls, size = _tasks(ctx, name)
        ctx.progress(f"fig3: {name}: {len(ls)} starts x {ctx.sizes.length_runs} runs "
                     f"({ctx.label})")
        entry: dict[str, Any] = {"map": m.name, "target": goal.tolist(), "L_s": ls.tolist(),
                                 "starts": starts.tolist()}
        entry["policy"] = _measure(ctx.policy, m, goal, starts, ctx.sizes.length_runs, ctx,
                                   f"length_time/{name}/policy")
        entry["speed_policy_vmax"] = finite_or_none(speed(entry["policy"], ctx.params.vmax))
        for who in REFERENCES:
            entry[who] = _measure(reference_policy(who, m), m, goal, starts,
                                  ctx.sizes.length_runs, ctx, f"length_time/{name}/{who}")
            entry[f"speed_{who}_vmax"] = finite_or_none(speed(entry[who], ctx.params.vmax))
        if not ctx.skip_mdp:
            ctx.progress(f"fig3: {name}: planning the MDP baseline")
            mdp = MDPPolicy(_plan(ctx, m, goal, size, name))
            entry["mdp"] = _measure(mdp, m, goal, starts, ctx.sizes.length_runs, ctx,
                                    f"length_time/{name}/mdp")
            entry["speed_mdp_vmax"] = finite_or_none(speed(entry["mdp"], ctx.params.vmax))
            entry["T_ratio"] = _ratio(entry["policy"], entry["mdp"])
            for who in REFERENCES:
                entry[f"T_ratio_{who}"] = _ratio(entry[who], entry["mdp"])
        for i, length in enumerate(ls):
            row = [name, length]
            for who in ("policy", "mdp", *REFERENCES):
                if who in entry:
                    row += [entry[who]["L"][i], entry[who]["T"][i], entry[who]["success"][i]]
            rows.append(row)
        summary[name] = entry
        if name == "Obstacles" and len(starts):
            out = _draw_runs(ctx, m, goal, entry)
            last = (len(starts) - 1) * RUNS_DRAWN  # panel (a): one run from the farthest start
            examples = {"map": m, "goal": goal, "starts": starts,
                        "xy": out["trajectories"][:, last, :2], "actions": out["actions"][:, last]}
    header = ["panel", "L_s"]
    for who in ("policy", *(() if ctx.skip_mdp else ("mdp",)), *REFERENCES):
        header += [f"L_{who}", f"T_{who}", f"success_{who}"]
    write_csv(ctx.path("fig3_length_time.csv"), header, rows)
    _draw(ctx, summary, examples)
    return summary


def _draw_runs(ctx: Context, m: ObstacleMap, goal: np.ndarray,
               entry: dict[str, Any]) -> dict[str, np.ndarray]:
    """RUNS_DRAWN recorded runs of the policy from each obstacle-map start, drawn one panel
    per L_s (where the time beyond the MDP's goes: traps entered, loops); returns them."""
    starts = np.asarray(entry["starts"])
    rng = ctx.rng("length_time/runs")
    n = len(starts) * RUNS_DRAWN
    pose = np.column_stack([np.repeat(starts, RUNS_DRAWN, axis=0), rng.uniform(0, 2 * np.pi, n)])
    out = run_episodes(ctx.policy, m, pose, np.tile(goal, (n, 1)), ctx.params, rng,
                       max_steps=ctx.sizes.length_max_steps, record=True)
    cols = min(5, len(starts))
    rows = -(-len(starts) // cols)
    fig, axes = new_figure(rows, cols, figsize=(3.6 * cols, 3.7 * rows), squeeze=False)
    ratio = entry.get("T_ratio")
    for i, ax in enumerate(axes.flat):
        if i >= len(starts):
            ax.set_axis_off()
            continue
        draw_map(ax, m)
        for k in range(i * RUNS_DRAWN, (i + 1) * RUNS_DRAWN):
            draw_trajectory(ax, out["trajectories"][:, k, :2], out["actions"][:, k])
        ax.plot(*starts[i], "o", color="tab:green", ms=6)
        ax.plot(*goal, "*", color="red", ms=13, mec="k", mew=0.5)
        ax.set_xlim(0, m.width)
        ax.set_ylim(0, m.height)
        vs_mdp = "" if ratio is None else f", <T>/<T>_MDP {ratio[i]:.2f}"
        ax.set_title(f"L_s = {entry['L_s'][i]:.0f} a{vs_mdp}", fontsize=9)
    fig.suptitle(f"{RUNS_DRAWN} {ctx.label} runs from each start on {m.name} (red ON, gold OFF)",
                 fontsize=11)
    ctx.save(fig, "fig3_obstacle_runs.png")
    return out


def _draw(ctx: Context, summary: dict[str, Any], example: dict[str, Any]) -> None:
    fig, axes = new_figure(1, 4, figsize=(19, 5.4))
    if example:
        ax = axes[0]
        draw_map(ax, example["map"])
        draw_trajectory(ax, example["xy"], example["actions"])
        ax.plot(*example["starts"].T, "o", color="tab:green", ms=5, label="starts")
        ax.plot(*example["goal"], "*", color="red", ms=15, mec="k", mew=0.5, label="target")
        ax.set_xlim(0, example["map"].width)
        ax.set_ylim(0, example["map"].height)
        ax.legend(fontsize=7, loc="upper right")
        ax.set_title(f"(a) {example['map'].name}: starts and one {ctx.label} run", fontsize=10)
    styles = {"FreeSpace": ("f", "tab:blue", "o"), "Obstacles": ("o", "tab:orange", "s")}
    agent = "DRL" if ctx.policy_name == "drl" else ctx.label
    curves = (("policy", agent, "-", None), ("mdp", "MDP", "--", "none"),
              ("rule", REFERENCE_LABELS["rule"], ":", "none"),
              ("explorer", REFERENCE_LABELS["explorer"], (0, (5, 1, 1, 1, 1, 1)), "none"),
              ("geodesic", REFERENCE_LABELS["geodesic"], "-.", "none"))
    for name, entry in summary.items():
        tag, colour, marker = styles[name]
        ls = entry["L_s"]
        for who, label, line, fill in curves:
            res = entry.get(who)
            if res is None:
                continue
            kw = {"color": colour, "marker": marker if who in ("policy", "mdp") else None,
                  "mfc": fill or colour, "ls": line, "lw": 1.5 if who in ("policy", "mdp") else 1,
                  "label": f"{label} ({tag})"}
            axes[1].plot(ls, res["L"], **kw)
            axes[2].plot(ls, res["T"], **kw)
            ratio = entry.get("T_ratio" if who == "policy" else f"T_ratio_{who}")
            if ratio is not None:
                axes[3].plot(ls, ratio, **kw)
    axes[1].set_xlabel("L_s (a)")
    axes[1].set_ylabel("<L> (a)")
    axes[1].set_title("(b) mean path length", fontsize=10)
    axes[2].set_xlabel("L_s (a)")
    axes[2].set_ylabel("<T> (tau)")
    axes[2].set_title("(c) mean first-arrival time (unarrived count as the cap)", fontsize=10)
    axes[3].axhline(1.0, color="0.6", lw=0.8)
    limit = axes[3].axhline(1.2, color="red", ls=":", lw=1, label="1.2")
    axes[3].set_xlabel("L_s (a)")
    axes[3].set_ylabel("<T> / <T>_MDP")
    axes[3].set_title("(d) arrival-time ratio to the MDP", fontsize=10)
    axes[3].legend(handles=[limit], fontsize=8)
    for ax in axes[1:]:
        ax.grid(alpha=0.3)
    handles, labels = axes[2].get_legend_handles_labels()
    if handles:  # one legend for panels b-d, below them: the curves are the same in each
        fig.legend(handles, labels, loc="outside lower center", ncol=4, fontsize=8)
    fig.suptitle("Fig. 3: performance across length scales, free space (f) and obstacles (o)",
                 fontsize=11)
    ctx.save(fig, "fig3_length_time.png")
