"""`colloidnav report`: every figure builder on a tiny run, and builders' numbers on cases
with known answers."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from colloidnav.common.agent.policy import QNetworkPolicy
from colloidnav.common.baselines.policies import AlwaysOnPolicy, RulePolicy
from colloidnav.common.params import PhysicsParams
from colloidnav.common.sim.maps import ObstacleMap
from colloidnav.services.cli import main
from colloidnav.services.report import displacements, msd, rule_fit, training
from colloidnav.services.report.references import PAPER_METHOD, REFERENCE_LABELS, training_setup
from colloidnav.services.report.report import shortfalls

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
PARAMS = PhysicsParams()
FIGURES = ("fig2_trajectories.png", "fig2_displacements.png", "fig3_length_time.png",
           "fig3_obstacle_runs.png",
           "fig4_msd.png", "fig4_cover.png", "fig5_tsne.png", "fig5_value_field.png",
           "fig_rule.png",
           "fig_training.png", "fig_trap_size.png", "fig_success_failures.png")


TEACHER_CONFIG = {
    "env": {"physics": "default"},
    "actor": {"maps": ["FreeSpace", "Procedural", "TrainA", "TrainB"],
              "map_weights": [0.2, 0.5, 0.15, 0.15], "teacher": "geodesic",
              "teacher_beta": 0.5},
    "learner": {"margin_weight": 1.0},
}
PAPER_CONFIG = {
    "env": {"physics": "default"},
    "actor": {"maps": ["FreeSpace", "TrainA", "TrainB"], "map_weights": [0.3, 0.35, 0.35],
              "teacher": "none", "teacher_beta": 0.5},
    "learner": {"margin_weight": 0.0},
}


MACHINE_PATH = re.compile(r"(?<![\w.<>])/(?:[\w.-]+/)*[\w.-]+")
"""An absolute path in a text: '/work/runs/x', '/tmp/out' (not '<T>/<T>_MDP' or 'a / b')."""


def _machine_paths(value: object) -> list[str]:
    """Every absolute path a summary names, in its keys, values or words of its values."""
    if isinstance(value, dict):
        return [p for k, v in value.items() for p in _machine_paths(k) + _machine_paths(v)]
    if isinstance(value, list):
        return [p for v in value for p in _machine_paths(v)]
    return MACHINE_PATH.findall(value) if isinstance(value, str) else []


def _assert_no_machine_path(out: Path, *roots: Path) -> None:
    """summary.json and report.md in `out` name no absolute path, the test's folders least."""
    summary = json.loads((out / "summary.json").read_text())
    report = (out / "report.md").read_text()
    assert _machine_paths(summary) == []
    assert MACHINE_PATH.findall(report) == []
    for root in (out, *roots):
        assert str(root.resolve()) not in json.dumps(summary) + report


def test_the_path_check_finds_absolute_paths_and_nothing_else():
    assert _machine_paths({"command": "colloidnav report --run /work/runs/a --out docs/r",
                           "x": ["(checkpoint `/tmp/x/ckpt.pt`)"]}) == [
        "/work/runs/a", "/tmp/x/ckpt.pt"]
    assert _machine_paths(["<T>/<T>_MDP", "Free / Rect", "runs/a/checkpoints/c.pt",
                           "vmax/tau", "1/2"]) == []


def test_the_committed_report_names_no_machine_path():
    folder = Path(__file__).resolve().parents[1] / "docs" / "report"
    _assert_no_machine_path(folder)
    summary = json.loads((folder / "summary.json").read_text())
    sources = [summary["provenance"]]
    if summary.get("baseline"):
        sources.append(summary["baseline"]["provenance"])
    for source in sources:
        assert source["checkpoint"].startswith("checkpoints/ckpt-") and source["commit"]


def _write_checkpoint(folder: Path, config: dict, seed: int) -> Path:
    """A run folder holding one untrained checkpoint trained (nominally) under `config`."""
    net = QNetworkPolicy.untrained("strided", seed=seed).net
    (folder / "checkpoints").mkdir(parents=True)
    torch.save({"learner": {"online": net.state_dict(), "config": {"network": "strided"}},
                "counters": {"weights_version": 3}, "config": config},
               folder / "checkpoints" / "ckpt-00000003.pt")
    return folder


