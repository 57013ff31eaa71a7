"""What every figure builder shares: the policy under test, physics, work sizes, seeds,
progress on stderr, and small helpers for writing figures and their data."""

from __future__ import annotations

import csv
import math
import sys
import time
import zlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from colloidnav.common.baselines.policies import Policy
from colloidnav.common.config import EnvConfig
from colloidnav.common.params import PhysicsParams

ON_COLOUR = "#d62728"  # red: propulsion ON (the paper's colour code)
OFF_COLOUR = "#daa520"  # gold: propulsion OFF
PATH_COLOUR = "0.45"  # grey: the shortest geometric path


@dataclass(frozen=True)
class Sizes:
    """How much work each figure does; `QUICK` for tests and smoke runs, `DEFAULT` for a report."""

    trajectory_steps: int
    displacement_runs: int
    lengths: tuple[float, ...]
    """L_s (a) of Fig. 3's tasks."""
    length_runs: int
    """runs per L_s (random initial orientation)."""
    length_max_steps: int
    obstacle_crop: int
    """side (a) of the LargeTest crop Fig. 3 plans the MDP on."""
    mdp_bins: int
    mdp_jump_samples: int
    mdp_resim_samples: int
    msd_particles: int
    msd_time: float
    """length of each directed-transport run, tau."""
    tsne_points: int
    field_step: int
    """grid step (a) of the Fig. 5b value field."""
    rule_step: float
    """grid step (a) of the body-frame goal offsets the rule is fitted on."""
    success_episodes: int
    success_max_steps: int


QUICK = Sizes(
    trajectory_steps=60, displacement_runs=40, lengths=(10.0, 20.0), length_runs=4,
    length_max_steps=200, obstacle_crop=30, mdp_bins=8, mdp_jump_samples=200,
    mdp_resim_samples=4, msd_particles=3, msd_time=4.0, tsne_points=80, field_step=16,
    rule_step=3.0, success_episodes=4, success_max_steps=100,
)
DEFAULT = Sizes(
    trajectory_steps=2000, displacement_runs=4000,
    lengths=(10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0, 90.0, 100.0), length_runs=100,
    length_max_steps=3000, obstacle_crop=100, mdp_bins=16, mdp_jump_samples=4000,
    mdp_resim_samples=64, msd_particles=20, msd_time=1000.0, tsne_points=2500, field_step=2,
    rule_step=0.5, success_episodes=200, success_max_steps=EnvConfig().max_episode_steps,
)


class Progress:
    """One line per step on stderr, with the time since the evaluation started."""

    def __init__(self, quiet: bool = False) -> None:
        self.t0 = time.perf_counter()
        self.quiet = quiet

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def __call__(self, message: str) -> None:
        if not self.quiet:
            print(f"report [{self.elapsed():7.1f} s] {message}", file=sys.stderr, flush=True)


@dataclass
class Context:
    policy: Policy
    policy_name: str
    """'drl', 'rule' or 'always-on': what the figures show."""
    params: PhysicsParams
    out: Path
    sizes: Sizes
    seed: int = 0
    skip_mdp: bool = False
    quick: bool = False
    progress: Progress = field(default_factory=Progress)
    method: str | None = None
    """the evaluated run's method ('with teacher (geodesic)', ...); None for a reference
    policy."""
    baseline: Policy | None = None
    """a second trained agent (`--baseline`) scored beside the policy on the success maps."""
    baseline_method: str | None = None

    def save(self, fig: Any, name: str) -> None:
        """Write `fig` as OUT/name (at screen resolution for --quick: half the time)."""
        save_figure(fig, self.path(name), dpi=60 if self.quick else 130)

    @property
    def q_policy(self) -> Any | None:
        """The policy if it has Q-values (a `QNetworkPolicy`), else None."""
        return self.policy if hasattr(self.policy, "q") and hasattr(self.policy, "net") else None

    @property
    def label(self) -> str:
        return {"drl": "DRL", "rule": "rule (Eq. 3)", "always-on": "always ON"}.get(
            self.policy_name, self.policy_name)

    @property
    def agent_label(self) -> str:
        """The policy under test with its training method: 'DRL, with teacher (geodesic)'."""
        return f"{self.label}, {self.method}" if self.method else self.label

    @property
    def baseline_label(self) -> str | None:
        if self.baseline is None:
            return None
        return f"baseline DRL, {self.baseline_method or 'method not recorded'}"

    @property
    def vmax_tau(self) -> float:
        """vmax * tau in a (tau = 1 in reduced units)."""
        return self.params.vmax

    def rng(self, tag: str) -> np.random.Generator:
        """A generator fixed by the evaluation seed and the step's name: steps don't share
        streams, so running one alone (--only) gives the same numbers as the full report."""
        return np.random.default_rng([self.seed, zlib.crc32(tag.encode())])

    def path(self, name: str) -> Path:
        return self.out / name


def write_csv(path: Path, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)


def finite_or_none(value: float | None) -> float | None:
    """A JSON-safe float: None for nan/inf."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def new_figure(*args: Any, **kw: Any):  # type: ignore[no-untyped-def]
    """matplotlib on the Agg backend (no display), imported only when a figure is drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kw.setdefault("layout", "constrained")
    return plt.subplots(*args, **kw)


def save_figure(fig: Any, path: Path, dpi: int = 130) -> None:
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=dpi)
    plt.close(fig)


def draw_map(ax: Any, obstacle_map: Any) -> None:
    """Obstacles in dark grey, y up (grid row 0 at the bottom), axes in a."""
    if not getattr(obstacle_map, "unbounded", False):
        ax.imshow(obstacle_map.grid, origin="lower", cmap="Greys", vmin=0, vmax=1.6,
                  extent=(0, obstacle_map.width, 0, obstacle_map.height),
                  interpolation="nearest")
    ax.set_aspect("equal")
    ax.set_xlabel("x (a)")
    ax.set_ylabel("y (a)")
