"""A trained Q-network as a `Policy`, and loading one from a learner checkpoint.

The evaluator and the figure builders read checkpoints here, without importing the learner
service: a checkpoint is a torch file {"learner": {"online": state_dict, "config":
{"network": name, ...}, ...}, "counters": {...}, "config": {...}} (see
services/learner/checkpoint.py, which writes it).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
import torch

from colloidnav.common.agent.network import (
    WeightsMismatch,
    build_network,
    greedy_actions,
    load_numpy_state_dict,
    q_values,
)
from colloidnav.common.agent.qnetwork import QNetwork
from colloidnav.common.choices import canonical_network
from colloidnav.common.params import SENSOR_WIDTH
from colloidnav.common.sim.proxy import DEFAULT_PROXY, PROXY_MODES

_CKPT = re.compile(r"^ckpt-(\d+)\.pt$")


class QNetworkPolicy:
    """Greedy in the learned Q: argmax over Q(OFF), Q(ON) from the body-frame observation.

    `proxy` is the proxy planner the network was trained with (`common.sim.proxy`, a
    checkpoint's env.proxy): `run_episodes` plans its observations' proxy targets with it,
    and a user's own loop gets the same agent from an env made with
    `proxy=policy.proxy` and `policy.act(observation)`.
    """

    needs_image = True

    def __init__(self, net: QNetwork, arch: str, version: int = -1,
                 proxy: str = DEFAULT_PROXY) -> None:
        if proxy not in PROXY_MODES:
            raise ValueError(f"unknown proxy mode {proxy!r}; choose one of "
                             f"{', '.join(PROXY_MODES)}")
        self.net = net.eval()
        self.arch = canonical_network(arch)
        self.version = version
        self.proxy = proxy

    @classmethod
    def untrained(cls, arch: str, seed: int = 0, width: int = SENSOR_WIDTH,
                  proxy: str = DEFAULT_PROXY) -> QNetworkPolicy:
        torch.manual_seed(seed)
        return cls(build_network(arch, width), arch, proxy=proxy)

    @property
    def sensor_width(self) -> int:
        """Width W of the images its network reads."""
        return int(self.net.width)

    def load_weights(self, version: int, arch: str, tensors: dict[str, np.ndarray]) -> None:
        """Act on these weights; WeightsMismatch (the policy unchanged) if they do not fit."""
        net = self.net
        arch = canonical_network(arch)
        if arch != self.arch:
            try:
                net = build_network(arch, self.sensor_width)
            except ValueError as e:  # a network this version does not know
                raise WeightsMismatch(str(e)) from None
        load_numpy_state_dict(net, tensors)
        self.net, self.arch = net.eval(), arch
        self.version = version

    def __call__(
        self, observation: dict[str, np.ndarray], pose: np.ndarray | None = None,
        goal: np.ndarray | None = None,
    ) -> np.ndarray:
        return greedy_actions(self.net, observation["image"], observation["goal_offset"])

    def act(self, observation: dict[str, np.ndarray]) -> int:
        """The greedy action (0 OFF, 1 ON) for one observation of a `ColloidNavEnv`."""
        image = np.asarray(observation["image"], dtype=np.uint8)
        image = image.reshape(1, *image.shape[-2:])
        offset = np.asarray(observation["goal_offset"], dtype=np.float32).reshape(1, 2)
        return int(greedy_actions(self.net, image, offset)[0])

    def q(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        return q_values(self.net, observation["image"], observation["goal_offset"])


def find_checkpoint(path: str | Path) -> Path:
    """A checkpoint file, or the newest one in a checkpoint folder or run folder."""
    path = Path(path)
    if path.is_file():
        return path
    for folder in (path, path / "checkpoints"):
        if folder.is_dir():
            found = sorted(p for p in folder.iterdir() if _CKPT.match(p.name))
            if found:
                return found[-1]
    raise FileNotFoundError(f"no checkpoint (ckpt-*.pt) at {path}")


def load_checkpoint_payload(path: str | Path) -> dict[str, Any]:
    path = find_checkpoint(path)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many kinds for a damaged file
        raise ValueError(f"{path} is not a readable colloidnav checkpoint: {e}") from None
    if not isinstance(payload, dict) or "learner" not in payload:
        raise ValueError(f"{path} is not a colloidnav learner checkpoint")
    return payload


def load_policy(path: str | Path) -> QNetworkPolicy:
    payload = load_checkpoint_payload(path)
    learner = payload["learner"]
    arch = learner["config"]["network"]
    net = build_network(arch, int(learner["config"].get("sensor_width", SENSOR_WIDTH)))
    net.load_state_dict(learner.get("acting", learner["online"]))  # what actors act on
    version = int(payload.get("counters", {}).get("weights_version", learner.get("updates", -1)))
    # a checkpoint without env.proxy was trained on the straight proxy; "seen-sight" is
    # the seen planner's other name
    proxy = (payload.get("config") or {}).get("env", {}).get("proxy", "straight")
    proxy = {"seen-sight": "seen"}.get(proxy, proxy)
    return QNetworkPolicy(net, arch, version, proxy)
