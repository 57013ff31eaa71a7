"""The TD target y of the Bellman update.

The replay builds the return side of y and the learner the bootstrap:
`common.learning.returns.n_step_return` gives each sampled transition its n-step return R
(the sparse reward gamma^(k-1) on arrival at step k, 0 otherwise), its step count n,
whether it `terminated` (reached its goal) and the state s_n it ends in (`next_image`,
`next_goal_offset`); `DoubleDQNTarget` completes

    y = R + gamma^n * (1 - terminated) * bootstrap(s_n)

Truncation is not termination: a transition cut off by the time limit still bootstraps.
A target is called under `torch.no_grad()` with the online net in eval mode (BatchNorm on
running statistics, like acting; the paper's code left it in train mode everywhere, which
makes y depend on the batch).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class Transitions:
    """A sampled batch as tensors on the learner's device (B transitions)."""

    image: torch.Tensor  # uint8 (B, W, W)
    goal_offset: torch.Tensor  # float32 (B, 2), body frame of s
    action: torch.Tensor  # int64 (B,)
    reward: torch.Tensor  # float32 (B,): the n-step return R
    next_image: torch.Tensor  # uint8 (B, W, W) of s_n
    next_goal_offset: torch.Tensor  # float32 (B, 2), body frame of s_n
    terminated: torch.Tensor  # float32 (B,): 1 = reached the goal, no bootstrap
    n_steps: torch.Tensor  # float32 (B,): n
    weights: torch.Tensor  # float32 (B,): importance weights (1 for uniform sampling)
    teacher_action: torch.Tensor  # int64 (B,): the teacher's action in s, or NO_LABEL


class DoubleDQNTarget:
    """Double DQN (van Hasselt et al. 2016), the paper's rule: the online net picks the next
    action, the target net evaluates it,

        y = R + gamma^n * (1 - terminated) * Q_target(s_n, argmax_a Q_online(s_n, a)),

    R, n, terminated and s_n as `common.learning.returns.n_step_return` built
    them (the batch's reward, n_steps, terminated, next_image and next_goal_offset).
    """

    def __init__(self, gamma: float) -> None:
        self.gamma = gamma

    def __call__(self, online: nn.Module, target_net: nn.Module, t: Transitions) -> torch.Tensor:
        next_actions_B = online(t.next_image, t.next_goal_offset).argmax(dim=1)
        next_q_BA = target_net(t.next_image, t.next_goal_offset)
        return self.bootstrapped(t, next_q_BA, next_actions_B)

    def bootstrapped(
        self, t: Transitions, next_q_BA: torch.Tensor, next_actions_B: torch.Tensor
    ) -> torch.Tensor:
        """R + gamma^n (1 - terminated) next_q_BA[next_actions_B]."""
        next_q_B = next_q_BA.gather(1, next_actions_B[:, None]).squeeze(1)
        discount_B = self.gamma**t.n_steps * (1.0 - t.terminated)
        return t.reward + discount_B * next_q_B
