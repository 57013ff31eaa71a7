"""Fig. 5's statistics on cases with known answers: a field that is minus the geodesic
distance has every arrow descending, a random one about half; the coherence reach of a field
that is right only near the target; the axis correlations of a synthetic embedding; and the
verdicts and tables drawn from them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from colloidnav.services.report import fig5_text, paper_check_fig5
from colloidnav.services.report.field_stats import (
    angle_to_target,
    arrow_shares,
    axis_correlations,
)
from colloidnav.services.report.representation import geodesic_distance


def _map_with_wall(side: int = 60) -> tuple[np.ndarray, tuple[int, int]]:
    grid = np.zeros((side, side), dtype=bool)
    grid[10:50, 30:33] = True  # a wall between most of the map and the goal
    return grid, (30, 50)


def test_minus_the_geodesic_distance_has_every_arrow_descending():
    grid, goal = _map_with_wall()
    geo = geodesic_distance(grid, goal)
    geo = np.where(np.isfinite(geo), geo, np.nan)
    arrows = np.isfinite(geo) & (geo > 3)
    out = arrow_shares(-geo, geo, 1.0, arrows, proxy_radius=30.0)
    assert out["share"] == pytest.approx(1.0)
    assert out["share_within_proxy"] == out["share_beyond_proxy"] == pytest.approx(1.0)
    assert all(b["share"] == pytest.approx(1.0) for b in out["by_distance"] if b["arrows"])
    assert out["coherent_up_to_a"] == pytest.approx(float(np.nanmax(geo[arrows])))


def test_a_random_field_has_about_half_its_arrows_descending():
    grid, goal = _map_with_wall()
    geo = geodesic_distance(grid, goal)
    geo = np.where(np.isfinite(geo), geo, np.nan)
    field = np.random.default_rng(0).normal(size=geo.shape)
    field[~np.isfinite(geo)] = np.nan
    out = arrow_shares(field, geo, 1.0, np.isfinite(geo) & (geo > 3), proxy_radius=30.0)
    assert out["share"] == pytest.approx(0.5, abs=0.03)
    assert out["coherent_up_to_a"] is None


def test_a_field_right_only_near_the_target_is_coherent_up_to_there():
    geo = geodesic_distance(np.zeros((80, 80), dtype=bool), (40, 40))
    # minus the distance within 30 a of the target, plus the distance (pointing away) beyond
    field = np.where(geo < 30, -geo, geo)
    out = arrow_shares(field, geo, 1.0, geo > 3, proxy_radius=30.0)
    assert out["share_within_proxy"] > 0.85
    assert out["share_beyond_proxy"] < 0.05
    assert out["coherent_up_to_a"] == 30.0
    assert [b["from_a"] for b in out["by_distance"]][:4] == [0.0, 10.0, 20.0, 30.0]


def _orthonormal_embedding(n: int = 2000) -> np.ndarray:
    """Two columns of equal variance and zero correlation (exactly)."""
    q, _ = np.linalg.qr(np.random.default_rng(1).normal(size=(n, 2)))
    q -= q.mean(axis=0)
    q, _ = np.linalg.qr(q)
    return q * 10.0


def test_axis_correlations_of_a_rotated_variable_are_its_direction_cosines():
    emb = _orthonormal_embedding()
    angle = math.radians(30.0)
    y = emb @ np.array([math.cos(angle), math.sin(angle)]) + 5.0
    out = axis_correlations(emb, y)
    assert out["axis_1"] == pytest.approx(math.cos(angle), abs=1e-9)
    assert out["axis_2"] == pytest.approx(math.sin(angle), abs=1e-9)
    assert out["best"] == pytest.approx(1.0)
    assert out["best_angle_deg"] == pytest.approx(30.0)


def test_axis_correlations_with_noise_give_the_known_r():
    emb = _orthonormal_embedding(20000)
    noise = np.random.default_rng(2).normal(size=len(emb))
    y = emb[:, 1] / emb[:, 1].std() + noise  # r = 1 / sqrt(2) along axis 2
    out = axis_correlations(emb, y)
    assert out["axis_2"] == pytest.approx(1 / math.sqrt(2), abs=0.02)
    assert abs(out["axis_1"]) < 0.03
    assert abs(abs(out["best_angle_deg"]) - 90.0) < 3.0


def test_angle_to_target_is_zero_facing_it_and_pi_facing_away():
    goal = np.array([10.0, 0.0])
    states = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, np.pi], [0.0, 0.0, np.pi / 2],
                       [0.0, 0.0, -np.pi / 2 + 2 * np.pi]])
    assert angle_to_target(states, goal) == pytest.approx([0.0, np.pi, np.pi / 2, np.pi / 2])


def _summary(agent_share: float, mdp_share: float | None, r_o: float = 0.9,
             orient_angle: float = 0.0) -> dict:
    bins = [{"from_a": 0.0, "to_a": 30.0, "arrows": 10, "share": 1.0, "max_a": 29.0},
            {"from_a": 30.0, "to_a": None, "arrows": 10, "share": agent_share, "max_a": 70.0}]
    agent = {"share": agent_share, "share_within_proxy": 1.0, "share_beyond_proxy": 0.5,
             "by_distance": bins, "coherent_up_to_a": 30.0}
    mdp = {"share": mdp_share, "share_within_proxy": 1.0, "share_beyond_proxy": mdp_share,
           "by_distance": bins, "coherent_up_to_a": 70.0} if mdp_share is not None else \
        {"skipped": "--skip-mdp"}
    axes = {"path_distance": {"axis_1": 0.1, "axis_2": -0.9, "best": 0.92,
                              "best_angle_deg": -90.0},
            "abs_angle_to_target": {"axis_1": -0.9, "axis_2": 0.1, "best": r_o,
                                    "best_angle_deg": orient_angle}}
    return {"sections": {"representation": {
        "tsne": {"axes": axes},
        "value_field": {"agent": agent, "mdp": mdp, "proxy_radius_a": 30.0, "step": 2,
                        "orientations": 8}}}}


def test_paper_check_fig5_verdicts_follow_the_numbers():
    tsne, field = paper_check_fig5.rows(_summary(0.65, 0.99))
    assert tsne["verdict"].startswith("matches")
    assert field["verdict"].startswith("the agent differs")
    assert "30 a" in field["verdict"] and "99%" in field["verdict"]
    assert paper_check_fig5.rows(_summary(0.9, 0.99))[1]["verdict"].startswith("matches")
    assert paper_check_fig5.rows(_summary(0.6, 0.6))[1]["verdict"].startswith("the MDP")
    # orientation along the same line as distance, or weakly followed: not the paper's picture
    assert paper_check_fig5.rows(_summary(0.9, None, orient_angle=-80.0))[0][
        "verdict"].startswith("the agent differs")
    assert paper_check_fig5.rows(_summary(0.9, None, r_o=0.3))[0][
        "verdict"].startswith("the agent differs")


def test_fig5_tables_render_with_and_without_the_mdp():
    rep = _summary(0.65, 0.99)["sections"]["representation"]
    text = "\n".join(fig5_text.field_lines(rep["value_field"]))
    assert "MDP descending" in text and "| >= 30 | 10 | 65% | 65% |" in text
    rep = _summary(0.65, None)["sections"]["representation"]
    text = "\n".join(fig5_text.field_lines(rep["value_field"]))
    assert "MDP descending" not in text and "--skip-mdp" in text
    text = "\n".join(fig5_text.tsne_lines(rep["tsne"]))
    assert "| shortest-path distance to the target | 0.10 | -0.90 | 0.92 | -90 |" in text


def test_the_value_field_shortfall_is_stated_only_when_it_misses():
    field = _summary(0.65, 0.99)["sections"]["representation"]["value_field"]
    (line,) = fig5_text.shortfall(field)
    assert "65%" in line and "MDP on the same map 99%" in line and "up to 30 a" in line
    assert fig5_text.shortfall(_summary(0.9, 0.99)["sections"]["representation"][
        "value_field"]) == []
