"""The MDP baseline's model: a lattice of (cell, orientation bin) states and, per action, a
sparse transition matrix estimated by Monte Carlo of the simulator's own control step.

States are 1 a cells of the map (centres at (col + 0.5, row + 0.5)) times `bins` orientation
bins, bin k centred on theta = 2 pi k / bins. Only free cells get states; the state index is
bin-major, s = bin * n_free + k, with k the free cell's rank in row-major order.

Transitions, per action:
1. Free space: `estimate_jumps` runs `common.sim.physics.advance` for one control step from a cell
   centre with theta at each bin centre, and tallies the outcome as (drow, dcol, dbin) after
   rounding the end point onto the lattice. Applied to every free state this is the model
   wherever obstacles are out of reach.
2. Obstacles: a jump whose destination cell is blocked, off a bounded lattice, or whose straight
   segment from centre to centre crosses a blocked cell is replaced by staying in the cell (with
   the jump's new orientation bin), as the simulator rejects moves into obstacles. This is
   crude where walls are close (a particle sliding along a wall or confined in a 1 a corridor
   does progress), so by default every (state, action) whose free-space jumps are blocked with
   probability above `resim_threshold` is re-estimated with `resim_samples` runs of the real
   kernel on the lattice map itself, started at that state's cell centre and bin centre.
Limits: the lattice forgets where in a cell and where in a bin the particle is (each step
restarts from the centres), targets are cells whose centre is within TARGET_RADIUS of the
target, and the lattice's edges are walls on a bounded map (also for free space, which must
be given a finite extent). Measured with the default physics and 16 bins, V predicts the
continuous simulator's mean arrival time under the MDP policy within ~5% in free space, but
~10-15% optimistically in a 1 a corridor and on LargeTest (wall contact is where the
restart-at-centre model is crudest). Without re-simulation a 1 a corridor is 2.7x too slow.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from colloidnav.common.params import TARGET_RADIUS, PhysicsParams
from colloidnav.common.sim.physics import GridMap, advance


@dataclass(frozen=True)
class Lattice:
    """The MDP's world: 1 a cells (True = obstacle). Satisfies the physics' GridMap protocol,
    so re-simulation runs on exactly the geometry the MDP plans on."""

    grid: np.ndarray
    periodic: bool = False
    cell: float = 1.0
    unbounded: bool = False

    @property
    def shape(self) -> tuple[int, int]:
        return self.grid.shape

    def free_cells(self) -> tuple[np.ndarray, np.ndarray]:
        """(rows, cols) of the free cells in row-major order: free cell k is (rows[k], cols[k])."""
        rows, cols = np.nonzero(~self.grid)
        return rows, cols

    def free_index(self) -> np.ndarray:
        """int (rows, cols): rank k of each free cell, -1 for obstacles."""
        index = np.full(self.grid.shape, -1, dtype=np.int64)
        rows, cols = self.free_cells()
        index[rows, cols] = np.arange(rows.size)
        return index


def lattice_of(obstacle_map: GridMap, size: tuple[int, int] | None = None) -> Lattice:
    """The 1 a lattice of a map. A cell is an obstacle if its centre is blocked on the map.

    Free space (unbounded) has no extent of its own: pass size = (cols, rows), and the lattice
    is bounded by walls there.
    """
    if getattr(obstacle_map, "unbounded", False):
        if size is None:
            raise ValueError("free space needs a finite lattice: pass size=(cols, rows)")
        cols, rows = size
        return Lattice(np.zeros((rows, cols), dtype=bool))
    grid = np.asarray(obstacle_map.grid, dtype=bool)
    cell = float(obstacle_map.cell)
    periodic = bool(obstacle_map.periodic)
    if cell == 1.0 and size is None:
        return Lattice(grid.copy(), periodic=periodic)
    height, width = grid.shape[0] * cell, grid.shape[1] * cell
    cols, rows = size if size is not None else (int(width), int(height))
    cy, cx = np.mgrid[0:rows, 0:cols] + 0.5
    r, c = (cy / cell).astype(int), (cx / cell).astype(int)
    if periodic:
        if (cols, rows) != (width, height):
            raise ValueError("a periodic map cannot be cropped: its period would change")
        return Lattice(grid[r % grid.shape[0], c % grid.shape[1]], periodic=True)
    outside = (r >= grid.shape[0]) | (c >= grid.shape[1])
    inside = grid[np.minimum(r, grid.shape[0] - 1), np.minimum(c, grid.shape[1] - 1)]
    return Lattice(inside | outside)


def bin_of(theta: np.ndarray, bins: int) -> np.ndarray:
    """Orientation bin of unwrapped angles: bin k is centred on 2 pi k / bins."""
    return np.mod(np.rint(np.asarray(theta) * (bins / (2 * math.pi))), bins).astype(np.int64)


@dataclass(frozen=True)
class Jumps:
    """Free-space outcomes of one control step from a cell centre, per start bin.

    offsets[b] int (K_b, 3) (drow, dcol, dbin), probs[b] float (K_b,) summing to 1.
    """

    offsets: list[np.ndarray]
    probs: list[np.ndarray]


def _tally(
    drow: np.ndarray, dcol: np.ndarray, dbin: np.ndarray, min_prob: float
) -> tuple[np.ndarray, np.ndarray]:
    keys = np.stack([drow, dcol, dbin], axis=1)
    uniq, counts = np.unique(keys, axis=0, return_counts=True)
    p = counts / counts.sum()
    keep = p >= min_prob
    return uniq[keep], (p[keep] / p[keep].sum())


def estimate_jumps(
    action: int,
    params: PhysicsParams,
    bins: int,
    samples: int,
    rng: np.random.Generator,
    min_prob: float = 0.0,
) -> Jumps:
    """Monte Carlo of one free-space control step for each start bin (`samples` runs each).

    Outcomes rarer than min_prob are dropped and the rest renormalised (fewer nonzeros).
    """
    free = Lattice(np.zeros((1, 1), dtype=bool), unbounded=True)
    b0 = np.repeat(np.arange(bins), samples)
    x = np.full(b0.size, 0.5)
    y = np.full(b0.size, 0.5)
    theta = b0 * (2 * math.pi / bins)
    advance(x, y, theta, action * params.vmax, free, params, rng)
    drow = np.floor(y).astype(np.int64)
    dcol = np.floor(x).astype(np.int64)
    dbin = np.mod(bin_of(theta, bins) - b0, bins)
    offsets, probs = [], []
    for b in range(bins):
        sel = b0 == b
        o, p = _tally(drow[sel], dcol[sel], dbin[sel], min_prob)
        offsets.append(o)
        probs.append(p)
    return Jumps(offsets, probs)


def _segment_cells(drow: int, dcol: int) -> np.ndarray:
    """Cells (drow, dcol) that the segment from the start centre to the end centre passes
    through, start excluded, end included (dense sampling: a supercover up to corner grazes)."""
    n = 8 * (abs(drow) + abs(dcol)) + 1
    t = np.linspace(0.0, 1.0, n + 1)[1:]
    cells = np.unique(np.stack([np.floor(0.5 + t * drow), np.floor(0.5 + t * dcol)], 1), axis=0)
    cells = cells.astype(np.int64)
    return cells[np.any(cells != 0, axis=1)]


def _shifted_blocked(
    lattice: Lattice, rows: np.ndarray, cols: np.ndarray, drow: int, dcol: int
) -> np.ndarray:
    """bool (n_free,): the cell at (row + drow, col + dcol) is blocked or off a bounded map."""
    nr, nc = lattice.shape
    r, c = rows + drow, cols + dcol
    if lattice.periodic:
        return lattice.grid[r % nr, c % nc]
    off = (r < 0) | (r >= nr) | (c < 0) | (c >= nc)
    return off | lattice.grid[np.clip(r, 0, nr - 1), np.clip(c, 0, nc - 1)]


def _destination(
    lattice: Lattice, rows: np.ndarray, cols: np.ndarray, drow: int, dcol: int
) -> tuple[np.ndarray, np.ndarray]:
    nr, nc = lattice.shape
    r, c = rows + drow, cols + dcol
    if lattice.periodic:
        return r % nr, c % nc
    return r, c


def free_space_rows(
    lattice: Lattice, jumps: Jumps, bins: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """COO pieces (src, dst, p) of the free-space model with blocked jumps staying put, and the
    blocked probability of every state (bin-major) for deciding where to re-simulate."""
    rows, cols = lattice.free_cells()
    index = lattice.free_index()
    n_free = rows.size
    k = np.arange(n_free)
    path_blocked: dict[tuple[int, int], np.ndarray] = {}
    src, dst, val = [], [], []
    blocked_mass = np.zeros(bins * n_free)
    for b in range(bins):
        for (drow, dcol, dbin), p in zip(jumps.offsets[b], jumps.probs[b], strict=True):
            key = (int(drow), int(dcol))
            if key not in path_blocked:
                mask = np.zeros(n_free, dtype=bool)
                for cr, cc in _segment_cells(*key):
                    mask |= _shifted_blocked(lattice, rows, cols, int(cr), int(cc))
                path_blocked[key] = mask
            blocked = path_blocked[key]
            r, c = _destination(lattice, rows, cols, drow, dcol)
            r, c = np.where(blocked, rows, r), np.where(blocked, cols, c)
            dest_k = np.where(blocked, k, index[r, c])
            nb = (b + dbin) % bins
            src.append(b * n_free + k)
            dst.append(nb * n_free + dest_k)
            val.append(np.full(n_free, p, dtype=np.float32))
            blocked_mass[b * n_free : (b + 1) * n_free] += p * blocked
    return np.concatenate(src), np.concatenate(dst), np.concatenate(val), blocked_mass


def resimulate_rows(
    lattice: Lattice,
    states: np.ndarray,
    action: int,
    params: PhysicsParams,
    bins: int,
    samples: int,
    rng: np.random.Generator,
    chunk: int = 200_000,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """COO pieces for `states` estimated by running the real kernel on the lattice map."""
    rows, cols = lattice.free_cells()
    index = lattice.free_index()
    n_free = rows.size
    nr, nc = lattice.shape
    src_all, dst_all = [], []
    per_chunk = max(1, chunk // samples)
    for start in range(0, states.size, per_chunk):
        s = np.repeat(states[start : start + per_chunk], samples)
        b, k = np.divmod(s, n_free)
        x = cols[k] + 0.5
        y = rows[k] + 0.5
        theta = b * (2 * math.pi / bins)
        advance(x, y, theta, action * params.vmax, lattice, params, rng)
        r = np.floor(y).astype(np.int64) % nr
        c = np.floor(x).astype(np.int64) % nc
        dest_k = index[r, c]
        if np.any(dest_k < 0):  # cannot happen: the kernel rejects moves into obstacles
            raise RuntimeError("re-simulated particle ended in an obstacle cell")
        src_all.append(s)
        dst_all.append(bin_of(theta, bins) * n_free + dest_k)
    src = np.concatenate(src_all) if src_all else np.zeros(0, np.int64)
    dst = np.concatenate(dst_all) if dst_all else np.zeros(0, np.int64)
    return src, dst, np.full(src.size, 1.0 / samples, dtype=np.float32)


def transition_matrix(
    lattice: Lattice,
    action: int,
    params: PhysicsParams,
    *,
    bins: int,
    rng: np.random.Generator,
    jump_samples: int = 4000,
    min_prob: float = 5e-4,
    resim_threshold: float | None = 0.02,
    resim_samples: int = 64,
    verbose: bool = False,
) -> tuple[sp.csr_matrix, int]:
    """P_a as CSR float32 (S, S), rows summing to 1, and how many states were re-simulated."""
    t0 = time.perf_counter()
    n_free = int((~lattice.grid).sum())
    size = bins * n_free
    jumps = estimate_jumps(action, params, bins, jump_samples, rng, min_prob)
    src, dst, val, blocked_mass = free_space_rows(lattice, jumps, bins)
    resim = np.zeros(0, dtype=np.int64)
    if resim_threshold is not None:
        resim = np.flatnonzero(blocked_mass > resim_threshold)
        if verbose:
            print(f"mdp: action {action}: re-simulating {resim.size} of {size} states "
                  f"({resim.size * resim_samples} control steps)", file=sys.stderr, flush=True)
        keep = np.ones(size, dtype=bool)
        keep[resim] = False
        keep_entries = keep[src]
        rs, rd, rv = resimulate_rows(lattice, resim, action, params, bins, resim_samples, rng)
        src = np.concatenate([src[keep_entries], rs])
        dst = np.concatenate([dst[keep_entries], rd])
        val = np.concatenate([val[keep_entries], rv])
    matrix = sp.csr_matrix((val, (src, dst)), shape=(size, size), dtype=np.float32)
    matrix.sum_duplicates()
    if verbose:
        print(f"mdp: action {action}: {matrix.nnz} nonzeros, "
              f"{time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
    return matrix, int(resim.size)


def target_states(lattice: Lattice, target: tuple[float, float], bins: int) -> np.ndarray:
    """bool (S,): states whose cell centre is within TARGET_RADIUS of the target (absorbing)."""
    rows, cols = lattice.free_cells()
    d2 = (cols + 0.5 - target[0]) ** 2 + (rows + 0.5 - target[1]) ** 2
    if lattice.periodic:
        nr, nc = lattice.shape
        dx = np.abs(cols + 0.5 - target[0]) % nc
        dy = np.abs(rows + 0.5 - target[1]) % nr
        d2 = np.minimum(dx, nc - dx) ** 2 + np.minimum(dy, nr - dy) ** 2
    return np.tile(d2 < TARGET_RADIUS**2, bins)
