"""summary.json's headline numbers and report.md: our values beside the paper's, and a
"Where we fall short" list derived from the numbers alone."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from colloidnav.services.report import fig5_text, paper_check
from colloidnav.services.report.provenance import describe
from colloidnav.services.report.references import REFERENCE_LABELS, REFERENCES, describe_maps

PAPER = {
    "far_mode_vmax_tau": 0.75,
    "speed_free_vmax": 0.5,
    "speed_obstacles_vmax": 0.36,
    "d_c_vmax_tau": 0.4,
    "alpha_c_deg": 30.0,
    "msd_free": 2.0,
    "msd_obstacles_short": 1.7,
    "msd_obstacles_long": 2.0,
    "crossover_sparse_tau": 10.0,
    "crossover_dense_tau": 100.0,
}
RATIO_LIMIT = 1.2
SUCCESS_LIMIT = 0.95
BASELINE_SLACK = 0.9
"""A ratio below this says more about the MDP's discretisation than about the policy."""
SPEED_TOLERANCE = 0.2
"""Relative difference from the paper's fitted speed beyond which we say we differ."""


def headline(sections: dict[str, Any]) -> dict[str, Any]:
    """The top-level keys of summary.json, from the sections' own summaries."""
    out: dict[str, Any] = {}
    lt = sections.get("length_time") or {}
    out["T_ratio_drl_mdp"] = {e["map"]: e["T_ratio"] for e in lt.values() if "T_ratio" in e}
    out["L_s"] = {e["map"]: e["L_s"] for e in lt.values()}
    out["T_ratio_reference_mdp"] = {
        e["map"]: {REFERENCE_LABELS[who]: e[f"T_ratio_{who}"] for who in REFERENCES
                   if f"T_ratio_{who}" in e}
        for e in lt.values() if "T_ratio" in e}
    out["speed_L_over_T_vmax"] = {
        e["map"]: {who: e.get(f"speed_{who}_vmax") for who in ("policy", "mdp", *REFERENCES)}
        for e in lt.values()}
    sc = sections.get("success") or {}
    success = sc.get("maps", {})
    out["success_rate_reference"] = {
        ref["label"]: {k: v["success_rate"] for k, v in ref["maps"].items()}
        for ref in (sc.get("references") or {}).values()}
    if sc.get("baseline"):
        out["success_rate_baseline"] = {
            "label": sc["baseline"]["label"], "method": sc["baseline"].get("method"),
            "maps": {k: v["success_rate"] for k, v in sc["baseline"]["maps"].items()}}
    out["success_rate"] = {
        k: v["success_rate"] for k, v in success.items() if not v.get("seen_in_training")}
    out["success_rate_training_maps"] = {
        k: v["success_rate"] for k, v in success.items() if v.get("seen_in_training")}
    ceiling = (sections.get("mdp_ceiling") or {}).get("maps", {})
    out["success_beside_mdp"] = ceiling
    traps = (sections.get("trap_size") or {}).get("kinds", {})
    out["success_by_trap_size"] = {
        kind: {f"{lo:g}-{hi:g}": rate for lo, hi, rate in
               zip(e["size_lo"], e["size_hi"], e["success"], strict=True)}
        for kind, e in traps.items()}
    msd = sections.get("msd") or {}
    keys = ("short", "long", "crossover_tau", "drift_speed_vmax", "equal_terms_tau")
    out["msd_exponents"] = {k: {x: v.get(x) for x in keys} for k, v in msd.items()
                            if isinstance(v, dict) and "crossover_tau" in v}
    out["msd_exponents_rule"] = {k: {x: v.get(x) for x in keys}
                                 for k, v in (msd.get("rule") or {}).items()}
    cover = sections.get("msd_cover") or {}
    if cover.get("policy"):
        out["msd_crossover_by_cover"] = {
            who: {f"{e['cover']:.2f}": e["crossover_tau"] for e in cover[who]}
            for who in ("policy", "rule")}
    disp = sections.get("displacements") or {}
    out["far_mode_vmax_tau"] = {k: v["far_mode_vmax_tau"] for k, v in disp.items()}
    out["far_mode_vmax_tau_rule"] = {k: (v.get("rule") or {}).get("far_mode_vmax_tau")
                                     for k, v in disp.items()}
    rule = sections.get("rule_fit")
    if rule:
        out["rule_fit"] = {k: rule[k] for k in ("d_c_a", "d_c_vmax_tau", "alpha_c_deg",
                                                "agreement", "paper_rule_agreement")}
        out["rule_fit_of_references"] = {k: rule[k] for k in ("rule", "geodesic") if k in rule}
    return out


