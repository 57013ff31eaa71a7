"""Q-networks by name, batched greedy acting, and weights as numpy arrays for the wire.

Networks (`NETWORKS`; the parts they are built from: `common.agent.qnetwork`):
- `paper`: the authors' architecture (their Supplemental Material: two conv(k2) ->
  BatchNorm -> ReLU -> MaxPool blocks, an MLP head), fp32.
- `strided` (formerly `fast`): non-overlapping strided convolutions, no BatchNorm (train and
  eval behave the same), bf16 autocast on the CPU and channels_last; many times faster.
- `goal-overlay` (the default; formerly `fast-ray`): `strided` whose convolutions also see
  the goal drawn into the
  image (the straight segment towards it and its disc), so that "the way to the goal is
  blocked by this wall" is a local image feature rather than something the MLP head must
  compose from two separate branches. Same observation, a different input encoding.

Acting always runs in eval mode under `torch.inference_mode` (`q_values`, `greedy_actions`):
BatchNorm uses its running statistics and never updates them while acting.
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import contextmanager
from typing import Any

import numpy as np
import torch
from torch import nn

from colloidnav.common.agent.qnetwork import QNetwork, fast_network, fast_ray_network, paper_network
from colloidnav.common.choices import canonical_network
from colloidnav.common.config import retired_network_message
from colloidnav.common.params import SENSOR_WIDTH

NETWORKS: dict[str, Callable[[int], QNetwork]] = {
    "paper": paper_network, "strided": fast_network, "goal-overlay": fast_ray_network,
}
DEFAULT_NETWORK = "goal-overlay"


def build_network(name: str = DEFAULT_NETWORK, width: int = SENSOR_WIDTH) -> QNetwork:
    """Network `name` (or an earlier name of it) for images of `width` x `width` pixels
    (env.sensor_width)."""
    name = canonical_network(name)
    try:
        builder = NETWORKS[name]
    except KeyError:
        retired = retired_network_message(name)
        raise ValueError(retired or f"unknown network {name!r}; choose one of "
                         f"{sorted(NETWORKS)}") from None
    if width < 6 or (name != "paper" and width % 6 != 0):
        raise ValueError(f"network {name!r} needs a sensor width that is a multiple of 6 "
                         f"(its strides 3 then 2), not {width}")
    return builder(width)


# --- acting -----------------------------------------------------------------------------


@contextmanager
def evaluating(net: nn.Module):  # type: ignore[no-untyped-def]
    """Eval mode for the duration (BatchNorm on running stats), then the previous mode."""
    was_training = net.training
    net.eval()
    try:
        yield net
    finally:
        net.train(was_training)


def _device_of(net: nn.Module) -> torch.device:
    return next(net.parameters()).device


def q_values(net: nn.Module, image_u8: np.ndarray, goal_f32: np.ndarray) -> np.ndarray:
    """Q-values float32 (B, 2) for a batch of observations (images, body-frame goal
    offsets), eval mode, no autograd."""
    device = _device_of(net)
    with evaluating(net), torch.inference_mode():
        image = torch.as_tensor(np.ascontiguousarray(image_u8), device=device)
        goal = torch.as_tensor(np.asarray(goal_f32, dtype=np.float32), device=device)
        return net(image, goal).cpu().numpy()


def greedy_actions(net: nn.Module, image_u8: np.ndarray, goal_f32: np.ndarray) -> np.ndarray:
    """argmax_a Q(obs, a) as int64 (B,) (0 = OFF, 1 = ON)."""
    return q_values(net, image_u8, goal_f32).argmax(axis=1).astype(np.int64)


# --- weights on the wire ------------------------------------------------------------------


def state_dict_to_numpy(net: nn.Module) -> dict[str, np.ndarray]:
    """Parameters and buffers (BatchNorm running stats too) as CPU numpy arrays."""
    return {k: v.detach().cpu().numpy().copy() for k, v in net.state_dict().items()}


class WeightsMismatch(RuntimeError):
    """Well-formed weights that do not fit a network: other tensor names or shapes (another
    network or sensor width), or a network this process cannot act with."""


def check_fits(net: nn.Module, arrays: dict[str, Any]) -> None:
    """Raise WeightsMismatch unless `arrays` has exactly `net`'s tensor names and shapes."""
    expected = {k: tuple(v.shape) for k, v in net.state_dict().items()}
    given = {k: tuple(np.shape(v)) for k, v in arrays.items()}
    if given == expected:
        return
    missing, extra = sorted(expected.keys() - given.keys()), sorted(given.keys() - expected.keys())
    if missing or extra:
        raise WeightsMismatch(f"tensor names differ ({len(missing)} missing, e.g. "
                              f"{(missing or ['-'])[0]}; {len(extra)} unknown, e.g. "
                              f"{(extra or ['-'])[0]})")
    name = next(k for k in expected if expected[k] != given[k])
    raise WeightsMismatch(f"{name} has shape {list(given[name])}, this network's is "
                          f"{list(expected[name])}")


def load_numpy_state_dict(net: nn.Module, arrays: dict[str, Any]) -> None:
    """Inverse of `state_dict_to_numpy`. Weights that do not fit raise WeightsMismatch and
    leave `net` as it was (torch alone would copy the tensors that fit, then raise)."""
    check_fits(net, arrays)
    # torch.tensor copies: arrays decoded from a message are read-only views of its buffer.
    net.load_state_dict({k: torch.tensor(np.asarray(v)) for k, v in arrays.items()}, strict=True)
