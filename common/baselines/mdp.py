"""The model-based MDP baseline: plan on the known map, then act like any other policy.

`solve_map` discretises the map (`common.baselines.mdp_model`), solves for the minimum
expected arrival time (`common.baselines.mdp_solve`) and returns an `MDPResult`;
`MDPResult.save` writes an npz that `MDPPolicy.load` reads back to drive the continuous
simulator.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from colloidnav.common.baselines.mdp_model import (
    Lattice,
    bin_of,
    lattice_of,
    target_states,
    transition_matrix,
)
from colloidnav.common.baselines.mdp_solve import value_iteration
from colloidnav.common.params import TARGET_RADIUS, PhysicsParams
from colloidnav.common.sim.physics import GridMap


@dataclass(frozen=True)
class MDPResult:
    grid: np.ndarray
    """bool (rows, cols): the 1 a lattice planned on (True = obstacle)."""
    periodic: bool
    target: np.ndarray
    """float64 (2,): world (x, y) of the target."""
    policy: np.ndarray
    """uint8 (rows, cols, bins): optimal action per cell and orientation bin (0 on obstacles)."""
    values: np.ndarray
    """float32 (rows, cols, bins): expected arrival time in control steps (inf: unreachable or
    obstacle)."""
    params: PhysicsParams
    stats: dict

    @property
    def bins(self) -> int:
        return self.policy.shape[2]

    @property
    def values_tau(self) -> np.ndarray:
        return self.values * np.float32(self.params.control_interval)

    def save(self, path: str | Path) -> None:
        np.savez_compressed(
            path,
            grid=self.grid,
            periodic=np.bool_(self.periodic),
            target=self.target,
            policy=self.policy,
            values=self.values,
            values_tau=self.values_tau,
            bins=np.int64(self.bins),
            params=json.dumps(dataclasses.asdict(self.params)),
            stats=json.dumps(self.stats),
        )

    @classmethod
    def load(cls, path: str | Path) -> MDPResult:
        with np.load(path) as f:
            return cls(
                grid=f["grid"],
                periodic=bool(f["periodic"]),
                target=f["target"],
                policy=f["policy"],
                values=f["values"],
                params=PhysicsParams(**json.loads(str(f["params"]))),
                stats=json.loads(str(f["stats"])),
            )

    def value_at(self, pose: np.ndarray) -> np.ndarray:
        """Expected arrival time (control steps) of the state each pose (N, 3) falls in."""
        r, c, b = _state_of(pose, self.grid.shape, self.periodic, self.bins)
        return self.values[r, c, b]


def _state_of(
    pose: np.ndarray, shape: tuple[int, ...], periodic: bool, bins: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(row, col, orientation bin) int arrays (N,) of the lattice state each pose falls in."""
    pose = np.asarray(pose, dtype=np.float64).reshape(-1, 3)
    nr, nc = shape
    c = np.floor(pose[:, 0]).astype(np.int64)
    r = np.floor(pose[:, 1]).astype(np.int64)
    if periodic:
        r, c = r % nr, c % nc
    else:  # a pose off the lattice uses the nearest edge cell
        r, c = np.clip(r, 0, nr - 1), np.clip(c, 0, nc - 1)
    return r, c, bin_of(pose[:, 2], bins)


def solve_map(
    obstacle_map: GridMap,
    target: tuple[float, float],
    params: PhysicsParams,
    *,
    bins: int = 16,
    size: tuple[int, int] | None = None,
    seed: int = 0,
    jump_samples: int = 4000,
    resim_threshold: float | None = 0.02,
    resim_samples: int = 64,
    tol: float = 1e-3,
    max_iter: int = 20_000,
    verbose: bool = False,
) -> MDPResult:
    """Plan the minimum-expected-time policy to `target` on a known map.

    size = (cols, rows) bounds free space (and may crop any map); bins >= 1 orientation bins.
    resim_threshold = None uses the free-space jumps everywhere (blocked ones stay put).
    """
    t0 = time.perf_counter()
    lattice = lattice_of(obstacle_map, size)
    rng = np.random.default_rng(seed)
    targets = target_states(lattice, target, bins)
    if not targets.any():
        raise ValueError(f"no free cell centre within {TARGET_RADIUS} a of target {target}")
    matrices, resimulated = [], []
    for action in (0, 1):
        m, n = transition_matrix(
            lattice, action, params, bins=bins, rng=rng, jump_samples=jump_samples,
            resim_threshold=resim_threshold, resim_samples=resim_samples, verbose=verbose,
        )
        matrices.append(m)
        resimulated.append(n)
    t_model = time.perf_counter() - t0
    solution = value_iteration(matrices, targets, tol=tol, max_iter=max_iter, verbose=verbose)
    stats = {
        "states": int(targets.size),
        "nonzeros": [int(m.nnz) for m in matrices],
        "matrix_bytes": int(sum(m.data.nbytes + m.indices.nbytes + m.indptr.nbytes
                                for m in matrices)),
        "resimulated_states": resimulated,
        "iterations": solution.iterations,
        "residual": solution.residual,
        "model_seconds": t_model,
        "solve_seconds": solution.seconds,
        "seed": seed,
    }
    return MDPResult(
        grid=lattice.grid,
        periodic=lattice.periodic,
        target=np.asarray(target, dtype=np.float64),
        policy=_to_grid(lattice, solution.policy, bins, np.uint8(0)),
        values=_to_grid(lattice, solution.values, bins, np.float32(np.inf)),
        params=params,
        stats=stats,
    )


def _to_grid(lattice: Lattice, per_state: np.ndarray, bins: int, fill: np.generic) -> np.ndarray:
    """Bin-major per-state array (S,) -> (rows, cols, bins), `fill` on obstacle cells."""
    rows, cols = lattice.free_cells()
    out = np.full((*lattice.shape, bins), fill, dtype=per_state.dtype)
    out[rows, cols, :] = per_state.reshape(bins, rows.size).T
    return out


class MDPPolicy:
    """The MDP's policy as a `common.baselines.policies.Policy`: looks up (cell, orientation bin) of
    each pose and returns the planned action. Planned for one target: the goal passed in must
    be that target (a ValueError otherwise)."""

    needs_image = False

    def __init__(self, result: MDPResult) -> None:
        self.result = result

    @classmethod
    def load(cls, path: str | Path) -> MDPPolicy:
        return cls(MDPResult.load(path))

    def __call__(
        self, observation: dict[str, np.ndarray], pose: np.ndarray, goal: np.ndarray
    ) -> np.ndarray:
        goal = np.asarray(goal, dtype=np.float64).reshape(-1, 2)
        if goal.size and np.max(np.abs(goal - self.result.target)) > 1e-6:
            raise ValueError(f"this MDP policy was planned for target {self.result.target}, "
                             "not the goal given")
        res = self.result
        r, c, b = _state_of(pose, res.grid.shape, res.periodic, res.bins)
        return res.policy[r, c, b].astype(np.int64)


def describe(result: MDPResult) -> str:
    s = result.stats
    mb = s["matrix_bytes"] / 2**20
    return (f"mdp: {s['states']} states, {sum(s['nonzeros'])} nonzeros ({mb:.0f} MiB), "
            f"model {s['model_seconds']:.1f} s, value iteration {s['solve_seconds']:.1f} s "
            f"({s['iterations']} sweeps, residual {s['residual']:.1e})")