def _fmt(v: Any, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def _pct(v: Any) -> str:
    return "n/a" if v is None else f"{100 * v:.1f}%"


def shortfalls(summary: dict[str, Any]) -> list[str]:
    """Plain statements of where our numbers miss the paper's or the project's targets."""
    out: list[str] = []
    sections = summary["sections"]
    if summary["policy"] != "drl":
        out.append(f"These figures show the {summary['policy']} reference policy, not a "
                   "trained agent; they test the pipeline and the baseline, not learning.")
    for name, err in summary.get("errors", {}).items():
        out.append(f"The {name} step failed ({err}); its figure and numbers are missing.")
    for name, ratios in summary["T_ratio_drl_mdp"].items():
        ls = summary["L_s"][name]
        bad = [f"{length:.0f} a ({r:.2f})" for length, r in zip(ls, ratios, strict=True)
               if r > RATIO_LIMIT]
        if bad:
            out.append(f"<T>/<T>_MDP exceeds {RATIO_LIMIT} on {name} at L_s = "
                       + ", ".join(bad) + ".")
        explorer = summary.get("T_ratio_reference_mdp", {}).get(name, {}).get(
            REFERENCE_LABELS["explorer"], [])
        over = [f"{length:.0f} a ({r:.2f})" for length, r in zip(ls, explorer, strict=False)
                if r > RATIO_LIMIT]
        if bad and over:
            out.append(f"The explorer, which remembers all it has seen, also exceeds "
                       f"{RATIO_LIMIT} on {name} at L_s = " + ", ".join(over) + ": there the "
                       "map beyond the view costs more than memory can win back.")
    for name, ratios in summary["T_ratio_drl_mdp"].items():
        ls = summary["L_s"][name]
        low = [f"{length:.0f} a ({r:.2f})" for length, r in zip(ls, ratios, strict=True)
               if r < BASELINE_SLACK]
        if low:
            out.append(f"On {name} the MDP baseline is beaten by more than "
                       f"{1 - BASELINE_SLACK:.0%} at L_s = " + ", ".join(low) + ": the "
                       "discretised MDP is not optimal in the continuous simulator there: the "
                       "ratio reflects the MDP's model error, not an advantage of the policy.")
    lt = sections.get("length_time") or {}
    for entry in lt.values():
        ls = entry["L_s"]
        want = summary["wanted_L_s"]
        missing = [w for w in want if not any(abs(w - x) <= 2.5 for x in ls)]
        if missing:
            out.append(f"{entry['map']} offers no start at L_s = "
                       + ", ".join(f"{w:.0f}" for w in missing) + " a (within 2.5 a).")
        for who in ("policy", "mdp"):
            res = entry.get(who)
            if res and min(res["success"], default=1.0) < 1.0:
                worst = min(res["success"])
                out.append(f"On {entry['map']}, {'the MDP' if who == 'mdp' else 'the policy'} "
                           f"does not always arrive within the cap (worst L_s: {worst:.0%}); "
                           "<T> counts those runs as the cap.")
    if "length_time" in sections and not summary["T_ratio_drl_mdp"]:
        out.append("The MDP baseline was skipped (--skip-mdp): no <T>/<T>_MDP ratios.")
    for name, rate in summary["success_rate"].items():
        if rate < SUCCESS_LIMIT:
            out.append(f"Greedy success on {name} is {rate:.1%} (< {SUCCESS_LIMIT:.0%}).")
    rates = {**summary["success_rate"], **summary.get("success_rate_training_maps", {})}
    by_rule = summary.get("success_rate_reference", {}).get(REFERENCE_LABELS["rule"], {})
    worse = [f"{k} ({rate:.1%} vs {by_rule[k]:.1%})" for k, rate in rates.items()
             if summary["policy"] == "drl" and by_rule.get(k, 0) > 0 and rate <= by_rule[k]]
    if worse:
        out.append("The agent does not beat the straight-line rule of Eq. 3, which sees "
                   "neither image nor map, on " + ", ".join(worse) + ".")
    base = summary.get("success_rate_baseline") or {}
    better = [f"{k} ({rate:.1%} vs {rates[k]:.1%})" for k, rate in base.get("maps", {}).items()
              if k in rates and rate > rates[k]]
    if better:
        out.append(f"The baseline agent, {base.get('method') or 'method not recorded'}, "
                   "beats the evaluated one on "
                   + ", ".join(better) + ".")
    for name, v in summary.get("success_beside_mdp", {}).items():
        if v["mdp"] - v["policy"] > 0.05:
            out.append(f"On {v['tasks']} tasks of {name} the MDP (whole map known) arrives in "
                       f"{v['mdp']:.0%} and the agent in {v['policy']:.0%}.")
    for name, mode in summary["far_mode_vmax_tau"].items():
        if mode is None:
            out.append(f"No far mode of the displacement at t = tau on {name}.")
        elif abs(mode - PAPER["far_mode_vmax_tau"]) > 0.15:
            by_rule = summary.get("far_mode_vmax_tau_rule", {}).get(name)
            out.append(f"The far mode on {name} is {mode:.2f} vmax tau (paper ~0.75"
                       + (f"; the paper's rule here {by_rule:.2f}" if by_rule else "") + ").")
    for name, sp in summary["speed_L_over_T_vmax"].items():
        paper = PAPER["speed_free_vmax" if name == "FreeSpace" else "speed_obstacles_vmax"]
        v = sp.get("policy")
        if v is not None and abs(v - paper) > SPEED_TOLERANCE * paper:
            by_rule = sp.get("rule")
            out.append(f"<L>/<T> on {name} is {v:.2f} vmax (paper ~{paper}"
                       + (f"; the paper's rule here {by_rule:.2f}" if by_rule else "") + ").")
    for name, e in summary["msd_exponents"].items():
        long, short = e.get("long"), e.get("short")
        if long is not None and long < 1.8:
            out.append(f"The long-time MSD exponent on {name} is {long:.2f} (paper ~2).")
        if name == "FreeSpace" and short is not None and short < 1.8:
            by_rule = summary.get("msd_exponents_rule", {}).get(name, {}).get("short")
            out.append(f"The short-time MSD exponent in free space is {short:.2f} (paper ~2"
                       + (f"; the paper's rule here {by_rule:.2f}" if by_rule else "") + ").")
    rule = summary.get("rule_fit")
    if rule:
        if abs(rule["d_c_vmax_tau"] - PAPER["d_c_vmax_tau"]) > 0.15:
            out.append(f"The fitted d_c is {rule['d_c_vmax_tau']:.2f} vmax tau (paper ~0.4).")
        if abs(rule["alpha_c_deg"] - PAPER["alpha_c_deg"]) > 10:
            own = summary.get("rule_fit_of_references", {}).get("rule", {}).get("alpha_c_deg")
            out.append(f"The fitted alpha_c is {rule['alpha_c_deg']:.0f} degrees (paper ~30"
                       + (f"; the same fit to the paper's rule returns {own:.0f}" if own else "")
                       + ").")
    rep = sections.get("representation") or {}
    if "skipped" in rep:
        out.append(f"Fig. 5 is not drawn: {rep['skipped']}.")
    out += fig5_text.shortfall(rep.get("value_field") or {})
    return out


def _table(header: list[str], rows: list[list[Any]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_fmt(c) if not isinstance(c, str) else c for c in r) + " |"
              for r in rows]
    return [*lines, ""]


def _figure(lines: list[str], out: Path, name: str, caption: str) -> None:
    if (out / name).exists():
        lines += [f"![{caption}]({name})", ""]


def _training_lines(summary: dict[str, Any]) -> list[str]:
    """What the evaluated run (and the baseline) was trained on, from its checkpoint."""
    lines = ["## Training distribution and method", ""]
    setup = summary.get("training")
    if not setup:
        lines += [f"None: `{summary['policy']}` is a reference policy, not a trained run.", ""]
    else:
        lines += _setup_table(setup, "evaluated run", summary.get("provenance"))
    base = summary.get("baseline")
    if base and base.get("training"):
        lines += _setup_table(base["training"], "baseline", base.get("provenance"))
    return lines


def _setup_table(setup: dict[str, Any], who: str,
                 source: dict[str, Any] | None = None) -> list[str]:
    note = "" if setup.get("recorded") else (" (the checkpoint's config names no teacher or "
                                             "margin: an older run, the paper's method)")
    teacher = setup["teacher"]
    if teacher != "none" and setup.get("teacher_cone") not in (None, "fixed"):
        teacher += f" (cone {setup['teacher_cone']})"
    elif teacher != "none" and setup.get("teacher_angle") is not None:
        teacher += f" (cone {_fmt(setup['teacher_angle'], 0)} degrees)"
    lines = [f"**{who}**: {setup['method']}{note}", ""]
    if source:
        lines += [f"From {describe(source)}.", ""]
    return lines + _table(["actor.maps (map_weights)", "teacher", "teacher_beta",
                           "margin_weight"],
                          [[describe_maps(setup), teacher,
                            _fmt(setup.get("teacher_beta")) if setup["teacher"] != "none"
                            else "-", _fmt(setup["margin_weight"])]])


def _success_beside(sc: dict[str, Any]) -> list[str]:
    """The success rates side by side: the agent, the baseline agent, the references."""
    columns = [(sc.get("label", "policy"), sc["maps"])]
    if sc.get("baseline"):
        columns.append((sc["baseline"]["label"], sc["baseline"]["maps"]))
    refs = sc.get("references") or {}
    columns += [(f"reference: {refs[w]['label']}", refs[w]["maps"]) for w in REFERENCES
                if w in refs]
    if len(columns) == 1:
        return []
    lines = ["Beside it on the same tasks: "
             + ("the baseline agent and " if sc.get("baseline") else "")
             + "the straight-line rule of Eq. 3 (true offset to the target, no image, no map) "
             "and the geodesic teacher (reads the whole map: a ceiling for a local view).", ""]
    return lines + _table(["map", *(label for label, _ in columns)],
                          [[k + (" (training map)" if v.get("seen_in_training") else ""),
                            *(_pct(maps[k]["success_rate"]) if k in maps else "n/a"
                              for _, maps in columns)]
                           for k, v in sc["maps"].items()])


def write_report(summary: dict[str, Any], out: Path) -> None:
    s = summary["sections"]
    source = summary.get("provenance")
    lines = ["# colloidnav evaluation report", "",
             f"Policy: **{summary['policy']}**"
             + (f" (run `{source['run']}`, checkpoint `{source['checkpoint']}`, commit "
                f"`{source['commit']}`)" if source else "")
             + f"; physics `{summary['physics']}`; seed {summary['seed']}; "
             f"{'quick sizes' if summary['quick'] else 'default sizes'}; "
             f"{summary['runtime_s']:.0f} s on one core.", "",
             "Produced by:", "", f"    {summary['command']}", ""]
    lines += _training_lines(summary)
    lines += paper_check.lines(summary)
    lines += ["## Where we fall short", "",
              "Each miss of a paper number is explained in 'Against the paper', above.", ""]
    falls = shortfalls(summary)
    lines += [f"- {x}" for x in falls] if falls else ["- Nowhere, by the checks below."]
    lines += ["", "Checks: <T>/<T>_MDP <= 1.2 at every L_s; success >= 95% per map; far mode "
              "within 0.15 of 0.75 vmax tau; <L>/<T> within 20% of the paper's; MSD exponents "
              ">= 1.8 where the paper has t^2; d_c within 0.15 vmax tau and alpha_c within 10 "
              "degrees of the paper's.", ""]

    if "trajectories" in s:
        lines += ["## Fig. 2a-d: trajectories", ""]
        lines += _table(["map", "L_s (a)", "reached", "T (tau)", "L (a)"],
                        [[k, v["L_s"], str(v["success"]), v["arrival_time_tau"],
                          v["path_length"]] for k, v in s["trajectories"].items()])
        _figure(lines, out, "fig2_trajectories.png", "Fig. 2a-d")
    if "displacements" in s:
        lines += ["## Fig. 2e-h: displacement distributions", ""]
        lines += _table(["map", "runs", "far mode at t = tau (vmax tau)", "rule (Eq. 3)",
                         "always ON, facing the target", "paper"],
                        [[k, v["runs"], v["far_mode_vmax_tau"],
                          (v.get("rule") or {}).get("far_mode_vmax_tau"),
                          (v.get("always_on_aligned") or {}).get("far_mode_vmax_tau"), "~0.75"]
                         for k, v in s["displacements"].items()])
        _figure(lines, out, "fig2_displacements.png", "Fig. 2e-h")
    if "length_time" in s:
        lines += ["## Fig. 3: path length and arrival time against L_s", ""]
        refs = "; ".join(f"{w} = {REFERENCE_LABELS[w]}" for w in REFERENCES)
        lines += [f"Reference policies on the same tasks ({refs}), with their <T>/<T>_MDP "
                  "where the MDP ran. Without a distance field (free space) the teacher "
                  "and the explorer steer by the straight line to the target. The explorer "
                  "knows only what its own view has shown it, so it is what an agent with the "
                  "same view and perfect memory could do; the teacher, with the whole map, "
                  "what no agent that sees 30 a can.", ""]
        for entry in s["length_time"].values():
            has_mdp = "mdp" in entry
            header = ["L_s (a)", "<L> (a)", "<T> (tau)", "success"]
            if has_mdp:
                header += ["<L>_MDP", "<T>_MDP", "MDP success", "<T>/<T>_MDP"]
            for who in REFERENCES:
                if who in entry:
                    header += [f"<T>_{who}", f"{who} success"]
                    if has_mdp:
                        header += [f"{who} <T>/<T>_MDP"]
            rows = []
            for i, length in enumerate(entry["L_s"]):
                p = entry["policy"]
                row = [length, p["L"][i], p["T"][i], _pct(p["success"][i])]
                if has_mdp:
                    m = entry["mdp"]
                    row += [m["L"][i], m["T"][i], _pct(m["success"][i]), entry["T_ratio"][i]]
                for who in REFERENCES:
                    if who in entry:
                        row += [entry[who]["T"][i], _pct(entry[who]["success"][i])]
                        if has_mdp:
                            row += [entry[f"T_ratio_{who}"][i]]
                rows.append(row)
            lines += [f"**{entry['map']}** (target {_fmt(entry['target'][0], 1)}, "
                      f"{_fmt(entry['target'][1], 1)})", ""]
            lines += _table(header, rows)
        paper_speed = {"FreeSpace": "~0.5"}
        lines += _table(["map", "<L>/<T> (vmax)", "MDP <L>/<T> (vmax)",
                         *(f"{w} <L>/<T> (vmax)" for w in REFERENCES),
                         "paper (DRL)"],
                        [[e["map"], e.get("speed_policy_vmax"), e.get("speed_mdp_vmax"),
                          *(e.get(f"speed_{w}_vmax") for w in REFERENCES),
                          paper_speed.get(e["map"], "~0.36")] for e in s["length_time"].values()])
        _figure(lines, out, "fig3_length_time.png", "Fig. 3")
        _figure(lines, out, "fig3_obstacle_runs.png", "Fig. 3, runs from each obstacle start")
    if "msd" in s:
        win = s["msd"]["windows_tau"]
        lines += ["## Fig. 4: MSD of directed transport", "",
                  f"Exponents fitted over t in [{win['short'][0]:g}, {win['short'][1]:g}] tau "
                  f"(short) and [{win['long'][0]:g}, {win['long'][1]:g}] tau (long); crossover: "
                  "the lag after which the local exponent stays >= 1.9, interpolated between "
                  "lags; 4 D_eff / v_d^2: where drift and spread are equal (Definitions, "
                  "above).", ""]
        paper_msd = {"FreeSpace": ("2", "2", "-"), "PeriodicSparse": ("1.7", "2", "~10"),
                     "PeriodicDense": ("1.7", "2", "~100")}
        rule = s["msd"].get("rule") or {}
        lines += _table(["map", "who", "short", "long", "crossover (tau)", "drift (vmax)",
                         "4 D_eff / v_d^2 (tau)", "paper short", "paper long",
                         "paper crossover (tau)"],
                        [[k, who, v["short"], v["long"], v["crossover_tau"],
                          v["drift_speed_vmax"], v.get("equal_terms_tau"),
                          *paper_msd.get(k, ("", "", ""))]
                         for who, group in (("agent", s["msd"]), ("rule", rule))
                         for k, v in group.items() if isinstance(v, dict) and "crossover_tau" in v])
        _figure(lines, out, "fig4_msd.png", "Fig. 4")
        _figure(lines, out, "fig4_cover.png", "Fig. 4 against obstacle cover")
    rep = s.get("representation")
    if rep and "skipped" not in rep:
        t, f = rep["tsne"], rep["value_field"]
        lines += ["## Fig. 5: learned representation and value field", ""]
        lines += _table(["quantity", "ours", "paper"],
                        [["states in the t-SNE", t["states"], "all admissible (1, 1, pi/8)"],
                         ["corr(V, distance to target)", t["corr_value_distance"],
                          "V falls with distance"],
                         ["grad V_XY descends the geodesic distance",
                          _pct(f["geodesic_agreement"]), "arrows circumvent obstacles"]])
        lines += fig5_text.tsne_lines(t)
        _figure(lines, out, "fig5_tsne.png", "Fig. 5a")
        lines += fig5_text.field_lines(f)
        _figure(lines, out, "fig5_value_field.png", "Fig. 5b")
    if "rule_fit" in s:
        r = s["rule_fit"]
        lines += ["## Free-space rule (Eq. 3) fitted to the policy", ""]
        lines += _table(["quantity", "ours", "paper"],
                        [["d_c (vmax tau)", r["d_c_vmax_tau"], "~0.4"],
                         ["d_c (a)", r["d_c_a"], "~8"],
                         ["alpha_c (degrees)", r["alpha_c_deg"], "~30"],
                         ["agreement of the fitted rule", _pct(r["agreement"]), ""],
                         ["agreement of the paper's rule", _pct(r["paper_rule_agreement"]), ""],
                         *([f"{label}: d_c (vmax tau), alpha_c (degrees)",
                            f"{_fmt(r[k]['d_c_vmax_tau'])}, {_fmt(r[k]['alpha_c_deg'], 0)}", ""]
                           for k, label in (("rule", "Eq. 3 fitted to the paper's rule"),
                                            ("geodesic", "Eq. 3 fitted to the geodesic "
                                             "teacher (free-space MDP cone)")) if k in r)])
        _figure(lines, out, "fig_rule.png", "free-space action map")
    if "success" in s:
        sc = s["success"]
        lines += [f"## Greedy success (start-target {sc['distance_range'][0]:g}-"
                  f"{sc['distance_range'][1]:g} a, cap {sc['max_steps']} steps)", ""]
        lines += [f"Evaluated: **{sc.get('label', summary['policy'])}**.", ""]
        lines += _table(["map", "episodes", "success", "mean T of successes (tau)", "<L> (a)"],
                        [[k + (" (training map)" if v.get("seen_in_training") else ""),
                          v["episodes"], _pct(v["success_rate"]), v["mean_arrival_time_tau"],
                          v["mean_path_length"]] for k, v in sc["maps"].items()])
        lines += _success_beside(sc)
        lines += ["The training maps are measured the same way: where they score no better "
                  "than the test maps, the shortfall is in learning, not in generalisation.", ""]
        _figure(lines, out, "fig_success_failures.png", "failed runs")
    if "trap_size" in s:
        ts = s["trap_size"]
        lines += ["## Success against trap size", "",
                  "Maps of one trap family at one size each (80 x 80 a, ~16% cover), tasks "
                  f"{ts['distance_range'][0]:g}-{ts['distance_range'][1]:g} a, cap "
                  f"{ts['max_steps']} steps. The agent sees {2 * ts['view_half_width']:g} a "
                  "across and has no memory: from the mouth of a pocket deeper than "
                  f"{ts['view_half_width']:g} a it cannot see the pocket's end.", ""]
        rows = []
        for kind, e in ts["kinds"].items():
            for lo, hi, rate, cover in zip(e["size_lo"], e["size_hi"], e["success"],
                                           e["cover"], strict=True):
                rows.append([kind, f"{lo:g}-{hi:g}", _pct(cover), _pct(rate)])
        lines += _table(["trap", "size (a)", "cover", "success"], rows)
        _figure(lines, out, "fig_trap_size.png", "success against trap size")
    mc = s.get("mdp_ceiling")
    if mc and "skipped" not in mc:
        lines += ["## Success beside the MDP on the same tasks", "",
                  "A few targets per map, starts "
                  f"{mc['distance_range'][0]:g}-{mc['distance_range'][1]:g} a away, cap "
                  f"{mc['max_steps']} steps. The MDP plans on the whole known map; the agent "
                  f"sees {mc.get('view_width', 30):g} a around itself.", ""]
        lines += _table(["map", "tasks", "agent", "MDP"],
                        [[k, v["tasks"], _pct(v["policy"]), _pct(v["mdp"])]
                         for k, v in mc["maps"].items()])
    tr = s.get("training")
    if tr and "skipped" not in tr:
        lines += ["## Training curve", "",
                  f"{tr['evaluations']} evaluations; {tr['env_steps']} env steps, "
                  f"{tr['updates']} updates at the last.", ""]
        _figure(lines, out, "fig_training.png", "training curve")
    lines += ["## Cost", ""]
    lines += _table(["step", "seconds"],
                    [[k, v] for k, v in summary["section_seconds"].items()])
    (out / "report.md").write_text("\n".join(lines))