def _write_run(root: Path) -> Path:
    """A run folder as training leaves it: an (untrained) checkpoint and an eval log."""
    torch.manual_seed(0)
    net = QNetworkPolicy.untrained("strided").net
    (root / "checkpoints").mkdir(parents=True)
    torch.save({"learner": {"online": net.state_dict(), "config": {"network": "strided"}},
                "counters": {"weights_version": 7}, "config": {"env": {"physics": "default"}}},
               root / "checkpoints" / "ckpt-00000010.pt")
    with (root / "eval.jsonl").open("w") as f:
        for i in range(3):
            results = {m: {"success_rate": 0.3 * i, "mean_arrival_time": 20.0 - i,
                           "mean_path_length": 80.0, "episodes": 16}
                       for m in ("FreeSpace", "Rectangles")}
            f.write(json.dumps({"time_s": 600.0 * i, "env_steps": 10_000 * i,
                                "updates": 100 * i, "weights_version": i,
                                "results": results}) + "\n")
        f.write('{"time_s": 1800, "results": {"FreeSp')  # killed mid-write
    return root


@pytest.fixture(scope="module")
def drl_report(tmp_path_factory: pytest.TempPathFactory) -> tuple[int, Path]:
    root = tmp_path_factory.mktemp("report")
    run = _write_run(root / "run")
    out = root / "out"
    rc = main(["report", "--run", str(run), "--out", str(out), "--quick", "--quiet"])
    return rc, out


def test_quick_report_of_a_checkpoint_writes_every_figure(drl_report: tuple[int, Path]):
    rc, out = drl_report
    assert rc == 0
    for name in FIGURES:
        assert (out / name).read_bytes()[:8] == PNG_MAGIC, name
    for name in ("fig2_displacements.csv", "fig3_length_time.csv", "fig4_msd.csv",
                 "fig2_trajectories.npz", "fig5_tsne.npz", "success.csv"):
        assert (out / name).stat().st_size > 0, name
    report = (out / "report.md").read_text()
    assert "## Where we fall short" in report
    assert "colloidnav report --run" in report
    for name in FIGURES:
        assert f"]({name})" in report, name


def test_the_report_names_its_run_without_machine_paths(drl_report: tuple[int, Path]):
    _, out = drl_report
    s = json.loads((out / "summary.json").read_text())
    # the run folder lies outside the working folder: its name alone; the checkpoint
    # inside it; no commit or config file recorded in this run's files
    assert s["provenance"] == {"run": "run", "checkpoint": "checkpoints/ckpt-00000010.pt",
                               "commit": "unknown", "config": None, "settings": {},
                               "settings_not_in_this_code": {}}
    assert s["command"] == "colloidnav report --run run --out out --quick"
    report = (out / "report.md").read_text()
    assert "(run `run`, checkpoint `checkpoints/ckpt-00000010.pt`, commit `unknown`)" in report
    _assert_no_machine_path(out, out.parent)


def test_summary_holds_the_headline_numbers(drl_report: tuple[int, Path]):
    _, out = drl_report
    s = json.loads((out / "summary.json").read_text())
    assert s["errors"] == {}
    assert set(s["success_rate"]) >= {"FreeSpace", "Rectangles", "Reentrant", "Moon"}
    assert all(0.0 <= v <= 1.0 for v in s["success_rate"].values())
    # training maps are measured too, but never count as held-out success
    assert set(s["success_rate_training_maps"]) == {"TrainA", "TrainB"}
    assert not set(s["success_rate"]) & set(s["success_rate_training_maps"])
    assert set(s["success_by_trap_size"]) == {"u", "moon"}
    assert set(s["success_beside_mdp"]) == {"Reentrant", "Moon"}
    assert all({"policy", "mdp", "tasks"} <= set(v) for v in s["success_beside_mdp"].values())
    assert all(len(v) == 2 for v in s["success_by_trap_size"].values())
    assert set(s["T_ratio_drl_mdp"]) == set(s["L_s"]) and len(s["T_ratio_drl_mdp"]) == 2
    for name, ratios in s["T_ratio_drl_mdp"].items():
        assert len(ratios) == len(s["L_s"][name]) >= 1
        assert all(math.isfinite(r) and r > 0 for r in ratios)
    for name in ("FreeSpace", "PeriodicSparse", "PeriodicDense"):
        assert math.isfinite(s["msd_exponents"][name]["short"])
    assert set(s["far_mode_vmax_tau"]) == {"FreeSpace", "Rectangles"}
    assert {"d_c_vmax_tau", "alpha_c_deg", "agreement"} <= set(s["rule_fit"])
    assert s["sections"]["training"]["evaluations"] == 3  # the torn last line is skipped
    assert s["sections"]["representation"]["tsne"]["hidden_units"] == 128
    # an untrained agent does not navigate: the report must say so
    assert any("Greedy success" in line for line in shortfalls(s))


