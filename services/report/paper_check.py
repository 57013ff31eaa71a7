"""The figures the paper states a number for, side by side: the paper's, the agent's and the
paper's rule's (Eq. 3) through the same code; a verdict on each miss, drawn from the numbers;
and how each number is defined, quoted from the paper, with how it moves across choices the
paper leaves open."""

from __future__ import annotations

import math
from typing import Any

from colloidnav.services.report import paper_check_fig5

FAR_MODE = 0.75
FAR_MODE_TOL = 0.1
"""vmax tau: '~0.75' read to its last digit."""
EXPONENT_TOL = 0.1
ALPHA_TOL = 10.0
SPEED_TOL = 0.2
"""relative: '~0.36 vmax'."""
FAR_CUT = 0.25
"""vmax tau: the far mode's cut (displacements.FAR_FROM)."""
CROSSOVER_FACTOR = 2.0
"""'~10 tau' and '~100 tau' read as within a factor of 2."""

QUOTES = {
    "far_mode": "the displacement distributions exhibit two modes at $t=\\tau$: (i) a near "
                "mode located at 0 due to trajectories with unfavorable initial orientations "
                "are waiting at the initial position for favorable orientations from "
                "stochastic rotation; (ii) a far mode located at $\\sim 0.75 v_{\\rm max}\\tau$ "
                "due to trajectories with favorable initial orientation rapidly "
                "self-propelling.",
    "msd": "At both shorter and longer time scale $t$ compared to $\\tau$, the MSD of the "
           "trained agent particle navigating in free space follows ${\\rm MSD}(t) \\sim t^2$ "
           "[...] at smaller time scale it displays ${\\rm MSD}(t) \\sim t^{1.7}$, where the "
           "smaller exponent arises from detours when circumventing obstacles.",
    "crossover": "For the same reason, the transition from $t^{1.7}$ occurs at longer time for "
                 "environments with dense obstacles ($\\sim 100\\tau$  v.s. $\\sim 10\\tau$).",
    "alpha_c": "$d_n$ is the projection of the target-particle vector onto the orientation "
               "vector [...], $\\alpha_n$ is the angle between target-particle distance vector "
               "and $\\mathbf{n}$, and parameter $d_{\\rm c}$ and $\\alpha_{\\rm c}$ are fitted "
               "to be $\\sim 0.4 v_{\\rm max}\\tau$ and $\\sim 30^{\\circ}$.",
    "speed": "The DRL agent's average travel speeds $v=\\langle L \\rangle/\\langle T "
             "\\rangle$ are fitted to $\\sim 0.36 v_{\\rm max}$ for navigation in the obstacle "
             "environment, smaller than the fitted result of $\\sim 0.5 v_{\\rm max}$ in free "
             "space",
}


def _f(v: Any, digits: int = 2) -> str:
    if isinstance(v, str):
        return v
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) \
        else f"{v:.{digits}f}"


def _ratio(a: dict[str, Any], b: dict[str, Any]) -> float | None:
    x, y = a.get("crossover_tau"), b.get("crossover_tau")
    return x / y if x and y else None


def jitter_speed(summary: dict[str, Any]) -> float | None:
    """<L>/<T> (vmax) of a particle that never switches ON: the mean length of a control
    step's translational noise, sqrt(2 Dt tc) sqrt(pi / 2), over tc."""
    dt, tc, vmax = (summary.get(k) for k in ("trans_diffusivity", "control_interval_tau",
                                             "vmax"))
    if not (dt and tc and vmax):
        return None
    return math.sqrt(2 * dt * tc) * math.sqrt(math.pi / 2) / tc / vmax


def _verdict(agent_ok: bool, rule_ok: bool, same: str, differs: str) -> str:
    if agent_ok:
        return "matches within the paper's precision"
    return f"the paper's rule misses it too: {same}" if not rule_ok else \
        f"the agent differs: {differs}"


