"""The paper's Eq. (1) for N active Brownian particles, one control interval at a time.

Each substep is an Euler-Maruyama step:

    x += v cos(theta) dt + sqrt(2 Dt dt) N(0,1),  y += v sin(theta) dt + sqrt(2 Dt dt) N(0,1),
    theta += sqrt(2 Dr dt) N(0,1).

Obstacles are hard: a move whose new centre lies in an obstacle cell, or off a bounded map, is
rejected (the particle stays put; its orientation still diffuses). Positions stay unwrapped on
periodic maps; only the grid lookup wraps them.

Speed notes (one core, N = 256). A substep needs three normals; numpy's generator gives only
~6e7 normals/s here and a numba-side `np.random.Generator` ~1.6e8/s. So the kernel makes its
own float32 normals: SplitMix64 indexed by a counter (each draw independent of the last, so
the loop vectorises) feeding a 512-layer ziggurat whose rare (0.8%) rejections are finished
afterwards on a second SplitMix64 stream. Both are keyed per call by two words from the
caller's Generator: same Generator state, same trajectory. The heading (cos, sin) is rotated
by each small increment instead of calling sin/cos per substep, and the loops over particles
are branch-free so that they vectorise. `colloidnav bench sim` measures it.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np
from numba import njit

from colloidnav.common.params import PhysicsParams


class GridMap(Protocol):
    """The fields of `common.sim.maps.ObstacleMap` the kernels read (read-only here, so a
    frozen dataclass satisfies it as well as a plain object)."""

    @property
    def grid(self) -> np.ndarray: ...
    @property
    def cell(self) -> float: ...
    @property
    def periodic(self) -> bool: ...
    @property
    def unbounded(self) -> bool: ...


# --- ziggurat tables for the standard normal (Marsaglia & Tsang), computed once at import ---

_ZIG_BITS = 9
_ZIG_LAYERS = 1 << _ZIG_BITS
"""512 layers: 0.75% of draws leave the fast path (1.5% with 256, whose slow path then cost as
much as the fast one). A draw takes 32 bits (layer 9, signed uniform 23: steps of 2.4e-7 of
the layer width, float32 resolution), so one 64-bit word makes two float32 normals."""


def _ziggurat_tables(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Layer edges x[0..n] (x[0] = base width incl. tail, x[1] = tail start r, x[n] = 0)
    and f(x) = exp(-x^2/2) at those edges, for n layers of equal area."""

    def f(t: float) -> float:
        return math.exp(-0.5 * t * t)

    def edges(r: float) -> tuple[list[float], float]:
        v = r * f(r) + math.sqrt(math.pi / 2) * math.erfc(r / math.sqrt(2))
        xs = [v / f(r), r]
        for _ in range(2, n):
            y = f(xs[-1]) + v / xs[-1]
            if y >= 1.0:  # ran past the top: r too small
                return xs, -1.0
            xs.append(math.sqrt(-2.0 * math.log(y)))
        # the top layer (from x[n-1] to 0) must have the same area v
        return xs, xs[-1] * (1.0 - f(xs[-1])) - v

    lo, hi = 2.0, 5.0
    for _ in range(200):  # bisection on r: the top layer's area misfit changes sign
        mid = 0.5 * (lo + hi)
        xs, misfit = edges(mid)
        if misfit < 0.0:
            lo = mid
        else:
            hi = mid
    xs, _ = edges(hi)
    x = np.array([*xs, 0.0])
    return x, np.exp(-0.5 * x * x)


_ZIG_X, _ZIG_F = _ziggurat_tables(_ZIG_LAYERS)
_ZIG_R = float(_ZIG_X[1])
_ZIG_X32 = _ZIG_X[:-1].astype(np.float32)  # layer width
_ZIG_INNER32 = _ZIG_X[1:].astype(np.float32)  # half-width of the layer's inner box

_U64 = np.uint64
_GAMMA = _U64(0x9E3779B97F4A7C15)
_MIX1 = _U64(0xBF58476D1CE4E5B9)
_MIX2 = _U64(0x94D049BB133111EB)
_INV_2_53 = 1.0 / 9007199254740992.0


