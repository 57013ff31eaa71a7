"""Fig. 5a: what the Q-network learned: t-SNE of its last hidden layer over the admissible
states around one obstacle, coloured by V = max Q, and how its axes follow the shortest-path
distance and the orientation to the target (Fig. 5b, the value field, is `value_field`)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from colloidnav.common.baselines.policies import observe
from colloidnav.common.sim.maps import ObstacleMap
from colloidnav.services.report.context import (
    Context,
    draw_map,
    finite_or_none,
    new_figure,
)
from colloidnav.services.report.field_stats import angle_to_target, axis_correlations

BATCH = 4096


def single_obstacle_map(side: int = 40, block: int = 10) -> tuple[ObstacleMap, np.ndarray]:
    """A side x side box with one block in the middle, and the goal behind it."""
    grid = np.zeros((side, side), dtype=bool)
    lo = (side - block) // 2
    grid[lo : lo + block, lo : lo + block] = True
    return ObstacleMap(grid, name="SingleObstacle"), np.array([side - 6.5, side / 2])


def _last_linear(net: torch.nn.Module) -> torch.nn.Linear:
    linears = [m for m in net.modules() if isinstance(m, torch.nn.Linear)]
    if not linears:
        raise ValueError("the network has no Linear layer to read a hidden layer from")
    return linears[-1]


def features_and_values(policy: Any, obstacle_map: Any, pose: np.ndarray, goal: np.ndarray,
                        hidden: bool = True) -> tuple[np.ndarray | None, np.ndarray]:
    """Last hidden layer (the input of the final Linear, N x H) and V = max Q (N,)."""
    captured: list[np.ndarray] = []

    def hook(_module: Any, inputs: tuple[torch.Tensor, ...]) -> None:
        captured.append(inputs[0].detach().float().cpu().numpy())

    handle = _last_linear(policy.net).register_forward_pre_hook(hook) if hidden else None
    values = []
    try:
        for i in range(0, len(pose), BATCH):
            p, g = pose[i : i + BATCH], goal[i : i + BATCH]
            obs = observe(policy, obstacle_map, p, g)
            values.append(policy.q(obs).max(axis=1))
    finally:
        if handle is not None:
            handle.remove()
    feats = np.concatenate(captured) if captured else None
    return feats, np.concatenate(values) if values else np.zeros(0)


def admissible_states(obstacle_map: ObstacleMap, step: float, orientations: np.ndarray,
                      margin: float = 1.0) -> np.ndarray:
    """Cell-centre poses (N, 3) on a grid of `step` a, free with `margin`, every orientation."""
    xs = np.arange(step / 2, obstacle_map.width, step)
    ys = np.arange(step / 2, obstacle_map.height, step)
    gx, gy = np.meshgrid(xs, ys)
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    xy = xy[obstacle_map.clearance_ok(xy, margin)]
    th = np.repeat(orientations[None], len(xy), axis=0).ravel()
    return np.column_stack([np.repeat(xy, len(orientations), axis=0), th])


def tsne(ctx: Context) -> dict[str, Any]:
    from sklearn.manifold import TSNE

    m, goal = single_obstacle_map()
    states = admissible_states(m, 1.0, np.arange(16) * (np.pi / 8))
    # reached states would all look alike (episode over): keep those outside the goal radius
    states = states[np.hypot(*(states[:, :2] - goal).T) >= 2.0]
    rng = ctx.rng("tsne")
    keep = rng.choice(len(states), min(ctx.sizes.tsne_points, len(states)), replace=False)
    states = states[np.sort(keep)]
    feats, v = features_and_values(ctx.q_policy, m, states, np.tile(goal, (len(states), 1)))
    assert feats is not None
    ctx.progress(f"fig5a: t-SNE of {len(states)} states x {feats.shape[1]} hidden units")
    emb = TSNE(n_components=2, perplexity=min(30.0, (len(states) - 1) / 3), init="pca",
               random_state=ctx.seed).fit_transform(feats)
    fig, (ax, ax_map) = new_figure(1, 2, figsize=(12, 5), width_ratios=(1.5, 1))
    sc = ax.scatter(emb[:, 0], emb[:, 1], c=v, s=6, cmap="viridis")
    fig.colorbar(sc, ax=ax, label="V = max_a Q")
    ax.set_xlabel("t-SNE 1")
    ax.set_ylabel("t-SNE 2")
    ax.set_title(f"(a) t-SNE of the last hidden layer, {len(states)} states "
                 "(step 1 a, pi/8)", fontsize=10)
    draw_map(ax_map, m)
    vxy = ax_map.scatter(states[:, 0], states[:, 1], c=v, s=4, cmap="viridis")
    ax_map.plot(*goal, "*", color="red", ms=15, mec="k", mew=0.5)
    fig.colorbar(vxy, ax=ax_map, label="V (sampled states, orientations overlaid)")
    ax_map.set_title("the single-obstacle task", fontsize=10)
    ctx.save(fig, "fig5_tsne.png")
    np.savez_compressed(ctx.path("fig5_tsne.npz"), states=states, embedding=emb, value=v)
    dist = np.hypot(*(states[:, :2] - goal).T)
    geo = geodesic_distance(m.grid, (int(goal[1]), int(goal[0])))
    path = geo[states[:, 1].astype(int), states[:, 0].astype(int)]
    reach = np.isfinite(path)
    alpha = angle_to_target(states, goal)
    return {"states": len(states), "hidden_units": int(feats.shape[1]),
            "corr_value_distance": finite_or_none(np.corrcoef(v, dist)[0, 1]),
            "corr_value_path_distance": finite_or_none(np.corrcoef(v[reach], path[reach])[0, 1]),
            # the paper: shortest-path distance along one axis, orientation along the other
            "axes": {"path_distance": axis_correlations(emb[reach], path[reach]),
                     "abs_angle_to_target": axis_correlations(emb, alpha)}}


def geodesic_distance(grid: np.ndarray, goal_cell: tuple[int, int]) -> np.ndarray:
    """8-connected grid distance (a) of every cell to the goal cell (inf: obstacle or cut
    off); a diagonal step needs both cells beside it free (no corner cutting)."""
    rows, cols = grid.shape
    free = ~grid
    idx = np.arange(rows * cols).reshape(rows, cols)
    src, dst, w = [], [], []
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        r, c = np.meshgrid(np.arange(rows - dr), np.arange(max(0, -dc), cols - max(0, dc)),
                           indexing="ij")
        r2, c2 = r + dr, c + dc
        ok = free[r, c] & free[r2, c2]
        if dr and dc:
            ok &= free[r2, c] & free[r, c2]
        src.append(idx[r, c][ok])
        dst.append(idx[r2, c2][ok])
        w.append(np.full(int(ok.sum()), np.hypot(dr, dc)))
    s, d, ww = np.concatenate(src), np.concatenate(dst), np.concatenate(w)
    graph = coo_matrix((np.r_[ww, ww], (np.r_[s, d], np.r_[d, s])), shape=(idx.size,) * 2)
    out = dijkstra(graph.tocsr(), indices=int(idx[goal_cell]))
    return out.reshape(rows, cols)


def build(ctx: Context) -> dict[str, Any]:
    if ctx.q_policy is None:
        return {"skipped": f"the {ctx.label} policy has no Q-network (use --policy drl)"}
    from colloidnav.services.report.value_field import value_field

    return {"tsne": tsne(ctx), "value_field": value_field(ctx)}