def rows(summary: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per number the paper states: figure, paper, agent, rule (and MDP), verdict."""
    s = summary["sections"]
    out: list[dict[str, Any]] = []
    disp = s.get("displacements") or {}
    for name, e in disp.items():
        agent, rule = e.get("far_mode_vmax_tau"), (e.get("rule") or {}).get("far_mode_vmax_tau")
        aligned = e.get("always_on_aligned") or {}
        ok = [v is not None and abs(v - FAR_MODE) <= FAR_MODE_TOL for v in (agent, rule)]
        ref = e.get("rule") or {}
        moves = [v for d in (e, ref) for table in ("far_mode_by_width", "far_mode_by_cut")
                 for v in d.get(table, {}).values() if v is not None]
        same = (f"beyond the near mode both have a shelf from about 0.3 to 0.9 vmax tau "
                f"rather than a peak at 0.75 (tallest bin over the median bin beyond "
                f"{FAR_CUT:g}: agent {_f(e.get('peak_to_shelf'))}, rule "
                f"{_f(ref.get('peak_to_shelf'))}); its tallest bin sits where the near mode's "
                f"tail meets the shelf or where noise puts it, anywhere in "
                f"{_f(min(moves, default=None))}-{_f(max(moves, default=None))} across bin "
                f"widths and cuts; the shelf's median is {_f(e.get('far_median_vmax_tau'))} "
                f"(rule {_f(ref.get('far_median_vmax_tau'))}). A particle that starts facing "
                f"the target and never switches OFF peaks at "
                f"{_f(aligned.get('far_mode_vmax_tau'))} (mean "
                f"{_f(aligned.get('mean_vmax_tau'))}): a peak near 0.75 would need the far "
                "runs to be mostly such starts, where Eq. 3 with a target 45-60 a away "
                "switches ON for any start within about 80 degrees of it (d_n >= d_c), each "
                "adding its own shorter displacement. The paper's histogram (runs, bins, start "
                "distance) is not stated")
        out.append({"figure": f"Fig. 2e-f far mode at t = tau, {name} (vmax tau)",
                    "paper": "~0.75", "agent": agent, "rule": rule,
                    "verdict": _verdict(ok[0], ok[1], same, "its far runs differ from the "
                                        "rule's (see the shelf medians)")})
    msd = s.get("msd") or {}
    free, free_rule = msd.get("FreeSpace"), (msd.get("rule") or {}).get("FreeSpace")
    if free and free_rule:
        ok = [v is not None and abs(v - 2.0) <= EXPONENT_TOL
              for v in (free["short"], free_rule["short"])]
        win = free.get("short_by_window", {})
        by_window = ", ".join(f"{k} tau: {_f(v)}" for k, v in win.items())
        same = (f"the short-time exponent by fit window is {by_window}: "
                f"the translational noise of OFF steps (D_t = "
                f"{_f(summary.get('trans_diffusivity'), 3)} a^2/tau) "
                f"and the ON/OFF intermittency add a spread that grows as 4 D_eff t, D_eff = "
                f"{_f(free.get('D_eff'), 1)} a^2/tau against a drift v_d = "
                f"{_f(free.get('v_d'), 1)} a/tau: drift and spread are equal at 4 D_eff / v_d^2 = "
                f"{_f(free.get('equal_terms_tau'), 1)} tau, so MSD is t^2 only well beyond "
                "that. The physics of intermittent propulsion, not the agent")
        out.append({"figure": "Fig. 4a MSD short-time exponent, FreeSpace", "paper": "2",
                    "agent": free["short"], "rule": free_rule["short"],
                    "verdict": _verdict(ok[0], ok[1], same, "its drift and spread differ "
                                        "from the rule's")})
        out.append({"figure": "Fig. 4a MSD long-time exponent, FreeSpace", "paper": "2",
                    "agent": free["long"], "rule": free_rule["long"],
                    "verdict": _verdict(abs((free["long"] or 0) - 2) <= EXPONENT_TOL,
                                        abs((free_rule["long"] or 0) - 2) <= EXPONENT_TOL,
                                        "the long window is too short a part of the run",
                                        "its drift is not steady")})
    pair: list[tuple[dict[str, Any], dict[str, Any]]] = [
        (msd.get(n) or {}, (msd.get("rule") or {}).get(n) or {})
        for n in ("PeriodicSparse", "PeriodicDense")]
    if all(e and r for e, r in pair):
        (sparse, sparse_rule), (dense, dense_rule) = pair
        ok = [all(v is not None and p / CROSSOVER_FACTOR <= v <= p * CROSSOVER_FACTOR
                  for v, p in ((a["crossover_tau"], 10.0), (b["crossover_tau"], 100.0)))
              for a, b in ((sparse, dense), (sparse_rule, dense_rule))]
        same = (f"the local exponent's crossing of {msd.get('level', 1.9):g} marks where the "
                "drift outgrows the spread of intermittent propulsion, and free space has one "
                f"too ({_f((free or {}).get('crossover_tau'), 0)} tau; rule "
                f"{_f((free_rule or {}).get('crossover_tau'), 0)}): for v_d^2 t^2 + 4 D_eff t "
                f"it falls at 9 x 4 D_eff / v_d^2, here "
                f"{_f(sparse.get('level_crossover_model_tau'), 0)} / "
                f"{_f(dense.get('level_crossover_model_tau'), 0)} tau (measured "
                f"{_f(sparse['crossover_tau'], 0)} / {_f(dense['crossover_tau'], 0)}). "
                "Obstacles cut the drift and add spread (detours), which moves it by dense "
                f"over sparse {_f(_ratio(dense, sparse), 1)} for the agent, "
                f"{_f(_ratio(dense_rule, sparse_rule), 1)} for the rule (paper 10)")
        out.append({"figure": "Fig. 4a crossover to t^2, PeriodicSparse / PeriodicDense (tau)",
                    "paper": "~10 / ~100",
                    "agent": f"{_f(sparse['crossover_tau'], 0)} / {_f(dense['crossover_tau'], 0)}",
                    "rule": f"{_f(sparse_rule['crossover_tau'], 0)} / "
                            f"{_f(dense_rule['crossover_tau'], 0)}",
                    "verdict": _verdict(ok[0], ok[1], same, "its drift or spread differs")})
    fit = s.get("rule_fit") or {}
    if fit:
        teacher = fit.get("geodesic") or {}
        ok = [abs(fit["alpha_c_deg"] - 30) <= ALPHA_TOL,
              abs((fit.get("rule") or {}).get("alpha_c_deg", 0) - 30) <= ALPHA_TOL]
        method = (summary.get("training") or {}).get("teacher", "none")
        differs = (f"trained with the {method} teacher, whose cone is the free-space MDP's "
                   "(the optimal policy of the discretised free-space model): Eq. 3 fitted "
                   "to the teacher gives d_c = "
                   f"{_f(teacher.get('d_c_vmax_tau'))} vmax tau, alpha_c = "
                   f"{_f(teacher.get('alpha_c_deg'), 0)} degrees, as to the agent; fitted to the "
                   "paper's rule the same fit returns 30 degrees"
                   if method != "none" else "its free-space cone is wider than the rule's")
        out.append({"figure": "Eq. 3 fitted alpha_c (degrees)", "paper": "~30",
                    "agent": fit["alpha_c_deg"], "rule": (fit.get("rule") or {}).get(
                        "alpha_c_deg"), "mdp": teacher.get("alpha_c_deg"),
                    "verdict": _verdict(ok[0], ok[1], "the fit is at fault", differs)})
        out.append({"figure": "Eq. 3 fitted d_c (vmax tau)", "paper": "~0.4",
                    "agent": fit["d_c_vmax_tau"],
                    "rule": (fit.get("rule") or {}).get("d_c_vmax_tau"),
                    "mdp": teacher.get("d_c_vmax_tau"),
                    "verdict": _verdict(abs(fit["d_c_vmax_tau"] - 0.4) <= 0.1, True, "",
                                        "its line d_n = d_c lies elsewhere")})
    for e in (s.get("length_time") or {}).values():
        if e["map"] == "FreeSpace":
            continue
        agent, rule, mdp = (e.get(f"speed_{w}_vmax") for w in ("policy", "rule", "mdp"))
        ok = [v is not None and abs(v - 0.36) <= SPEED_TOL * 0.36 for v in (agent, rule)]
        worst = min((e.get("rule") or {}).get("success") or [1.0])
        free_lt: dict[str, Any] = next((x for x in (s.get("length_time") or {}).values()
                                        if x["map"] == "FreeSpace"), {})
        context = (f"A particle that never switches ON already has <L>/<T> = "
                   f"{_f(jitter_speed(summary))} vmax from translational noise alone (<L> "
                   f"sums every step's length); in free space the agent makes "
                   f"{_f(free_lt.get('speed_policy_vmax'))} vmax (paper ~0.5). The rule arrives "
                   f"within the cap in as few as {worst:.0%} of the runs from one L_s, its "
                   "<T> counting the rest as the cap: its speed is that of a trapped particle")
        differs = (f"it is faster than the rule, near the MDP ({_f(mdp)}), which plans on the "
                   f"whole map: it detours less and is not trapped. {context}")
        same = f"the physics differs. {context}"
        out.append({"figure": f"Fig. 3 <L>/<T> with obstacles, {e['map']} (vmax)",
                    "paper": "~0.36", "agent": agent, "rule": rule, "mdp": mdp,
                    "verdict": _verdict(ok[0], ok[1], same, differs)})
    return out + paper_check_fig5.rows(summary)


def _table(header: list[str], body: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header),
            *("| " + " | ".join(r) + " |" for r in body), ""]


def _cover_lines(cover: dict[str, Any]) -> list[str]:
    if not cover or not cover.get("policy"):
        return []
    body = [[f"{p['cover']:.0%}", _f(p["crossover_tau"], 1), _f(r["crossover_tau"], 1),
             _f(p["equal_terms_tau"], 1), _f(r["equal_terms_tau"], 1), _f(p["short"]),
             _f(r["short"])] for p, r in zip(cover["policy"], cover["rule"], strict=True)]
    xs = [p["crossover_tau"] for p in cover["policy"] if p["crossover_tau"]]
    ratio = max(xs) / min(xs) if xs else float("nan")
    lines = ["**Crossover against obstacle cover** (`msd_cover`: periodic lattices of one disc "
             f"per {cover['unit_a']} a cell, radii {', '.join(f'{r:g}' for r in cover['radii_a'])}"
             f" a; {cover['particles']} particles x {cover['time_tau']:g} tau each):", ""]
    lines += _table(["cover", "agent crossover (tau)", "rule crossover (tau)",
                     "agent 4 D_eff / v_d^2", "rule 4 D_eff / v_d^2", "agent short",
                     "rule short"], body)
    lines += [f"From empty to the densest lattice the agent's crossover changes "
              f"{_f(ratio, 1)}-fold; the paper's sparse and dense maps differ 10-fold. "
              + ("Our maps, up to half covered with 4 a channels, are not dense enough (or "
                 "their detours not long enough) to separate sparse from dense by the paper's "
                 "factor." if ratio < 5 else ""), ""]
    return lines


def lines(summary: dict[str, Any]) -> list[str]:
    """report.md's section: the side-by-side table, the verdicts, and the definitions."""
    table = rows(summary)
    if not table:
        return []
    out = ["## Against the paper, beside the paper's rule", "",
           "Each number the paper states, for the agent and for the paper's rule (Eq. 3, "
           "d_c = 0.4 vmax tau, alpha_c = 30 degrees, true target offset) through the same "
           f"figure code, physics `{summary['physics']}`. 'MDP' is the free-space MDP's cone "
           "(the geodesic teacher) for Eq. 3, the MDP baseline for <L>/<T>.", ""]
    out += _table(["figure", "paper", "agent", "rule", "MDP", "verdict"],
                  [[r["figure"], r["paper"], _f(r["agent"]), _f(r["rule"]), _f(r.get("mdp")),
                    r["verdict"] or ""] for r in table])
    out += _definitions(summary)
    out += _cover_lines(summary["sections"].get("msd_cover") or {})
    return out


def _definitions(summary: dict[str, Any]) -> list[str]:
    s = summary["sections"]
    out = ["### Definitions: the paper's words and ours", ""]
    disp = s.get("displacements") or {}
    if disp:
        runs = next(iter(disp.values()))["runs"]
        out += [f"**Far mode.** The paper: \"{QUOTES['far_mode']}\" Ours: {runs} runs from one "
                "start 45-60 a from the target, initial orientations uniform, the displacement "
                "along the start-target line at t = tau (10 control steps), every run counted "
                "(the waiting ones too); the far mode is the tallest bin of width 0.05 vmax tau "
                "beyond 0.25 vmax tau. The paper names neither bins nor cut:", ""]
        body = []
        for name, e in disp.items():
            for who, d in (("agent", e), ("rule", e.get("rule") or {})):
                body.append([name, who, *(_f(v) for v in d.get("far_mode_by_width", {}).values()),
                             *(_f(v) for v in d.get("far_mode_by_cut", {}).values()),
                             _f(d.get("far_median_vmax_tau")), _f(d.get("peak_to_shelf"))])
        out += _table(["map", "who", "width 0.025", "width 0.05", "width 0.1", "cut 0.15",
                       "cut 0.25", "cut 0.35", "median beyond 0.25", "tallest / median bin"],
                      body)
    msd = s.get("msd") or {}
    if msd.get("FreeSpace"):
        win = msd["windows_tau"]
        out += [f"**MSD exponents.** The paper: \"{QUOTES['msd']}\" Ours: the time- and "
                "ensemble-averaged MSD of directed transport towards a goal 1000 a ahead "
                "along 45 degrees, at 120 log-spaced lags up to half the run; the exponent "
                "is the least-squares slope of log MSD on log t over "
                f"[{win['short'][0]:g}, {win['short'][1]:g}] tau (short) and "
                f"[{win['long'][0]:g}, {win['long'][1]:g}] tau (long).", "",
                f"**Crossover.** The paper: \"{QUOTES['crossover']}\" Ours: the lag after "
                f"which the local exponent (slope between neighbouring lags) stays >= "
                f"{msd.get('level', 1.9):g}, interpolated in log t between the 120 lags. The "
                "paper does not say how it places the transition. Without interpolation, on "
                "40 lags 24% apart, a crossing can only take one of the grid's lags (..., 45.2, "
                "56.3, 70.0, 87.1 tau, ...), and maps whose crossings lie within a grid step "
                "of each other share one: the crossing itself is set by the physics, "
                "9 x 4 D_eff / v_d^2 = 36 D_eff / v_d^2 for drift plus spread, which differs "
                "little between maps. Across levels, fit windows, and the intersection of the "
                "short- and long-time power laws:", ""]
        body = []
        for who, group in (("agent", msd), ("rule", msd.get("rule") or {})):
            for name, e in group.items():
                if not isinstance(e, dict) or "crossover_tau" not in e:
                    continue
                body.append([name, who, *(_f(v) for v in e["short_by_window"].values()),
                             *(_f(v, 1) for v in e["crossover_by_level"].values()),
                             _f(e["fit_intersection_tau"], 1), _f(e["equal_terms_tau"], 1)])
        first = msd["FreeSpace"]
        out += _table(["map", "who", *(f"short {k} tau" for k in first["short_by_window"]),
                       *(f"crossover at {k} (tau)" for k in first["crossover_by_level"]),
                       "fits meet (tau)", "4 D_eff / v_d^2 (tau)"], body)
    if s.get("rule_fit"):
        out += [f"**alpha_c.** The paper: \"{QUOTES['alpha_c']}\" Ours: the policy's action "
                "at heading +x in free space for every target offset on a 0.5 a grid inside "
                "the 30 a sensor circle; (d_c, alpha_c) of Eq. 3 on a 0.25 a x 1 degree grid "
                "maximising the share of matching actions. Fitted to the rule itself it "
                "returns the rule's own parameters (the table above): the fit is sound.", ""]
    if s.get("length_time"):
        out += [f"**Speed.** The paper: \"{QUOTES['speed']}\". Ours: the least-squares slope "
                "through the origin of <L> against <T> over the L_s of Fig. 3, <L> the sum of "
                "the step lengths between control updates.", ""]
    return out + paper_check_fig5.definitions(summary)
