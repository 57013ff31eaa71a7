"""A trained greedy policy as a file that other runtimes run: its Q-network exported to ONNX
or TorchScript (`export_network`), and the JSON sidecar that says what the network reads
and returns (`observation_spec`).

The exported graph takes
- "image": uint8 (B, W, W), 1 where the body-frame view shows an obstacle, 0 elsewhere;
- "goal": float32 (B, 2), the body-frame offset (forward, left) in a of the proxy target,
and returns "q": float32 (B, 2), Q(OFF) and Q(ON); the greedy action is its argmax.
It is the checkpoint's network in float32 with only torch operations (the goal overlay of
`goal-overlay` drawn by torch, not numba), so its Q-values match the checkpoint's to float
rounding.
"""

from __future__ import annotations

import copy
import warnings
from pathlib import Path
from typing import Any

import torch
from torch import nn

from colloidnav.common.agent.qnetwork import GoalOverlay, QNetwork
from colloidnav.common.params import PROXY_RADIUS, TARGET_RADIUS, physics_preset

FORMATS = ("onnx", "torchscript")
SIDECAR_VERSION = 1
ONNX_OPSET = 18


class PortableQ(nn.Module):
    """The network as exported: float32 weights in the default memory format, no autocast,
    torch operations only; (image uint8 (B, W, W), goal float32 (B, 2)) -> Q (B, 2)."""

    def __init__(self, net: QNetwork) -> None:
        super().__init__()
        net = copy.deepcopy(net).float().eval()
        net.to(memory_format=torch.contiguous_format)  # type: ignore[call-overload]
        net.bf16 = False
        net.channels_last = False
        if isinstance(net.inputs, GoalOverlay):
            net.inputs.torch_only = True
        self.net = net
        self.width = int(net.width)

    def forward(self, image: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        return self.net(image, goal)


def example_inputs(width: int, batch: int = 4) -> tuple[torch.Tensor, torch.Tensor]:
    """Inputs to trace with: random views and goals within the proxy radius."""
    g = torch.Generator().manual_seed(0)
    image = (torch.rand(batch, width, width, generator=g) < 0.2).to(torch.uint8)
    goal = (torch.rand(batch, 2, generator=g) * 2 - 1) * PROXY_RADIUS * 0.7
    return image, goal


def export_network(net: QNetwork, fmt: str, out: Path) -> None:
    """Write `net` (eval mode) to `out` as ONNX (batch dimension dynamic) or TorchScript."""
    if fmt not in FORMATS:
        raise ValueError(f"unknown export format {fmt!r}; choose one of {', '.join(FORMATS)}")
    model = PortableQ(net)
    args = example_inputs(model.width)
    out.parent.mkdir(parents=True, exist_ok=True)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the exporters' notes on their own deprecations
        if fmt == "torchscript":
            traced = torch.jit.trace(model, args, check_trace=False)
            traced.save(str(out))
            return
        try:
            import onnx  # noqa: F401  (torch's exporter needs it)
        except ImportError:
            raise ValueError("ONNX export needs the onnx package: "
                             "pip install 'colloidnav[export]'") from None
        torch.onnx.export(
            model, args, str(out), input_names=["image", "goal"], output_names=["q"],
            dynamic_axes={"image": {0: "batch"}, "goal": {0: "batch"}, "q": {0: "batch"}},
            opset_version=ONNX_OPSET, dynamo=False,
        )


def observation_spec(width: int, proxy: str, physics: str,
                     max_episode_steps: int) -> dict[str, Any]:
    """What the exported network reads and returns, and how to act with it."""
    half = 0.5 * (width - 1)
    return {
        "sidecar_version": SIDECAR_VERSION,
        "inputs": {
            "image": {
                "dtype": "uint8", "shape": ["batch", width, width],
                "meaning": "1 where the body-frame view shows an obstacle (or off the map), "
                           "0 free; one pixel per a",
                "layout": f"pixel [r, c] sits at body-frame (forward, left) = "
                          f"(c - {half}, r - {half}) a from the particle's centre; forward "
                          "is the particle's heading, left 90 degrees anticlockwise of it",
                "sensor_width_a": width,
            },
            "goal": {
                "dtype": "float32", "shape": ["batch", 2],
                "meaning": "body-frame (forward, left) offset in a of the proxy target, "
                           f"at most proxy_radius ({PROXY_RADIUS:g} a) away",
            },
        },
        "outputs": {"q": {"dtype": "float32", "shape": ["batch", 2],
                          "meaning": "Q(OFF), Q(ON)"}},
        "actions": {"0": "OFF (no propulsion)", "1": "ON (self-propulsion at vmax)"},
        "greedy_action": "argmax over q",
        "proxy": {
            "mode": proxy, "radius_a": PROXY_RADIUS,
            "meaning": {
                "seen": "the farthest point of the first proxy_radius of the shortest way "
                        "to the target through what the particle's own views showed it "
                        "this episode (unseen cells free) that it can see, at the way's "
                        "length; the straight one where the straight line crosses "
                        "nothing seen",
                "straight": "the target, clipped to proxy_radius along the straight line",
            }[proxy],
        },
        "target_radius_a": TARGET_RADIUS,
        "control_step_tau": physics_preset(physics).control_interval,
        "max_episode_steps": max_episode_steps,
        "physics": physics,
    }
