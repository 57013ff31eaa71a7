"""Names that config settings choose among, kept free of heavy imports.

`common.config` validates against these without importing torch; tests check that each
tuple matches the registry it mirrors (e.g. NETWORK_NAMES and common.agent.network.NETWORKS).
"""

from __future__ import annotations

import re

NETWORK_NAMES = (
    "paper",
    "strided",
    "goal-overlay",
)
"""learner.network: the keys of common.agent.network.NETWORKS."""

NETWORK_ALIASES = {"fast": "strided", "fast-ray": "goal-overlay"}
"""Earlier names of the networks, still read (config files, checkpoints, weights)."""


def canonical_network(name: str) -> str:
    """A network's name as this version spells it (earlier names mapped to today's)."""
    return NETWORK_ALIASES.get(name, name)

DEVICE_PATTERN = re.compile(r"cpu|auto|cuda(:\d+)?|mps")
"""learner.device: cpu, cuda, cuda:N, auto (cuda when available), mps."""

PROXY_MODES = ("seen", "straight")
"""env.proxy: the keys of common.sim.proxy.make_proxy (common.sim.proxy.PROXY_MODES)."""

TEACHERS = ("geodesic", "proxy", "none")
"""actor.teacher: the geodesic teacher or the cone towards the seen proxy
(common.baselines.teacher), or none (the paper's method)."""
