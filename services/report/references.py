"""Reference policies scored beside the agent, and how a trained run is named.

Three references run on the same tasks as the policy under test:

- the straight-line rule, the paper's Eq. 3 (`RulePolicy`): it reads only the true offset to
  the goal, no image and no map, so an agent that does not beat it has learned nothing
  from its view;
- the geodesic teacher (`GeodesicPolicy`, with actor.teacher_cone's default cone): it reads
  the whole map and follows the steepest descent of the geodesic distance, a ceiling for a
  policy that sees only 30 a around itself;
- the explorer (`ExplorerPolicy`): the same teacher on the map as far as the particle has
  seen it, unseen cells free, with perfect memory of what it saw: a yardstick for an agent
  with memory and the same view.

A run is named by its method, read from its checkpoint's config: trained with the geodesic
teacher, or the paper's method (no teacher, no large-margin loss). Keys missing from an older
checkpoint mean the paper's method: the teacher came later.
"""

from __future__ import annotations

from typing import Any

from colloidnav.common.baselines.policies import Policy, RulePolicy

REFERENCES = ("rule", "explorer", "geodesic")
REFERENCE_LABELS = {
    "rule": "rule (Eq. 3, no map)",
    "explorer": "explorer (geodesic on what it has seen; memory)",
    "geodesic": "geodesic teacher (knows the map; ceiling)",
}
PAPER_METHOD = "paper's method (no teacher)"


def reference_policy(who: str, obstacle_map: Any) -> Policy:
    """A fresh reference policy for one map (the teacher plans on that map)."""
    if who == "rule":
        return RulePolicy()
    if who not in ("geodesic", "explorer"):
        raise ValueError(f"unknown reference {who!r}; choose from {', '.join(REFERENCES)}")
    from colloidnav.common.baselines.explorer import explorer_for
    from colloidnav.common.baselines.teacher import FreeSpaceMDPCone, GeodesicPolicy

    cone = FreeSpaceMDPCone()
    return explorer_for(obstacle_map, cone) if who == "explorer" else GeodesicPolicy(
        obstacle_map, cone)


def _section(config: Any, name: str) -> dict[str, Any]:
    section = config.get(name) if isinstance(config, dict) else None
    return section if isinstance(section, dict) else {}


def training_setup(config: Any) -> dict[str, Any]:
    """What a checkpoint's run was trained on and how: its training maps and their weights,
    the teacher, its episode share, the large-margin weight, the proxy target it observed
    (runs from before env.proxy had the straight one) and the method's label."""
    actor, learner = _section(config, "actor"), _section(config, "learner")
    proxy = str(_section(config, "env").get("proxy", "straight") or "straight")
    teacher = str(actor.get("teacher", "none") or "none")
    margin_weight = float(learner.get("margin_weight", 0.0) or 0.0)
    maps = actor.get("maps")
    weights = actor.get("map_weights")
    setup: dict[str, Any] = {
        "maps": list(maps) if isinstance(maps, list | tuple) else None,
        "map_weights": list(weights) if isinstance(weights, list | tuple) else None,
        "teacher": teacher,
        # the cone a run's config recorded (runs before actor.teacher_cone record none)
        "teacher_cone": actor.get("teacher_cone") if teacher != "none" else None,
        "teacher_angle": actor.get("teacher_angle") if teacher != "none" else None,
        "teacher_beta": actor.get("teacher_beta") if teacher != "none" else None,
        "margin_weight": margin_weight,
        "proxy": proxy,
        "recorded": "teacher" in actor or "margin_weight" in learner,
    }
    setup["method"] = method_label(teacher, margin_weight, proxy)
    return setup


def method_label(teacher: str, margin_weight: float, proxy: str = "straight") -> str:
    """'with teacher (geodesic)' or "paper's method (no teacher)": without a teacher there
    are no labels, so the large-margin weight does nothing; ', seen proxy' where the agent
    observed the proxy planned on what it had seen (env.proxy=seen)."""
    suffix = "" if proxy == "straight" else f", {proxy} proxy"
    if teacher == "none":
        return PAPER_METHOD + suffix
    return f"with teacher ({teacher})" + ("" if margin_weight else ", no margin loss") + suffix


def describe_maps(setup: dict[str, Any]) -> str:
    """'FreeSpace 0.2, Procedural 0.5, ...' (or the maps alone, or 'not recorded')."""
    maps, weights = setup.get("maps"), setup.get("map_weights")
    if not maps:
        return "not recorded"
    if weights and len(weights) == len(maps):
        return ", ".join(f"{m} {float(w):g}" for m, w in zip(maps, weights, strict=True))
    return ", ".join(str(m) for m in maps)