def test_summary_holds_each_paper_figure_for_the_agent_and_the_rule(
        drl_report: tuple[int, Path]):
    _, out = drl_report
    s = json.loads((out / "summary.json").read_text())
    maps = {"FreeSpace", "PeriodicSparse", "PeriodicDense"}
    assert set(s["msd_exponents"]) == set(s["msd_exponents_rule"]) == maps
    assert set(s["far_mode_vmax_tau_rule"]) == {"FreeSpace", "Rectangles"}
    fits = s["rule_fit_of_references"]
    assert fits["rule"]["agreement"] == 1.0  # the fit returns the rule it is shown
    assert set(s["msd_crossover_by_cover"]) == {"policy", "rule"}
    rows = s["paper_comparison"]
    assert {"agent", "rule", "paper", "verdict"} <= set(rows[0])
    assert any(r["figure"].startswith("Fig. 4a crossover") for r in rows)
    assert all(r["verdict"] for r in rows)
    report = (out / "report.md").read_text()
    assert "## Against the paper, beside the paper's rule" in report
    assert "### Definitions: the paper's words and ours" in report
    assert (out / "fig4_cover.png").read_bytes()[:8] == PNG_MAGIC


def test_quick_report_scores_the_reference_policies_beside_the_agent(
        drl_report: tuple[int, Path]):
    _, out = drl_report
    s = json.loads((out / "summary.json").read_text())
    rule, teacher = REFERENCE_LABELS["rule"], REFERENCE_LABELS["geodesic"]
    explorer = REFERENCE_LABELS["explorer"]
    assert rule == "rule (Eq. 3, no map)"
    assert teacher == "geodesic teacher (knows the map; ceiling)"
    assert explorer == "explorer (geodesic on what it has seen; memory)"
    maps = set(s["success_rate"]) | set(s["success_rate_training_maps"])
    assert set(s["success_rate_reference"]) == {rule, explorer, teacher}
    for rates in s["success_rate_reference"].values():
        assert set(rates) == maps and all(0.0 <= v <= 1.0 for v in rates.values())
    sc = s["sections"]["success"]
    for who in ("rule", "explorer", "geodesic"):  # the same tasks: as many episodes per map
        assert {k: v["episodes"] for k, v in sc["references"][who]["maps"].items()} == {
            k: v["episodes"] for k, v in sc["maps"].items()}
    assert "baseline" not in sc and s["baseline"] is None
    rows = (out / "success.csv").read_text().splitlines()
    assert rows[0].startswith("map,who,label,success_rate")
    assert sum(",rule," in r and rule in r for r in rows) == len(maps)
    assert sum(",geodesic," in r and teacher in r for r in rows) == len(maps)
    assert sum(",explorer," in r and explorer in r for r in rows) == len(maps)
    # Fig. 3: reference curves, and their ratios to the MDP on both panels
    header = (out / "fig3_length_time.csv").read_text().splitlines()[0].split(",")
    assert {"T_policy", "T_mdp", "T_rule", "T_geodesic", "T_explorer",
            "success_geodesic"} <= set(header)
    assert set(s["T_ratio_reference_mdp"]) == set(s["T_ratio_drl_mdp"])
    for name, ratios in s["T_ratio_reference_mdp"].items():
        assert set(ratios) == {rule, explorer, teacher}
        assert all(len(r) == len(s["L_s"][name]) for r in ratios.values())
    assert all("rule" in v and "geodesic" in v for v in s["speed_L_over_T_vmax"].values())
    report = (out / "report.md").read_text()
    assert f"reference: {rule}" in report and f"reference: {teacher}" in report
    assert "<T>_rule" in report and "geodesic <T>/<T>_MDP" in report
    assert "explorer <T>/<T>_MDP" in report
    # the run's checkpoint names no teacher: an older run, the paper's method
    assert s["training"]["method"] == PAPER_METHOD
    assert "## Training distribution and method" in report and "an older run" in report


