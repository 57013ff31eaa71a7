"""Learning options that were measured and did not help, or were never found to
(docs/experiments.md), kept to reproduce those results.

- `AdvantageLearningTarget` (`learner.td_target=advantage-learning`, alpha
  `learner.advantage_alpha`; screen 6): Bellemare et al. 2016, "Increasing the action gap";
- `HuberLoss` (`learner.loss=huber`): smooth L1 instead of the squared error;
- `HLGaussLoss` (`learner.network=fast-ray-hl`, whose value histograms it needs; screen 7):
  values learned by classification (Imani & White 2018, Farebrother et al. 2024, "Stop
  regressing").
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from colloidnav.common.agent.experimental import VALUE_RANGE, ValueHistogramHead
from colloidnav.services.learner.losses import Prediction
from colloidnav.services.learner.targets import DoubleDQNTarget, Transitions

HUBER_DELTA = 1.0
"""Where the Huber loss turns from quadratic to linear."""

HL_SIGMA = 0.75
"""Width of HL-Gauss's target Gaussian, in bins (the value Farebrother et al. recommend)."""


class AdvantageLearningTarget(DoubleDQNTarget):
    """Double DQN's y less alpha x the taken action's gap under the target net at s,

        y - alpha * (max_b Q_target(s, b) - Q_target(s, a)).

    The greedy action keeps its value and the others sink, which widens the gap between
    ON and OFF; a control step is a tenth of tau, so that gap is about one step's
    discount, 1% of Q."""

    def __init__(self, gamma: float, alpha: float) -> None:
        super().__init__(gamma)
        self.alpha = alpha

    def __call__(self, online: nn.Module, target_net: nn.Module, t: Transitions) -> torch.Tensor:
        next_actions_B = online(t.next_image, t.next_goal_offset).argmax(dim=1)
        both_BA = target_net(  # one target pass over s_n and s together
            torch.cat([t.next_image, t.image]), torch.cat([t.next_goal_offset, t.goal_offset])
        )
        next_q_BA, q_now_BA = both_BA.chunk(2)
        y_B = self.bootstrapped(t, next_q_BA, next_actions_B)
        gap_B = q_now_BA.max(dim=1).values - q_now_BA.gather(1, t.action[:, None])[:, 0]
        return y_B - self.alpha * gap_B


class HuberLoss:
    """Smooth L1 of Q(s, a) - y, quadratic within `HUBER_DELTA`, linear beyond."""

    def __call__(self, pred: Prediction, y_B: torch.Tensor) -> torch.Tensor:
        return F.huber_loss(pred.q_B, y_B, reduction="none", delta=HUBER_DELTA)


def hl_gauss_target(y_B: torch.Tensor, bins: int) -> torch.Tensor:
    """(B, bins) probabilities: a Gaussian at y (clipped to `VALUE_RANGE`), `HL_SIGMA` bins
    wide, integrated over each bin of the support (bin centres from `linspace`); the mass
    beyond the outer edges is folded back by normalising."""
    low, high = VALUE_RANGE
    width = (high - low) / (bins - 1)
    edges = torch.linspace(low - width / 2, high + width / 2, bins + 1, device=y_B.device)
    y = y_B.clamp(low, high)[:, None]
    cdf = torch.special.ndtr((edges - y) / (HL_SIGMA * width))
    mass = cdf[:, 1:] - cdf[:, :-1]
    return mass / mass.sum(dim=1, keepdim=True)


class HLGaussLoss:
    """Cross-entropy of the taken action's value histogram against y spread over the bins
    (`hl_gauss_target`); not zero at the optimum, since the target histogram has width."""

    def __init__(self, head: ValueHistogramHead) -> None:
        self.head = head

    def __call__(self, pred: Prediction, y_B: torch.Tensor) -> torch.Tensor:
        logits_BAK = self.head.logits(pred.out_BO)
        logits_BK = logits_BAK[torch.arange(len(pred.actions_B)), pred.actions_B]
        target_BK = hl_gauss_target(y_B, logits_BK.shape[1])
        return -(target_BK * logits_BK.log_softmax(dim=1)).sum(dim=1)
