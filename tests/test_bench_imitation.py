"""`colloidnav bench imitation`: DAgger with the MDP as the expert, on a tiny map."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from colloidnav.common.agent.policy import load_policy
from colloidnav.common.sim.maps import ObstacleMap
from colloidnav.services.bench.imitation import Settings, imitate, save_policy

from conftest import wall_map

torch.set_num_threads(1)

TINY = Settings(targets=1, starts=6, rounds=2, updates=150, batch=64, collect_steps=40,
                eval_starts=4, max_steps=80, mdp_bins=8, mdp_jump_samples=200,
                mdp_resim_samples=4)


def small_map() -> ObstacleMap:
    return wall_map((40, 40), np.s_[18:21, 5:30], name="wall")  # across most of the map


def test_dagger_collects_more_each_round_and_learns_the_experts_choices(tmp_path) -> None:
    policy, result, plans = imitate([small_map()], TINY, progress=lambda _: None)
    rounds = result["rounds"]
    assert len(plans) == 1 and len(rounds) == 2
    assert rounds[0]["expert_weight"] == 1.0 and rounds[1]["expert_weight"] == 0.5
    assert 0 < rounds[0]["states"] < rounds[1]["states"]
    # the MDP mixes ON and OFF; a network that only guessed the majority would score its share
    share = rounds[-1]["expert_on_share"]
    assert 0.05 < share < 0.95
    assert rounds[-1]["agreement"] > max(share, 1 - share)
    assert 0.0 <= result["mdp_success_planned_targets"] <= 1.0

    path = tmp_path / "checkpoints" / "ckpt-0000000300.pt"
    save_policy(policy, path, 300)
    loaded = load_policy(tmp_path)  # a run folder, as `colloidnav report --checkpoint`
    rng = np.random.default_rng(0)
    obs = {"image": (rng.random((16, 30, 30)) < 0.2).astype(np.uint8),
           "goal_offset": rng.uniform(-20, 20, (16, 2)).astype(np.float32)}
    np.testing.assert_array_equal(loaded(obs), policy(obs))
    assert loaded.version == 300


def test_free_space_is_refused_with_a_reason() -> None:
    with pytest.raises(ValueError, match="bounded maps only"):
        imitate([ObstacleMap.free_space()], TINY, progress=lambda _: None)