@njit
def _mix(z):
    """SplitMix64's output function (Steele, Lea & Flood): state -> 64 random bits."""
    z = (z ^ (z >> _U64(30))) * _MIX1
    z = (z ^ (z >> _U64(27))) * _MIX2
    return z ^ (z >> _U64(31))


@njit
def _uniform(v):
    """A uniform in (0, 1) from the sequential SplitMix64 stream with state v."""
    v += _GAMMA
    return (float(_mix(v) >> _U64(11)) + 0.5) * _INV_2_53, v


@njit
def _normal_tail_or_wedge(i, z, v):
    """Finish a ziggurat draw whose magnitude z in layer i missed the layer's inner box:
    sample the tail (layer 0) or test the wedge, retrying with fresh draws from stream v."""
    while True:
        if i == 0:
            while True:  # Marsaglia's tail method beyond r
                u1, v = _uniform(v)
                u2, v = _uniform(v)
                t = -math.log(u1) / _ZIG_R
                if -2.0 * math.log(u2) > t * t:
                    return _ZIG_R + t, v
        u, v = _uniform(v)
        if _ZIG_F[i] + u * (_ZIG_F[i + 1] - _ZIG_F[i]) < math.exp(-0.5 * z * z):
            return z, v
        v += _GAMMA
        b = _mix(v)
        i = np.int64(b & _U64(_ZIG_LAYERS - 1))
        z = float(b >> _U64(11)) * _INV_2_53 * _ZIG_X[i]
        if z < _ZIG_X[i + 1]:
            return z, v


@njit
def _fill_half(word, out, miss, j):
    """Ziggurat fast path from 32 random bits: layer from the low 9, a signed uniform from the
    top 23. A draw outside its layer's inner box is marked miss = layer + 1 (uint16)."""
    i = word & (_ZIG_LAYERS - 1)
    z = np.float32(word >> _ZIG_BITS) * np.float32(2.0 ** (_ZIG_BITS - 31)) * _ZIG_X32[i]
    out[j] = z
    miss[j] = np.uint16(i + 1) if abs(z) >= _ZIG_INNER32[i] else np.uint16(0)


@njit
def _fill_normals(counter, out, miss):
    """Fast path for len(out) float32 draws, two per 64-bit counter-hash word (halves to the
    two halves of `out`, keeping unit stride). Returns the advanced counter; call
    `_finish_normals` next."""
    m = out.shape[0] // 2
    for j in range(m):
        b = _mix(counter + _U64(j + 1) * _GAMMA)
        _fill_half(np.int32(np.uint32(b & _U64(0xFFFFFFFF))), out, miss, j)
        _fill_half(np.int32(np.uint32(b >> _U64(32))), out, miss, m + j)
    return counter + _U64(m) * _GAMMA


@njit
def _finish_normals(out, miss, v):
    """Complete the marked draws from stream v; skips unmarked ones four at a time."""
    words = miss.view(np.uint64)  # len(miss) is a multiple of 16
    for w in range(words.shape[0]):
        if words[w] == 0:
            continue
        for j in range(4 * w, 4 * w + 4):
            if miss[j] != 0:
                z = float(out[j])
                sign = 1.0 if z > 0.0 else -1.0
                z, v = _normal_tail_or_wedge(np.int64(miss[j]) - 1, abs(z), v)
                out[j] = sign * z
    return v


@njit
def _noise_buffers(n):
    """float32 normals and their miss marks for n draws, padded to a multiple of 16."""
    padded = (n + 15) // 16 * 16
    return np.empty(padded, dtype=np.float32), np.empty(padded, dtype=np.uint16)


@njit(cache=True)
def _normals_kernel(n, counter, v):
    out, miss = _noise_buffers(n)
    _fill_normals(counter, out, miss)
    _finish_normals(out, miss, v)
    return out[:n]


def _keys(rng: np.random.Generator) -> np.ndarray:
    """Two 64-bit keys from the caller's Generator (its raw bits: no big-int conversion)."""
    return rng.bit_generator.random_raw(2)


def standard_normals(n: int, rng: np.random.Generator) -> np.ndarray:
    """n float32 draws of the kernel's own N(0,1) sampler (exposed so tests can check it)."""
    key = _keys(rng)
    return _normals_kernel(n, key[0], key[1])


