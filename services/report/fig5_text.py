"""report.md's tables for Fig. 5: the value field's descending arrows (agent and MDP, by
geodesic distance from the target against the proxy radius) and the t-SNE axes' correlations
with the shortest-path distance and the absolute angle to the target."""

from __future__ import annotations

from typing import Any


def _num(v: Any, digits: int = 2) -> str:
    return "n/a" if v is None else f"{v:.{digits}f}"


def _pct(v: Any) -> str:
    return "n/a" if v is None else f"{v:.0%}"


def _table(header: list[str], body: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header),
            *("| " + " | ".join(row) + " |" for row in body), ""]


def _bin(b: dict[str, Any]) -> str:
    hi = b.get("to_a")
    return f"{b['from_a']:g}-{hi:g}" if hi is not None else f">= {b['from_a']:g}"


def field_lines(field: dict[str, Any]) -> list[str]:
    """The share of V_XY's arrows that descend the geodesic distance, by distance bin."""
    agent, mdp = field.get("agent") or {}, field.get("mdp") or {}
    if not agent.get("by_distance"):
        return []
    has_mdp = "by_distance" in mdp
    radius = field.get("proxy_radius_a")
    lines = [f"Arrows of Fig. 5b (grad V_XY, {field.get('orientations', 8)} orientations "
             f"averaged, grid step {field.get('step')} a, more than 3 a from the target) that "
             "point down the geodesic distance to the target, by geodesic distance from it; "
             f"the agent's proxy target lies at most {_num(radius, 0)} a along its path. "
             + ("The MDP's V_XY is minus its expected arrival time, planned on the whole map, "
                "averaged over the same orientations." if has_mdp else
                "No MDP field (--skip-mdp)."), ""]
    header = ["geodesic distance (a)", "arrows", "agent descending"] + (
        ["MDP descending"] if has_mdp else [])
    body = []
    mdp_bins = mdp.get("by_distance", [])
    for i, b in enumerate(agent["by_distance"]):
        row = [_bin(b), str(b["arrows"]), _pct(b["share"])]
        if has_mdp:
            row.append(_pct(mdp_bins[i]["share"]) if i < len(mdp_bins) else "n/a")
        body.append(row)
    for label, key in ((f"within the proxy radius (<= {_num(radius, 0)})", "share_within_proxy"),
                       ("beyond it", "share_beyond_proxy"), ("all", "share")):
        body.append([label, "", _pct(agent.get(key))]
                    + ([_pct(mdp.get(key))] if has_mdp else []))
    body.append(["coherent (>= 80% descending in every bin) up to (a)", "",
                 _num(agent.get("coherent_up_to_a"), 0)]
                + ([_num(mdp.get("coherent_up_to_a"), 0)] if has_mdp else []))
    return lines + _table(header, body)


def tsne_lines(tsne: dict[str, Any]) -> list[str]:
    """Pearson r of each t-SNE axis, and of its best-aligned direction, with the state."""
    axes = tsne.get("axes") or {}
    if not axes:
        return []
    names = {"path_distance": "shortest-path distance to the target",
             "abs_angle_to_target": "absolute angle between heading and target (0 facing it)"}
    body = [[names.get(k, k), _num(a.get("axis_1")), _num(a.get("axis_2")), _num(a.get("best")),
             _num(a.get("best_angle_deg"), 0)] for k, a in axes.items()]
    lines = ["Pearson r of each t-SNE axis of Fig. 5a with the state, and of the direction in "
             "the plane that follows it best (least squares on both axes; its angle from "
             "axis 1). The paper: distance along one axis, orientation along the other.", ""]
    return lines + _table(["quantity", "r(axis 1)", "r(axis 2)", "r(best direction)",
                           "best direction (degrees)"], body)


def shortfall(field: dict[str, Any], level: float = 0.8) -> list[str]:
    """'Where we fall short': the value field's arrows where fewer than `level` descend."""
    agent, mdp = field.get("agent") or {}, field.get("mdp") or {}
    share = agent.get("share")
    if share is None or share >= level:
        return []
    reach = agent.get("coherent_up_to_a")
    return [f"Only {_pct(share)} of Fig. 5b's arrows descend the geodesic distance to the "
            f"target (paper: all obstacles circumvented"
            + (f"; the MDP on the same map {_pct(mdp['share'])}" if "share" in mdp else "")
            + f"): {_pct(agent.get('share_within_proxy'))} within the proxy radius "
            f"({_num(field.get('proxy_radius_a'), 0)} a of path), "
            f"{_pct(agent.get('share_beyond_proxy'))} beyond it; coherent up to "
            + (f"{reach:g} a." if reach is not None else "no distance.")]
