"""The learner's update: Double DQN (the paper's rule) with DQfD's large-margin loss, one
`update(batch)` at a time.

    y       = R + gamma^n (1 - terminated) Q_target(s_n, argmax_a Q_online(s_n, a))
                                                        (`common.learning.targets`)
    loss    = mean_i  w_i * (Q_online(s_i, a_i) - y_i)^2
            + lambda * the large-margin loss on teacher-labelled transitions
                                                        (`common.learning.losses`)

R, n, terminated and s_n come with the batch: the replay built them at sample time
(`common.learning.returns`). `w` are the importance weights of prioritised replay (1 for
uniform); the priorities sent back are |Q_online(s, a) - y|, plus the margin loss where a
teacher labelled s.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from torch import nn

from colloidnav.common.agent.network import NETWORKS, build_network, evaluating
from colloidnav.common.agent.qnetwork import N_ACTIONS
from colloidnav.common.choices import canonical_network
from colloidnav.common.config import LearnerConfig, ReplayConfig
from colloidnav.common.learning.losses import LargeMarginLoss, NoMarginLoss, Prediction
from colloidnav.common.learning.targets import DoubleDQNTarget, Transitions
from colloidnav.common.params import SENSOR_WIDTH
from colloidnav.common.wire.protocol import NO_LABEL

BATCH_FIELDS = (
    "image", "goal_offset", "action", "reward", "next_image", "next_goal_offset", "terminated",
)
"""Required batch fields; `n_steps` (default 1), `weights` (default 1), `teacher_action`
(default NO_LABEL) and `ids` are optional."""
MAX_N_STEPS = ReplayConfig().n_step
"""Default largest `n_steps` of a batch (replay.n_step's default)."""


def check_config(cfg: LearnerConfig) -> None:
    """ValueError unless the learner settings are usable."""
    if cfg.network not in NETWORKS:
        raise ValueError(f"unknown network {cfg.network!r}; choose one of {sorted(NETWORKS)}")
    for name in ("target_tau", "acting_tau"):
        if not 0.0 <= getattr(cfg, name) <= 1.0:
            raise ValueError(f"{name} must be in [0, 1] (0 = off), not {getattr(cfg, name)}")
    if cfg.target_update_period < 1:
        raise ValueError("target_update_period must be >= 1")
    if cfg.margin < 0.0 or cfg.margin_weight < 0.0:
        raise ValueError("margin and margin_weight must be >= 0")


def make_margin_loss(cfg: LearnerConfig) -> LargeMarginLoss | NoMarginLoss:
    if cfg.margin_weight > 0:
        return LargeMarginLoss(cfg.margin, cfg.margin_weight)
    return NoMarginLoss()


def resolve_device(name: str) -> torch.device:
    """CPU by default; CUDA only when asked for, with a clear error when it is not there."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(name)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise RuntimeError(
            f"device {name!r} requested but CUDA is not available to this torch "
            f"({torch.__version__}); use --device cpu"
        )
    return device


def _field(batch: Any, name: str, default: Any = None) -> Any:
    """Read a field from a mapping or from any object with attributes (e.g. SampleBatch)."""
    value = batch.get(name) if isinstance(batch, Mapping) else getattr(batch, name, None)
    if value is None:
        if default is None:
            raise KeyError(f"batch has no field {name!r}")
        return default
    return value


def _polyak(average: nn.Module, source: nn.Module, tau: float) -> None:
    """average <- (1 - tau) average + tau source, parameter by parameter."""
    with torch.no_grad():
        new = source.state_dict()
        for name, value in average.state_dict().items():
            if value.is_floating_point():
                value.lerp_(new[name], tau)
            else:  # e.g. BatchNorm's num_batches_tracked
                value.copy_(new[name])


class DoubleDQN:
    """Online and target Q-networks with their Adam optimiser; `update(batch)` is one step.

    `DoubleDQN()` is the learner `colloidnav train` runs: the defaults are
    `common.config.LearnerConfig`'s, the image width `env.sensor_width`'s, the largest
    `n_steps` a batch may hold `replay.n_step`'s (`max_n_steps`). The target
    network follows the online one by Polyak averaging (`target_tau`; 0: hard copies every
    `target_update_period` updates); actors and the evaluator get `acting`, a slower
    average of the online net (`acting_tau`; 0: the online net itself).
    """

    def __init__(
        self, *, config: LearnerConfig | None = None, sensor_width: int = SENSOR_WIDTH,
        max_n_steps: int = MAX_N_STEPS,
    ) -> None:
        config = config or LearnerConfig()
        self.config = config = dataclasses.replace(config,
                                                   network=canonical_network(config.network))
        check_config(config)
        self.sensor_width = sensor_width
        if max_n_steps < 1:
            raise ValueError(f"max_n_steps must be >= 1, not {max_n_steps}")
        self.max_n_steps = max_n_steps
        self.ranges: dict[str, tuple[int, int, int | None]] = {
            "action": (0, N_ACTIONS - 1, None),
            "teacher_action": (0, N_ACTIONS - 1, NO_LABEL),
            "n_steps": (1, max_n_steps, None),
        }
        """Integer field -> (lowest, highest, one more allowed value) of a usable batch."""
        self.device = resolve_device(config.device)
        with torch.random.fork_rng(devices=[]):  # seed the init without touching global RNG
            torch.manual_seed(config.seed)
            self.online = build_network(config.network, sensor_width)
        self.online.bf16 = config.bf16
        self.online.to(self.device).train()
        self.target_net = copy.deepcopy(self.online).eval().requires_grad_(False)
        self.acting = (
            copy.deepcopy(self.online).eval().requires_grad_(False)
            if config.acting_tau > 0 else self.online
        )
        fused = self.device.type in ("cpu", "cuda")  # one kernel for all parameters
        self.optimizer = torch.optim.Adam(self.online.parameters(), lr=config.lr, fused=fused)
        self.td_target = DoubleDQNTarget(config.gamma)
        self.margin_loss = make_margin_loss(config)
        self.updates = 0

    def update(self, batch: Any) -> dict[str, Any]:
        """One gradient step on `batch`; returns loss, mean_q, grad_norm and abs td_errors.

        A batch with a NaN or inf ("batch") or with an action, teacher action or step count
        out of range ("range"; `ranges`), or a step whose loss or gradient norm is not
        finite ("loss", "gradient"), is skipped: nothing changes (no step, no target update,
        `updates` stays) and the result holds `skipped`, the reason, and no td_errors."""
        t = self._transitions(batch)
        if isinstance(t, str):  # before any forward pass: BatchNorm statistics stay clean
            return self._skipped(t)
        with torch.no_grad(), evaluating(self.online):
            y_B = self.td_target(self.online, self.target_net, t)
        q_BA = self.online(t.image, t.goal_offset)
        pred = Prediction(q_BA, q_BA.gather(1, t.action[:, None]).squeeze(1), t.action)
        loss = (t.weights * (pred.q_B - y_B) ** 2).mean()
        priority_B = (pred.q_B.detach() - y_B).abs().float()
        loss, priority_B, stats = self.margin_loss.add_to(loss, priority_B, pred, t)

        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = nn.utils.clip_grad_norm_(self.online.parameters(), self.config.grad_clip)
        finite_loss, finite_grad = torch.stack(
            [torch.isfinite(loss.detach()), torch.isfinite(grad_norm)]
        ).tolist()  # one device sync for both checks
        if not (finite_loss and finite_grad):
            self.optimizer.zero_grad(set_to_none=True)
            return self._skipped("loss" if not finite_loss else "gradient", loss, grad_norm)
        self.optimizer.step()
        self.updates += 1
        self._update_target()
        if self.acting is not self.online:
            _polyak(self.acting, self.online, self.config.acting_tau)
        return {
            "loss": float(loss.detach()),
            "mean_q": float(pred.q_B.detach().mean()),
            "grad_norm": float(grad_norm),
            "td_errors": priority_B.cpu().numpy(),
            **stats,
        }

    def _skipped(
        self, reason: str, loss: torch.Tensor | None = None, grad_norm: torch.Tensor | None = None
    ) -> dict[str, Any]:
        return {
            "skipped": reason,
            "loss": float("nan") if loss is None else float(loss.detach()),
            "mean_q": float("nan"),
            "grad_norm": float("nan") if grad_norm is None else float(grad_norm),
        }

    def weights_finite(self) -> bool:
        """Whether every floating tensor of the online, target and acting networks (buffers
        such as BatchNorm statistics included) is finite; one device sync."""
        tensors = [
            t
            for net in {id(n): n for n in (self.online, self.target_net, self.acting)}.values()
            for t in net.state_dict().values()
            if t.is_floating_point()
        ]
        if not tensors:
            return True
        return bool(torch.stack([torch.isfinite(t).all() for t in tensors]).all())

    def _update_target(self) -> None:
        if self.config.target_tau == 0:
            if self.updates % self.config.target_update_period == 0:
                self.target_net.load_state_dict(self.online.state_dict())
            return
        _polyak(self.target_net, self.online, self.config.target_tau)

    def _in_range(self, name: str, array: np.ndarray) -> bool:
        """Whether an integer field holds only whole values of its range (`ranges`)."""
        rule = self.ranges.get(name)
        if rule is None:
            return True
        if array.dtype.kind not in "iub" and not (
            array.dtype.kind == "f" and np.array_equal(array, np.trunc(array))
        ):
            return False
        low, high, extra = rule
        ok = (array >= low) & (array <= high)
        if extra is not None:
            ok |= array == extra
        return bool(ok.all())

    def _transitions(self, batch: Any) -> Transitions | str:
        """The batch as tensors on the device, or why it is unusable: "batch" if a float
        field holds a NaN or inf, "range" if an integer field is out of its range."""
        fields: dict[str, tuple[torch.dtype | None, float | None]] = {
            "image": (None, None), "goal_offset": (torch.float32, None),
            "action": (torch.int64, None), "reward": (torch.float32, None),
            "next_image": (None, None), "next_goal_offset": (torch.float32, None),
            "terminated": (torch.float32, None), "n_steps": (torch.float32, 1.0),
            "weights": (torch.float32, 1.0), "teacher_action": (torch.int64, NO_LABEL),
        }
        tensors, finite, in_range = {}, True, True
        for name, (dtype, default) in fields.items():
            value = _field(batch, name, default)
            if np.isscalar(value):  # an absent optional field: broadcast its default
                value = np.full(len(_field(batch, "action")), value, dtype=np.float32)
            array = np.ascontiguousarray(value)
            if array.dtype.kind == "f" and not np.isfinite(array).all():
                finite = False
            elif not self._in_range(name, array):  # a bad action would fail the gather
                in_range = False
            if not array.flags.writeable:  # e.g. decoded from a message; torch wants to own it
                array = array.copy()
            tensor = torch.as_tensor(array)
            tensors[name] = tensor.to(device=self.device, dtype=dtype or tensor.dtype,
                                      non_blocking=True)
        if not finite:
            return "batch"
        return Transitions(**tensors) if in_range else "range"

    # --- state for checkpoints -----------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """Networks ("target": the target network), optimiser, update count and settings."""
        return {
            "online": self.online.state_dict(),
            "target": self.target_net.state_dict(),
            "acting": self.acting.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "updates": self.updates,
            "config": {**dataclasses.asdict(self.config), "sensor_width": self.sensor_width},
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        if canonical_network(state["config"]["network"]) != self.config.network:
            raise ValueError(
                f"checkpoint holds network {state['config']['network']!r}, "
                f"this learner builds {self.config.network!r}"
            )
        width = int(state["config"].get("sensor_width", SENSOR_WIDTH))
        if width != self.sensor_width:
            raise ValueError(
                f"checkpoint's network reads {width} x {width} images, "
                f"this learner's {self.sensor_width} (env.sensor_width)"
            )
        self.online.load_state_dict(state["online"])
        self.target_net.load_state_dict(state["target"])
        if self.acting is not self.online:
            self.acting.load_state_dict(state.get("acting", state["online"]))
        self.optimizer.load_state_dict(state["optimizer"])
        self.updates = int(state["updates"])
