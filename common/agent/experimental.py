"""Network options outside the default: `--set learner.network=NAME`. `fast-ray-wide`,
`fast-ray-dueling` and `fast-ray-hl` were measured and did not help (docs/experiments.md,
screen 3 and screen 7), and are kept to reproduce those results; `fast-ray-dau`, on two
seeds at the plateau, is level on success and loses less time in a trap of a held-out map;
`fast-ray-memory`, on one seed, was lower (it gets half the updates on 2 cores).

- `fast-ray-wide`: `fast-ray` with twice the channels (32, 64) and a 256-unit hidden layer;
- `fast-ray-dueling`: a dueling head, Q = V + A - mean(A) (`DuelingHead`);
- `fast-ray-dau`: Deep Advantage Updating's head (Tallec, Blier & Ollivier 2019),
  Q = V + dt (A - max A), dt the default physics' control step, 0.1 tau
  (`AdvantageUpdatingHead`): the
  advantage is learned at its own scale, 1/dt times the gap between Q(ON) and Q(OFF);
- `fast-ray-hl`: a histogram over `VALUE_BINS` values per action (`ValueHistogramHead`),
  learned by classification (HL-Gauss, `services.learner.experimental.HLGaussLoss`); Q is
  each histogram's mean everywhere else (acting, the TD target, the priorities);
- `fast-ray-memory`: `fast-ray` that also reads the obstacle memory (`common.sim.memory`),
  every obstacle seen this episode at 2 a per pixel over twice the view, and the goal's
  segment at that scale (`MemoryOverlay`): the actors and the evaluated policy draw the
  memory into the image, so the agent still acts from what it has seen itself.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from colloidnav.common.agent.qnetwork import N_ACTIONS, GoalOverlay, QHead, QNetwork, fast_network
from colloidnav.common.params import SENSOR_WIDTH, PhysicsParams
from colloidnav.common.sim.memory import MEMORY_SCALE, MEMORY_VALUE

VALUE_BINS = 101
VALUE_RANGE = (-0.05, 1.05)
"""Support of the value histograms of `fast-ray-hl`: the sparse reward (1 on arrival, no
step cost) keeps every Q in [0, 1]; the margins keep targets at the ends inside the bins."""


class DuelingHead(QHead):
    """Outputs the state value V and one advantage A per action; Q = V + A - mean(A)."""

    def __init__(self, features: int, hidden: int) -> None:
        super().__init__(features, hidden, N_ACTIONS + 1)

    def q_values(self, out_BO: torch.Tensor) -> torch.Tensor:
        value_B1, adv_BA = out_BO[:, :1], out_BO[:, 1:]
        return value_B1 + adv_BA - adv_BA.mean(dim=1, keepdim=True)


class AdvantageUpdatingHead(QHead):
    """Outputs V and one advantage A per action; Q = V + dt (A - max A), so max Q = V and
    the action gap is dt times the advantages' (Adam's steps move A at its own scale)."""

    dt = PhysicsParams().control_interval

    def __init__(self, features: int, hidden: int) -> None:
        super().__init__(features, hidden, N_ACTIONS + 1)

    def q_values(self, out_BO: torch.Tensor) -> torch.Tensor:
        value_B1, adv_BA = out_BO[:, :1], out_BO[:, 1:]
        return value_B1 + self.dt * (adv_BA - adv_BA.max(dim=1, keepdim=True).values)


class ValueHistogramHead(QHead):
    """Outputs the logits of a histogram over `bins` values per action; Q is its mean."""

    _support: torch.Tensor

    def __init__(self, features: int, hidden: int, bins: int = VALUE_BINS) -> None:
        super().__init__(features, hidden, N_ACTIONS * bins)
        self.bins = bins
        # not parameters: the bin centres, kept out of state dicts like the overlay's grid
        self.register_buffer("_support", torch.linspace(*VALUE_RANGE, bins), persistent=False)

    def logits(self, out_BO: torch.Tensor) -> torch.Tensor:
        """(B, 2, K) logits of each action's value histogram."""
        return out_BO.view(len(out_BO), N_ACTIONS, self.bins)

    def q_values(self, out_BO: torch.Tensor) -> torch.Tensor:
        return (self.logits(out_BO).softmax(dim=-1) * self._support).sum(dim=-1)


class MemoryOverlay(GoalOverlay):
    """(B, 5, W, W): `GoalOverlay`'s three channels, the remembered obstacles (bit 1 of the
    image, drawn at MEMORY_SCALE a per pixel) and the goal's segment at that scale, so the
    memory and the way to the goal line up as the view and its segment do."""

    channels = 5
    memory = True

    def forward(self, image_BWW: torch.Tensor, goal_B2: torch.Tensor) -> torch.Tensor:
        near = super().forward(image_BWW, goal_B2)
        far = super().forward(image_BWW, goal_B2.float() / MEMORY_SCALE)
        remembered = (image_BWW.to(torch.uint8) & MEMORY_VALUE > 0).float().unsqueeze(1)
        return torch.cat([near, remembered, far[:, 1:2]], dim=1)


def fast_ray_memory_network(width: int = SENSOR_WIDTH) -> QNetwork:
    return fast_network(width, inputs=MemoryOverlay(width))


def fast_ray_wide_network(width: int = SENSOR_WIDTH) -> QNetwork:
    return fast_network(width, goal_overlay=True, channels_out=(32, 64), hidden=256)


def fast_ray_dueling_network(width: int = SENSOR_WIDTH) -> QNetwork:
    return fast_network(width, goal_overlay=True, head=DuelingHead)


def fast_ray_dau_network(width: int = SENSOR_WIDTH) -> QNetwork:
    return fast_network(width, goal_overlay=True, head=AdvantageUpdatingHead)


def fast_ray_hl_network(width: int = SENSOR_WIDTH) -> QNetwork:
    return fast_network(width, goal_overlay=True, head=ValueHistogramHead)


EXPERIMENTAL_NETWORKS: dict[str, Callable[[int], QNetwork]] = {
    "fast-ray-wide": fast_ray_wide_network,
    "fast-ray-dueling": fast_ray_dueling_network,
    "fast-ray-dau": fast_ray_dau_network,
    "fast-ray-hl": fast_ray_hl_network,
    "fast-ray-memory": fast_ray_memory_network,
}
