"""paper_check's rows for Fig. 5: the value field's arrows against 'circumvent all
obstacles' (beside the MDP's field on the same map) and the t-SNE axes against 'distance
horizontally, orientation vertically', each with a verdict drawn from the numbers."""

from __future__ import annotations

from typing import Any

COHERENT = 0.8
"""'clearly shows the agent's intent to circumvent all obstacles' read as >= 80% of the
arrows descending the geodesic distance."""
AXIS_R = 0.7
"""'embedded [...] based on' a state variable read as |r| >= 0.7 along some direction."""
ORTHOGONAL_TOL = 30.0
"""degrees: the distance and orientation directions read as orthogonal within this."""

QUOTES = {
    "field": "the effective navigation direction in the complex test environment clearly "
             "shows the agent's intent to circumvent all obstacles (even they are not "
             "observed by the agent before) and follow paths directed towards the target",
    "tsne": "high dimensional sensory observations at different particle states are embedded "
            "in the 2D plane apparently based on the shortest path distance to the target "
            "location (in the horizontal direction) and the particle's orientation (in the "
            "vertical direction)",
}


def _pct(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.0%}"


def _r(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.2f}"


def _line_angle(a: float | None, b: float | None) -> float | None:
    """Angle (degrees, 0-90) between two undirected lines given by their angles."""
    if a is None or b is None:
        return None
    d = abs(a - b) % 180.0
    return min(d, 180.0 - d)


def field_row(field: dict[str, Any]) -> dict[str, Any] | None:
    agent, mdp = field.get("agent") or {}, field.get("mdp") or {}
    share = agent.get("share")
    if share is None:
        return None
    mdp_share = mdp.get("share")
    reach, radius = agent.get("coherent_up_to_a"), field.get("proxy_radius_a")
    where = (f"its arrows descend the geodesic distance in {_pct(agent.get('share_within_proxy'))}"
             f" of the points within the proxy radius ({radius:g} a of path) and "
             f"{_pct(agent.get('share_beyond_proxy'))} beyond it; every distance bin keeps "
             f">= {COHERENT:.0%} only up to "
             + (f"{reach:g} a" if reach is not None else "none of them")
             + " from the target")
    if share >= COHERENT:
        verdict = "matches within the paper's precision"
    elif mdp_share is not None and mdp_share < COHERENT:
        verdict = (f"the MDP that plans on the whole map misses it too ({_pct(mdp_share)}): "
                   f"{where}")
    else:
        ceiling = (f"; the MDP, planning on the whole map, has {_pct(mdp_share)} "
                   f"({_pct(mdp.get('share_beyond_proxy'))} beyond the proxy radius), so the "
                   "physics allows a coherent field" if mdp_share is not None else "")
        verdict = (f"the agent differs: {where}{ceiling}. The agent sees 30 a around itself "
                   "and a proxy target at most the proxy radius along its way: beyond that its "
                   "V does not order positions by the way around the obstacles")
    return {"figure": "Fig. 5b grad V_XY descends the geodesic distance (share of arrows)",
            "paper": "all obstacles circumvented", "agent": share, "rule": None,
            "mdp": mdp_share, "verdict": verdict}


def tsne_row(tsne: dict[str, Any]) -> dict[str, Any] | None:
    axes = tsne.get("axes") or {}
    dist, orient = axes.get("path_distance") or {}, axes.get("abs_angle_to_target") or {}
    r_d, r_o = dist.get("best"), orient.get("best")
    if r_d is None or r_o is None:
        return None
    between = _line_angle(dist.get("best_angle_deg"), orient.get("best_angle_deg"))
    ortho = between is not None and between >= 90.0 - ORTHOGONAL_TOL
    measured = (f"the direction that follows the shortest-path distance best has r = "
                f"{r_d:.2f} (axis 1 {_r(dist.get('axis_1'))}, axis 2 "
                f"{_r(dist.get('axis_2'))}); the one that follows the absolute angle to the "
                f"target has r = {r_o:.2f} (axis 1 {_r(orient.get('axis_1'))}, axis 2 "
                f"{_r(orient.get('axis_2'))}); the two directions are "
                + (f"{between:.0f}" if between is not None else "n/a")
                + " degrees apart (t-SNE fixes no rotation: only the directions' angle "
                  "and their r carry meaning)")
    if abs(r_d) >= AXIS_R and abs(r_o) >= AXIS_R and ortho:
        verdict = f"matches within the paper's precision: {measured}"
    else:
        verdict = f"the agent differs: {measured}"
    return {"figure": "Fig. 5a t-SNE: r of the best direction with path distance / "
                      "absolute angle to the target",
            "paper": "distance horizontal, orientation vertical",
            "agent": f"{r_d:.2f} / {r_o:.2f}", "rule": None, "mdp": None, "verdict": verdict}


def rows(summary: dict[str, Any]) -> list[dict[str, Any]]:
    rep = (summary.get("sections") or {}).get("representation") or {}
    if "skipped" in rep:
        return []
    out = [tsne_row(rep.get("tsne") or {}), field_row(rep.get("value_field") or {})]
    return [r for r in out if r is not None]


def definitions(summary: dict[str, Any]) -> list[str]:
    rep = (summary.get("sections") or {}).get("representation") or {}
    if not rep.get("value_field") or "skipped" in rep:
        return []
    return [f"**Fig. 5b arrows.** The paper: \"{QUOTES['field']}\". Ours: the unit gradient "
            "of V_XY (Eq. 5, the mean of max Q over the 8 orientations i pi / 4) on the "
            "report's grid over Rectangles; an arrow descends where it has a positive "
            "component along minus the gradient of the 8-connected geodesic distance to the "
            f"target. The paper's words read as >= {COHERENT:.0%} of the arrows.", "",
            f"**Fig. 5a axes.** The paper: \"{QUOTES['tsne']}\". Ours: Pearson r of each "
            "embedding axis with the 8-connected shortest-path distance and with |alpha|, the "
            "angle between heading and target direction (0 facing it), and of the best "
            "least-squares direction in the plane; the paper's words read as |r| >= "
            f"{AXIS_R:g} for both, along directions within {ORTHOGONAL_TOL:g} degrees of "
            "orthogonal.", ""]
