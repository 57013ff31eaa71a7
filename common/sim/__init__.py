"""The simulation: physics, maps (their shapes, generators and families), sensing, reward,
shortest paths, one observation and control step for every caller (`rollout`), episode
tasks, and the Gymnasium environments.

Importing `common.sim` registers the environments `ColloidNav/*-v0` (by entry-point strings,
so that nothing heavy is imported until an environment is made): at once when Gymnasium is
loaded already, else right after Gymnasium's first import, so that a process that never
uses Gymnasium (the replay server) never loads it.
"""

import importlib.abc
import importlib.util
import sys
from collections.abc import Sequence
from importlib.machinery import ModuleSpec
from types import ModuleType

ENV_MAP_NAMES = (
    "FreeSpace",
    "TrainA",
    "TrainB",
    "TrainTraps",
    "Rectangles",
    "Reentrant",
    "Moon",
    "LargeTest",
    "PeriodicSparse",
    "PeriodicDense",
)


def _register_envs() -> None:
    import gymnasium as _gym

    for name in ENV_MAP_NAMES:
        env_id = f"ColloidNav/{name}-v0"
        if env_id not in _gym.registry:
            _gym.register(
                id=env_id,
                entry_point="colloidnav.common.sim.envs:ColloidNavEnv",
                vector_entry_point="colloidnav.common.sim.envs:ColloidNavVectorEnv",
                kwargs={"obstacle_map": name},
            )
    if "ColloidNav/Custom-v0" not in _gym.registry:
        _gym.register(
            id="ColloidNav/Custom-v0",
            entry_point="colloidnav.common.sim.envs:make_custom_env",
            vector_entry_point="colloidnav.common.sim.envs:make_custom_vector_env",
        )


class _RegisterAfterGymnasium(importlib.abc.MetaPathFinder):
    """Finds `gymnasium` as the other finders do; once its module has run, registers the
    environments and leaves `sys.meta_path`."""

    def __init__(self) -> None:
        self._finding = False

    def find_spec(
        self, name: str, path: Sequence[str] | None, target: ModuleType | None = None
    ) -> ModuleSpec | None:
        if name != "gymnasium" or self._finding:
            return None
        self._finding = True
        try:
            spec = importlib.util.find_spec(name)
        finally:
            self._finding = False
        loader = spec.loader if spec is not None else None
        if loader is not None:
            run = loader.exec_module

            def exec_module(module: ModuleType) -> None:
                run(module)
                if self in sys.meta_path:
                    sys.meta_path.remove(self)
                _register_envs()

            loader.exec_module = exec_module  # type: ignore[method-assign]
        return spec


if "gymnasium" in sys.modules:
    _register_envs()
else:
    sys.meta_path.insert(0, _RegisterAfterGymnasium())