def test_baseline_agent_is_scored_beside_the_evaluated_one(tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch):
    main_run = _write_checkpoint(tmp_path / "runs" / "teacher", TEACHER_CONFIG, seed=0)
    (main_run / "run.json").write_text(json.dumps({"state": "finished", "commit": "abc1234"}))
    (main_run / "config.toml").write_text("[learner]\nseed = 0\n")
    paper_run = _write_checkpoint(tmp_path / "paper", PAPER_CONFIG, seed=1)
    out = tmp_path / "out"
    monkeypatch.chdir(tmp_path / "runs")  # the evaluated run relative, the baseline outside
    rc = main(["report", "--run", "teacher", "--baseline", str(paper_run), "--out",
               str(out), "--quick", "--quiet", "--only", "success"])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["training"]["method"] == "with teacher (geodesic)"
    assert s["baseline"]["training"]["method"] == PAPER_METHOD
    # each run by its folder, its checkpoint inside it, its commit and its own settings
    assert s["provenance"] == {
        "run": "teacher", "checkpoint": "checkpoints/ckpt-00000003.pt", "commit": "abc1234",
        "config": "config.toml", "settings": {}, "settings_not_in_this_code": {}}
    assert s["baseline"]["provenance"] == {
        "run": "paper", "checkpoint": "checkpoints/ckpt-00000003.pt", "commit": "unknown",
        "config": None, "settings_not_in_this_code": {},
        "settings": {"actor.maps": ["FreeSpace", "TrainA", "TrainB"],
                     "actor.map_weights": [0.3, 0.35, 0.35], "actor.teacher": "none",
                     "learner.margin_weight": 0.0}}
    assert s["command"] == ("colloidnav report --run teacher --baseline paper --out out "
                            "--only success --quick")
    _assert_no_machine_path(out, tmp_path)
    base = s["success_rate_baseline"]
    assert base["label"] == "baseline DRL, paper's method (no teacher)"
    assert set(base["maps"]) == set(s["success_rate"]) | set(s["success_rate_training_maps"])
    # two different networks on the same tasks: both are scored, separately
    sc = s["sections"]["success"]
    assert sc["label"] == "DRL, with teacher (geodesic)"
    assert {k: v["episodes"] for k, v in sc["baseline"]["maps"].items()} == {
        k: v["episodes"] for k, v in sc["maps"].items()}
    report = (out / "report.md").read_text()
    assert ("From run `paper`, checkpoint `checkpoints/ckpt-00000003.pt`, trained on commit "
            "`unknown`, config not in the run folder; settings other than this code's "
            "defaults: `actor.maps=FreeSpace,TrainA,TrainB`") in report
    side_by_side = next(line for line in report.splitlines()
                        if line.startswith("| map |") and "reference:" in line)
    assert "DRL, with teacher (geodesic)" in side_by_side
    assert "baseline DRL, paper's method (no teacher)" in side_by_side
    assert side_by_side.index("with teacher") < side_by_side.index("paper's method")
    # the training distribution and method of both runs, from their checkpoints
    assert "FreeSpace 0.2, Procedural 0.5, TrainA 0.15, TrainB 0.15" in report
    assert "FreeSpace 0.3, TrainA 0.35, TrainB 0.35" in report
    assert "geodesic | 0.50 | 1.00" in report
    assert "| none | - | 0.00 |" in report
    csv_rows = (out / "success.csv").read_text().splitlines()
    assert any(r.startswith("Moon,baseline,") for r in csv_rows)


