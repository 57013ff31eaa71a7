"""The FLOP count and the matmul peak that `colloidnav bench learner` reports."""

from __future__ import annotations

import numpy as np
import torch

from colloidnav.services.bench.flops import count_flops, matmul_peak
from colloidnav.services.bench.learner import make_learner, synthetic_batch


def test_a_linear_layer_counts_two_flops_per_multiply_add() -> None:
    layer = torch.nn.Linear(10, 20)
    x = torch.randn(4, 10)
    assert count_flops(lambda: layer(x)) == 2 * 4 * 10 * 20


def test_an_update_counts_its_backward_pass_and_the_target_network() -> None:
    learner = make_learner("goal-overlay")
    batch = synthetic_batch(np.random.default_rng(0), 32)
    online = learner.online
    forward = count_flops(lambda: online(torch.from_numpy(batch["image"]),
                                         torch.from_numpy(batch["goal_offset"])))
    update = count_flops(lambda: learner.update(batch))
    # forward, backward (about twice the forward) and two forwards on the next observations
    assert 4.5 * forward <= update <= 5.5 * forward


def test_the_matmul_peak_is_a_rate_of_this_core() -> None:
    peak = matmul_peak(torch.float32, seconds=0.3, size=256)
    assert 0.1 < peak < 10_000