# Taylor coefficients of cos and sin (as multiplications: divisions would sit on the chain)
_C2, _C4, _C6, _C8, _C10 = (-1.0 / 2, 1.0 / 24, -1.0 / 720, 1.0 / 40320, -1.0 / 3628800)
_S3, _S5, _S7, _S9, _S11 = (-1.0 / 6, 1.0 / 120, -1.0 / 5040, 1.0 / 362880, -1.0 / 39916800)
_SMALL_ANGLE_SIGMA = 0.05
"""Use the series while the per-substep rotation sigma is below this: an increment then
exceeds 0.5 rad (series error ~1e-12) only beyond 10 sigma."""


@njit
def _small_angle_cos_sin(d):
    """cos(d), sin(d) by Taylor series; error below 1e-14 for |d| < 0.35."""
    d2 = d * d
    c = 1.0 + d2 * (_C2 + d2 * (_C4 + d2 * (_C6 + d2 * (_C8 + d2 * _C10))))
    s = d * (1.0 + d2 * (_S3 + d2 * (_S5 + d2 * (_S7 + d2 * (_S9 + d2 * _S11)))))
    return c, s


# Rows of the kernel's work array: one array (not seven) so LLVM can vectorise the loops
# without runtime alias checks.
_X, _Y, _TH, _COS, _SIN, _STEP, _HITS = range(7)


@njit
def _move_free(st, noise, n, sig_t):
    for p in range(n):
        st[p] += st[_STEP * n + p] * st[_COS * n + p] + sig_t * noise[p]
        st[n + p] += st[_STEP * n + p] * st[_SIN * n + p] + sig_t * noise[n + p]


@njit
def _move_on_grid(st, noise, n, sig_t, grid, rows, cols, inv_cell, periodic, prop, cell_of, hit):
    """Propose every move, look its centre up in the grid, keep it unless blocked.
    Three loops: the gather from `grid` would stop the arithmetic loops vectorising."""
    for p in range(n):
        nx = st[p] + st[_STEP * n + p] * st[_COS * n + p] + sig_t * noise[p]
        ny = st[n + p] + st[_STEP * n + p] * st[_SIN * n + p] + sig_t * noise[n + p]
        prop[p] = nx
        prop[n + p] = ny
        fx = nx * inv_cell
        fy = ny * inv_cell
        if periodic:  # loop-invariant: hoisted by the compiler
            fx -= math.floor(fx / cols) * cols
            fy -= math.floor(fy / rows) * rows
            inside = True
        else:
            inside = (fx >= 0.0) & (fy >= 0.0) & (fx < cols) & (fy < rows)
        # clamping keeps the index valid when wrapping rounds fx up to cols
        c = np.int64(min(max(fx, 0.0), cols - 1.0))
        r = np.int64(min(max(fy, 0.0), rows - 1.0))
        cell_of[p] = r * cols + c if inside else -1
    for p in range(n):
        k = cell_of[p]
        hit[p] = 1.0 if k < 0 else np.float64(grid[k])  # off a bounded map: blocked
    for p in range(n):
        blocked = hit[p] != 0.0
        st[p] = st[p] if blocked else prop[p]
        st[n + p] = st[n + p] if blocked else prop[n + p]
        st[_HITS * n + p] += hit[p]


@njit
def _rotate_series(st, noise, n, sig_r):
    """theta += d, and (cos, sin) rotated by d: no sin/cos call per substep."""
    for p in range(n):
        d = sig_r * noise[2 * n + p]
        st[_TH * n + p] += d
        cd, sd = _small_angle_cos_sin(d)
        c = st[_COS * n + p]
        s = st[_SIN * n + p]
        st[_COS * n + p] = c * cd - s * sd
        st[_SIN * n + p] = s * cd + c * sd


@njit
def _rotate_exact(st, noise, n, sig_r):
    for p in range(n):
        th = st[_TH * n + p] + sig_r * noise[2 * n + p]
        st[_TH * n + p] = th
        st[_COS * n + p] = math.cos(th)
        st[_SIN * n + p] = math.sin(th)