def test_training_setup_reads_the_method_from_the_config():
    assert training_setup({})["method"] == PAPER_METHOD  # an older run
    assert training_setup({"env": {}})["recorded"] is False
    setup = training_setup(TEACHER_CONFIG)
    assert setup["method"] == "with teacher (geodesic)" and setup["recorded"]
    assert setup["teacher_beta"] == 0.5 and setup["margin_weight"] == 1.0
    assert setup["maps"][1] == "Procedural" and setup["map_weights"][1] == 0.5
    assert training_setup(PAPER_CONFIG)["method"] == PAPER_METHOD
    # `--set actor.teacher=none` alone: the margin weight stays, with no labels to act on
    no_teacher = {"actor": {"teacher": "none"}, "learner": {"margin_weight": 1.0}}
    assert training_setup(no_teacher)["method"] == PAPER_METHOD
    assert training_setup(PAPER_CONFIG)["teacher_beta"] is None  # no teacher: no share
    no_margin = {"actor": {"teacher": "geodesic"}, "learner": {"margin_weight": 0}}
    assert training_setup(no_margin)["method"] == "with teacher (geodesic), no margin loss"


def test_shortfalls_compare_the_agent_with_the_rule_and_the_baseline():
    summary = {
        "policy": "drl", "errors": {}, "sections": {}, "wanted_L_s": [],
        "T_ratio_drl_mdp": {}, "L_s": {}, "far_mode_vmax_tau": {}, "speed_L_over_T_vmax": {},
        "msd_exponents": {}, "success_rate": {"Moon": 0.6, "Rectangles": 0.99},
        "success_rate_reference": {REFERENCE_LABELS["rule"]: {"Moon": 0.7, "Rectangles": 0.9}},
        "success_rate_baseline": {"label": "baseline", "method": PAPER_METHOD,
                                  "maps": {"Moon": 0.5, "Rectangles": 1.0}},
    }
    lines = shortfalls(summary)
    rule = [x for x in lines if "straight-line rule" in x]
    assert len(rule) == 1 and "Moon (60.0% vs 70.0%)" in rule[0] and "Rectangles" not in rule[0]
    base = [x for x in lines if "baseline agent" in x]
    assert len(base) == 1 and "Rectangles (100.0% vs 99.0%)" in base[0]
    assert "Moon" not in base[0] and PAPER_METHOD in base[0]
    # the rule evaluated against itself is no shortfall
    assert not any("straight-line rule" in x for x in shortfalls({**summary, "policy": "rule"}))


def test_rule_policy_needs_no_run_and_skips_fig5(tmp_path: Path):
    out = tmp_path / "rule"
    rc = main(["report", "--policy", "rule", "--out", str(out), "--quick", "--quiet",
               "--only", "representation,rule_fit"])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert "skipped" in s["sections"]["representation"]
    assert not (out / "fig5_tsne.png").exists()
    report = (out / "report.md").read_text()
    assert "Fig. 5 is not drawn" in report and "rule reference policy" in report
    assert "None: `rule` is a reference policy, not a trained run." in report
    assert s["training"] is None and s["provenance"] is None
    assert s["command"].startswith("colloidnav report --out rule --policy rule")
    _assert_no_machine_path(out, tmp_path)


def test_drl_without_a_checkpoint_is_a_usage_error(tmp_path: Path, capsys):
    assert main(["report", "--out", str(tmp_path), "--quiet"]) == 2
    assert "--run or --checkpoint" in capsys.readouterr().err


def test_evaluate_is_a_deprecated_alias_of_report(tmp_path: Path, capsys):
    out = tmp_path / "rule"
    rc = main(["evaluate", "--policy", "rule", "--out", str(out), "--quick", "--quiet",
               "--only", "rule_fit"])
    err = capsys.readouterr().err
    assert rc == 0 and (out / "fig_rule.png").exists()
    assert err.splitlines() == [
        "colloidnav: 'colloidnav evaluate' is deprecated in favour of 'colloidnav report'"]
    assert "colloidnav report --out" in (out / "report.md").read_text()
    assert main(["report", "--policy", "rule", "--out", str(tmp_path / "again"), "--quick",
                 "--quiet", "--only", "rule_fit"]) == 0
    assert "deprecated" not in capsys.readouterr().err


