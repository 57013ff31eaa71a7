"""DQfD's large-margin loss on teacher-labelled transitions (`learner.margin_weight`), added
to the squared TD error of the update (`common.learning.dqn`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from colloidnav.common.learning.targets import Transitions
from colloidnav.common.wire.protocol import NO_LABEL


@dataclass(frozen=True)
class Prediction:
    """The online net on the batch's states s."""

    q_BA: torch.Tensor  # Q(s, a) of both actions
    q_B: torch.Tensor  # Q(s, a) of the taken actions
    actions_B: torch.Tensor  # the taken actions


class LargeMarginLoss:
    """DQfD's supervised loss (Hester et al. 2018) on the transitions a map-aware teacher
    labelled (`teacher_action`, `common.baselines.teacher`):

        J_E  = max_a [Q(s, a) + m * 1(a != a_teacher)] - Q(s, a_teacher)
        loss = TD loss + lambda * mean over labelled rows of w_i * J_E(s_i)

    zero once Q ranks the teacher's action first by the margin m. Unlabelled transitions
    (free space, hindsight goals) learn from the TD loss alone. J_E joins the priorities
    sent back, so the states where Q still disagrees with the teacher come back."""

    def __init__(self, margin: float, weight: float = 1.0) -> None:
        self.margin = margin
        self.weight = weight

    def __call__(
        self, q_BA: torch.Tensor, teacher_B: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(loss_B, labelled_B): J_E per transition (0 where teacher_action == NO_LABEL)
        and the mask of labelled rows."""
        labelled_B = teacher_B != NO_LABEL
        teacher_B = torch.where(labelled_B, teacher_B, torch.zeros_like(teacher_B))
        margins_BA = torch.full_like(q_BA, self.margin)
        margins_BA.scatter_(1, teacher_B[:, None], 0.0)
        q_teacher_B = q_BA.gather(1, teacher_B[:, None]).squeeze(1)
        loss_B = (q_BA + margins_BA).max(dim=1).values - q_teacher_B
        return torch.where(labelled_B, loss_B, torch.zeros_like(loss_B)), labelled_B

    def add_to(
        self, loss: torch.Tensor, priority_B: torch.Tensor, pred: Prediction, t: Transitions
    ) -> tuple[torch.Tensor, torch.Tensor, dict[str, Any]]:
        """The TD loss and priorities with J_E added, and the batch's teacher statistics."""
        margin_B, labelled_B = self(pred.q_BA.float(), t.teacher_action)
        labelled = int(labelled_B.sum())
        priority_B = priority_B + margin_B.detach()
        stats: dict[str, Any] = {}
        if labelled:
            margin = (t.weights * margin_B).sum() / labelled
            loss = loss + self.weight * margin
            greedy_B = pred.q_BA.detach().argmax(dim=1)
            stats["margin_loss"] = float(margin.detach())
            stats["teacher_agreement"] = float(
                (greedy_B == t.teacher_action)[labelled_B].float().mean()
            )
        stats["labelled"] = labelled
        return loss, priority_B, stats


class NoMarginLoss:
    """`learner.margin_weight = 0` (the paper's method): the TD loss alone."""

    def add_to(
        self, loss: torch.Tensor, priority_B: torch.Tensor, pred: Prediction, t: Transitions
    ) -> tuple[torch.Tensor, torch.Tensor, dict[str, Any]]:
        return loss, priority_B, {}
