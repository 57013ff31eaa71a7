"""The Q-network's parts and the architectures built from them: `paper`, `strided`,
`goal-overlay` (`common.agent.network` names them).

A `QNetwork` reads an observation (image, goal offset) through four parts:
- `inputs`: how the image reaches the convolutions: `ImageOnly` (the obstacle pixels) or
  `GoalOverlay` (the obstacles plus the straight segment towards the goal and its disc);
- `image_net`: the convolutions;
- `goal_net`: the goal branch, Linear(2 -> 32) + ReLU on the body-frame goal offset / W;
- `head`: the MLP on both branches' features (`QHead`), whose outputs are Q(OFF), Q(ON).

Every network takes raw observations: `image` uint8 (B, W, W) of 0/1 obstacle pixels and
`goal` float32 (B, 2), the body-frame (forward, left) offset of the (proxy) goal,
|goal| <= PROXY_RADIUS; the goal branch divides it by W itself.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from colloidnav.common.params import SENSOR_WIDTH, TARGET_RADIUS
from colloidnav.common.sim.sensing import OVERLAY_RAY_HALF_WIDTH, overlay_goal

N_ACTIONS = 2
"""Q(OFF), Q(ON): action 0 switches propulsion off, 1 on."""

GOAL_FEATURES = 32
"""Width of the goal branch."""


class ImageOnly(nn.Module):
    """The obstacle image as the convolutions' single channel: (B, 1, W, W) float."""

    channels = 1

    def forward(self, image_BWW: torch.Tensor, goal_B2: torch.Tensor) -> torch.Tensor:
        return image_BWW.unsqueeze(1).float()


class GoalOverlay(nn.Module):
    """(B, 3, W, W): the image plus the two goal channels of
    `common.sim.sensing.overlay_goal` (the segment towards the goal, its disc), so that
    convolutions see where the goal lies relative to the obstacles."""

    channels = 3
    _pixel_forward: torch.Tensor
    _pixel_left: torch.Tensor

    def __init__(self, width: int) -> None:
        super().__init__()
        self.width = width
        half = 0.5 * (width - 1)
        offsets = torch.arange(width, dtype=torch.float32) - half
        # pixel (r, c) sits at body-frame (forward, left) = (offsets[c], offsets[r])
        forward, left = offsets.expand(width, width), offsets[:, None].expand(width, width)
        # not parameters: constants, kept out of state dicts, checkpoints and weights
        self.register_buffer("_pixel_forward", forward.reshape(-1), persistent=False)
        self.register_buffer("_pixel_left", left.reshape(-1), persistent=False)

    torch_only = False
    """True: draw with torch operations on the CPU too (an exported graph cannot call numba)."""

    def forward(self, image_BWW: torch.Tensor, goal_B2: torch.Tensor) -> torch.Tensor:
        goal_B2 = goal_B2.float()
        if image_BWW.device.type == "cpu" and not self.torch_only:
            drawn = overlay_goal(image_BWW.numpy(), goal_B2.detach().numpy(), TARGET_RADIUS)
            return torch.from_numpy(drawn).permute(0, 3, 1, 2)  # channels_last strides
        return self.drawn_by_torch(image_BWW, goal_B2)

    def drawn_by_torch(self, image_BWW: torch.Tensor, goal_B2: torch.Tensor) -> torch.Tensor:
        """The same channels in torch operations, for other devices than the CPU."""
        pf, pl = self._pixel_forward, self._pixel_left  # (P,)
        tf, tl = goal_B2[:, :1], goal_B2[:, 1:]
        along = ((pf * tf + pl * tl) / (tf * tf + tl * tl).clamp_min(1e-6)).clamp(0.0, 1.0)
        ray = (pf - along * tf) ** 2 + (pl - along * tl) ** 2 <= OVERLAY_RAY_HALF_WIDTH**2
        disc = (pf - tf) ** 2 + (pl - tl) ** 2 <= TARGET_RADIUS**2
        pixels = image_BWW.reshape(image_BWW.shape[0], -1).to(torch.uint8)
        channels = [pixels & 1 > 0, ray, disc]
        return torch.stack(channels, dim=1).float().view(-1, 3, self.width, self.width)


class QHead(nn.Sequential):
    """features -> hidden -> ReLU -> Q(OFF), Q(ON)."""

    def __init__(self, features: int, hidden: int) -> None:
        super().__init__(nn.Linear(features, hidden), nn.ReLU(), nn.Linear(hidden, N_ACTIONS))


FAST_BF16 = torch.backends.cpu.get_cpu_capability() == "AVX512"
"""Whether this CPU's bf16 kernels are fast (AVX-512, AMX). On an AVX2-only AMD EPYC,
`colloidnav bench learner` ran the default network's update at batch 64 4.9x slower with
bf16 autocast than without (24.6 against 120.7 updates/s)."""