def test_rule_fit_recovers_the_rule_it_is_shown():
    offsets, actions = rule_fit.body_frame_actions(RulePolicy(d_c=8.0, alpha_c=math.radians(30)),
                                                   step=0.5)
    d_c, alpha_c, agreement = rule_fit.fit_rule(offsets, actions)
    assert agreement == 1.0
    assert d_c == pytest.approx(8.0, abs=0.5)
    assert math.degrees(alpha_c) == pytest.approx(30.0, abs=2.0)
    # and a different rule is told apart
    _, other = rule_fit.body_frame_actions(RulePolicy(d_c=14.0, alpha_c=math.radians(60)), 0.5)
    d2, a2, _ = rule_fit.fit_rule(offsets, other)
    assert d2 == pytest.approx(14.0, abs=0.5) and math.degrees(a2) == pytest.approx(60, abs=2)


def test_always_on_displacement_along_the_heading_matches_the_persistent_walk():
    # heading along the start-target line: <x_par(t)> = vmax (1 - exp(-Dr t)) / Dr
    n = 400
    start, goal = np.array([0.0, 0.0]), np.array([100.0, 0.0])
    par, perp = displacements.displacement_samples(
        AlwaysOnPolicy(), ObstacleMap.free_space(), start, goal, np.zeros(n), (1.0,), PARAMS,
        np.random.default_rng(0))
    expected = PARAMS.vmax * (1 - math.exp(-1.0))
    assert np.mean(par[0]) == pytest.approx(expected, abs=0.8)
    assert abs(np.mean(perp[0])) < 0.8
    assert displacements.far_mode(par[0], PARAMS.vmax) > 0.4


def test_always_on_msd_is_ballistic_then_diffusive():
    # ABP: MSD = 4 Dt t + 2 v^2 (t - 1 + exp(-t)) with Dr = 1: exponent ~2 early, ~1 late
    xy = msd.directed_runs(AlwaysOnPolicy(), ObstacleMap.free_space(), 40, 600, PARAMS,
                           np.random.default_rng(1))
    t, curve = msd.msd_curve(xy, PARAMS.control_interval)
    exact = 4 * PARAMS.trans_diffusivity * t + 2 * PARAMS.vmax**2 * (t - 1 + np.exp(-t))
    at = int(np.argmin(np.abs(t - 1.0)))
    assert curve[at] == pytest.approx(exact[at], rel=0.15)
    assert msd.exponent(t, curve, (0.2, 0.5)) > 1.5
    assert msd.exponent(t, curve, (10.0, 30.0)) == pytest.approx(1.0, abs=0.2)


def test_shortfalls_follow_from_the_numbers():
    summary = {
        "policy": "drl", "errors": {}, "sections": {}, "wanted_L_s": [10.0, 40.0],
        "T_ratio_drl_mdp": {"FreeSpace": [1.05, 1.31]}, "L_s": {"FreeSpace": [10.0, 40.0]},
        "success_rate": {"Moon": 0.9, "Rectangles": 0.99},
        "far_mode_vmax_tau": {"FreeSpace": 0.74}, "speed_L_over_T_vmax": {},
        "msd_exponents": {"PeriodicDense": {"short": 1.6, "long": 1.95}},
    }
    lines = shortfalls(summary)
    assert any("exceeds 1.2 on FreeSpace at L_s = 40 a (1.31)" in x for x in lines)
    assert any("Moon is 90.0%" in x for x in lines)
    assert not any("Rectangles" in x or "far mode" in x or "MSD" in x for x in lines)
    assert not any("explorer" in x for x in lines)  # no reference ratios: nothing said
    # where the explorer misses the bar too, the report says so, at its own L_s only
    explorer = REFERENCE_LABELS["explorer"]
    summary["T_ratio_reference_mdp"] = {"FreeSpace": {explorer: [1.25, 1.1]}}
    said = [x for x in shortfalls(summary) if "explorer" in x]
    assert len(said) == 1 and "10 a (1.25)" in said[0] and "40 a" not in said[0]
    summary["T_ratio_reference_mdp"] = {"FreeSpace": {explorer: [1.0, 1.1]}}
    assert not any("explorer" in x for x in shortfalls(summary))


def test_eval_log_reader_skips_damaged_lines(tmp_path: Path):
    log = _write_run(tmp_path / "run") / "eval.jsonl"
    records = training.read_eval_log(log)
    assert [r["updates"] for r in records] == [0, 100, 200]