@njit(cache=True)
def _advance_kernel(
    x, y, theta, speeds, grid, rows, cols, inv_cell, periodic, unbounded, substeps, dt,
    sig_t, sig_r, counter, aux, collided,
):
    n = x.shape[0]
    st = np.empty(7 * n)
    for p in range(n):
        st[_X * n + p] = x[p]
        st[_Y * n + p] = y[p]
        st[_TH * n + p] = theta[p]
        st[_COS * n + p] = math.cos(theta[p])
        st[_SIN * n + p] = math.sin(theta[p])
        st[_STEP * n + p] = speeds[p] * dt
        st[_HITS * n + p] = 0.0
    noise, miss = _noise_buffers(3 * n)  # per substep: x, y and angle noise, each (n,)
    prop = np.empty(2 * n)
    cell_of = np.empty(n, dtype=np.int64)
    hit = np.empty(n)
    exact_trig = sig_r > _SMALL_ANGLE_SIGMA
    # Substeps outside, particles inside: each pass is one vectorisable loop over particles.
    for _ in range(substeps):
        counter = _fill_normals(counter, noise, miss)
        aux = _finish_normals(noise, miss, aux)
        if unbounded:
            _move_free(st, noise, n, sig_t)
        else:
            _move_on_grid(st, noise, n, sig_t, grid, rows, cols, inv_cell, periodic, prop,
                          cell_of, hit)
        if exact_trig:
            _rotate_exact(st, noise, n, sig_r)
        else:
            _rotate_series(st, noise, n, sig_r)
    for p in range(n):
        x[p] = st[_X * n + p]
        y[p] = st[_Y * n + p]
        theta[p] = st[_TH * n + p]
        collided[p] = st[_HITS * n + p] > 0.0


def grid_as_uint8(obstacle_map: GridMap) -> np.ndarray:
    """The map's grid as C-contiguous uint8 (a view of a contiguous bool grid)."""
    grid = np.ascontiguousarray(obstacle_map.grid)
    return grid.view(np.uint8) if grid.dtype == np.bool_ else grid.astype(np.uint8)


def _check_state(*arrays: np.ndarray) -> None:
    n = arrays[0].shape
    for a in arrays:
        if not isinstance(a, np.ndarray) or a.dtype != np.float64 or a.ndim != 1 or a.shape != n:
            raise TypeError("x, y, theta must be float64 ndarrays of equal shape (N,)")


def advance(
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    speeds: np.ndarray | float,
    obstacle_map: GridMap,
    params: PhysicsParams,
    rng: np.random.Generator,
) -> np.ndarray:
    """Advance N particles by one control interval (params.substeps Euler-Maruyama steps).

    x, y, theta (float64 (N,)) are updated in place; speeds (N,) or scalar, in a/tau, is held
    over the interval. Returns bool (N,): some substep's move was rejected by an obstacle.
    """
    _check_state(x, y, theta)
    if not (isinstance(speeds, np.ndarray) and speeds.dtype == np.float64
            and speeds.shape == x.shape and speeds.flags.c_contiguous):
        speeds = np.ascontiguousarray(np.broadcast_to(speeds, x.shape), dtype=np.float64)
    grid = grid_as_uint8(obstacle_map)
    rows, cols = grid.shape
    dt = params.dt
    key = _keys(rng)
    collided = np.empty(x.shape, dtype=np.bool_)
    _advance_kernel(
        x, y, theta, speeds, grid.reshape(-1), rows, cols, 1.0 / float(obstacle_map.cell),
        bool(obstacle_map.periodic), bool(obstacle_map.unbounded), int(params.substeps), dt,
        math.sqrt(2.0 * params.trans_diffusivity * dt),
        math.sqrt(2.0 * params.rot_diffusivity * dt), key[0], key[1], collided,
    )
    return collided


def advance_actions(
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    actions: np.ndarray,
    obstacle_map: GridMap,
    params: PhysicsParams,
    rng: np.random.Generator,
) -> np.ndarray:
    """`advance` with int actions (N,): 0 = OFF (speed 0), 1 = ON (speed vmax)."""
    speeds = np.asarray(actions, dtype=np.float64) * params.vmax
    return advance(x, y, theta, speeds, obstacle_map, params, rng)