class QNetwork(nn.Module):
    """inputs -> image_net, beside goal_net, -> head: observation (image, goal) -> Q (B, 2).

    `bf16` runs the forward pass under bf16 autocast on a CPU with AVX-512 (AMX-BF16 makes
    convolutions and matmuls several times faster there); Q-values come back float32. A CPU
    with AVX2 at most (`FAST_BF16` false) runs float32 whatever `bf16` says: its bf16
    kernels make the learner's update about 5x slower than float32's.
    """

    def __init__(
        self, *, inputs: nn.Module, image_net: nn.Module, image_features: int, hidden: int,
        width: int, bf16: bool, channels_last: bool,
    ) -> None:
        super().__init__()
        self.width = width
        self.bf16 = bf16
        self.channels_last = channels_last
        self.inputs = inputs
        self.image_net = image_net
        self.goal_net = nn.Sequential(nn.Linear(2, GOAL_FEATURES), nn.ReLU())
        self.head = QHead(image_features + GOAL_FEATURES, hidden)
        for module in self.modules():
            if isinstance(module, nn.Conv2d | nn.Linear):
                nn.init.xavier_uniform_(module.weight)  # Glorot uniform, as the paper's code
                if module.bias is not None:
                    nn.init.zeros_(module.bias)
        if channels_last:
            # Module.to takes memory_format at run time; torch's overloads omit it
            self.to(memory_format=torch.channels_last)  # type: ignore[call-overload]

    def forward(self, image: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """image (B, W, W) uint8 or float, goal (B, 2) float -> q_BA float32 (B, 2)."""
        image_BCWW = self.inputs(image, goal)
        if self.channels_last:
            image_BCWW = image_BCWW.contiguous(memory_format=torch.channels_last)
        goal_B2 = goal.float() / self.width
        use_bf16 = self.bf16 and FAST_BF16 and image_BCWW.device.type == "cpu"
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=use_bf16):
            features_BF = torch.cat(
                [self.image_net(image_BCWW).flatten(1), self.goal_net(goal_B2)], dim=1
            )
            return self.head(features_BF).float()

    def _load_from_state_dict(self, state_dict: dict[str, Any], prefix: str,
                              *args: Any, **kwargs: Any) -> None:
        # checkpoints written before the goal branch had its name call it target_net
        old = prefix + "target_net."
        for key in [k for k in state_dict if k.startswith(old)]:
            state_dict[prefix + "goal_net." + key[len(old):]] = state_dict.pop(key)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)


def conv_out(size: int, kernel: int, stride: int, padding: int) -> int:
    return (size + 2 * padding - kernel) // stride + 1


def paper_network(width: int = SENSOR_WIDTH) -> QNetwork:
    """The paper's network: two conv(k2, s1, p1) -> BatchNorm -> ReLU -> MaxPool2 blocks."""
    size = width
    for _ in range(2):
        size = conv_out(size, 2, 1, 1) // 2
    image_net = nn.Sequential(
        nn.Conv2d(1, 32, kernel_size=2, stride=1, padding=1),
        nn.BatchNorm2d(32),
        nn.ReLU(),
        nn.MaxPool2d(2),
        nn.Conv2d(32, 64, kernel_size=2, stride=1, padding=1),
        nn.BatchNorm2d(64),
        nn.ReLU(),
        nn.MaxPool2d(2),
    )
    return QNetwork(
        inputs=ImageOnly(), image_net=image_net, image_features=64 * size * size, hidden=128,
        width=width, bf16=False, channels_last=False,
    )


def fast_network(
    width: int = SENSOR_WIDTH,
    goal_overlay: bool = False,
    channels_out: tuple[int, int] = (16, 32),
    hidden: int = 128,
) -> QNetwork:
    """Non-overlapping strided convolutions 30 -> 10 -> 5 pixels, ~110k parameters, bf16.

    Kernel = stride (3 then 2) makes each convolution a patch-wise matmul, which oneDNN runs
    several times faster than small overlapping kernels, forward and backward; the paper's
    net spends its time on 31x31x32 activations. No BatchNorm: acting and learning see the
    same function, independent of the batch and of train/eval mode.

    Chosen from candidates timed on one (shared) core, Double-DQN updates/s at batch 64.
    Run 1: paper 6.3, paper bf16+channels_last 16.7, overlapping k4s2-k3s2-k3s2 (16-32-32
    channels) 75, the same with BatchNorm 54. Run 2: overlapping 46, k3s3-k2s2 (this one)
    123 (fp32: 114), with 32-64 channels 92, k2s2-k3s3 84, a single k5s5 140. Two layers
    cost little over one and compose 6x6-pixel features. `colloidnav bench learner`
    measures paper against this net.
    """
    inputs = GoalOverlay(width) if goal_overlay else ImageOnly()
    layers: list[nn.Module] = []
    size, channels = width, inputs.channels
    for out_channels, kernel in zip(channels_out, (3, 2), strict=True):
        layers += [nn.Conv2d(channels, out_channels, kernel, stride=kernel), nn.ReLU()]
        size, channels = conv_out(size, kernel, kernel, 0), out_channels
    return QNetwork(
        inputs=inputs, image_net=nn.Sequential(*layers), image_features=channels * size * size,
        hidden=hidden, width=width, bf16=True, channels_last=True,
    )


def fast_ray_network(width: int = SENSOR_WIDTH) -> QNetwork:
    """`fast` with the goal drawn into the image as two extra channels (`GoalOverlay`)."""
    return fast_network(width, goal_overlay=True)
