"""colloidnav: colloidal robots that learn to navigate unknown obstacle fields.

Everything the project installs lives under this one import name: the shared code as
`colloidnav.common` (simulation, wire, agent, baselines) and the services as
`colloidnav.services`. Importing `colloidnav` registers the Gymnasium environments
`ColloidNav/<Map>-v0` (and `gym.make("colloidnav:ColloidNav/Moon-v0")` imports it for you).

The names a user programs against (docs/api.md), loaded on first use so that `import
colloidnav` stays light:

- `load_policy(run_or_checkpoint)`: the greedy policy of a trained run;
- `QNetworkPolicy`: what it returns (`.act(obs)` -> 0 OFF / 1 ON per particle);
- `run_episodes(policy, map, starts, goals, params, rng)`: N episodes side by side;
- `sample_tasks(map, n, rng, distance_range)`: the evaluator's random start-goal tasks;
- `get_map(name)` (a named map, or a map file), `load_map(path)` (a map file),
  `PhysicsParams`, `physics_preset(name)`, `ENV_IDS`, `__version__`;
- `DEFAULT_POLICY`: the shipped trained policy, an ONNX file with its sidecar
  (`DEFAULT_POLICY.json`; docs/deploy-policy.md runs it with onnxruntime alone).
"""

from __future__ import annotations

import importlib
from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as _package_version
from pathlib import Path
from typing import Any

from colloidnav.common.sim import ENV_MAP_NAMES

try:
    __version__ = _package_version("colloidnav")
except PackageNotFoundError:  # a source tree that was never installed
    __version__ = "unknown"

ENV_IDS = tuple(f"ColloidNav/{name}-v0" for name in (*ENV_MAP_NAMES, "Custom"))
"""The registered Gymnasium environment ids."""

DEFAULT_POLICY = Path(__file__).parent / "policies" / "default.onnx"
"""The default run's greedy policy exported to ONNX (`colloidnav export`); its sidecar
DEFAULT_POLICY.json (beside it, `default.onnx.json`) gives the observation spec and the
run's commit, config and scores."""

_PUBLIC = {
    "load_policy": "colloidnav.common.agent.policy",
    "QNetworkPolicy": "colloidnav.common.agent.policy",
    "run_episodes": "colloidnav.common.baselines.policies",
    "sample_tasks": "colloidnav.common.sim.tasks",
    "get_map": "colloidnav.common.sim.mapgen",
    "load_map": "colloidnav.common.sim.maps",
    "PhysicsParams": "colloidnav.common.params",
    "physics_preset": "colloidnav.common.params",
}

__all__ = ["DEFAULT_POLICY", "ENV_IDS", "__version__", *_PUBLIC]


def __getattr__(name: str) -> Any:
    module = _PUBLIC.get(name)
    if module is None:
        raise AttributeError(f"module 'colloidnav' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
