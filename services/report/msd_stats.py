"""The statistics of Fig. 4 on a set of trajectories: the MSD curve, its power-law exponents,
the crossover from the short-time to the t^2 regime, and the drift and effective diffusivity
that set it.

For directed transport MSD(t) = v_d^2 t^2 + Var(t), Var(t) -> 4 D_eff t at long times. The
local exponent of v_d^2 t^2 + 4 D t is 1 + x / (1 + x), x = t v_d^2 / (4 D): it reaches a
level L at t = (4 D / v_d^2) (L - 1) / (2 - L), the two terms being equal at L = 1.5 and nine
times later at L = 1.9. A crossover at a fixed level therefore measures 4 D_eff / v_d^2, of
free space as much as of the obstacles.
"""

from __future__ import annotations

import numpy as np

LEVEL = 1.9
"""The local exponent at which `crossover` places the end of the short-time regime."""
POINTS = 120
"""Log-spaced lags of the MSD curve (about 7% apart over 1 to 5,000 steps)."""


def msd_curve(xy: np.ndarray, dt: float, points: int = POINTS) -> tuple[np.ndarray, np.ndarray]:
    """Time- and ensemble-averaged MSD at log-spaced lags up to half the run: (t, MSD)."""
    steps = xy.shape[0] - 1
    lags = np.unique(np.geomspace(1, max(1, steps // 2), points).astype(int))
    msd = np.array([np.mean(np.sum((xy[k:] - xy[:-k]) ** 2, axis=-1)) for k in lags])
    return lags * dt, msd


def exponent(t: np.ndarray, msd: np.ndarray, window: tuple[float, float]) -> float:
    """Slope of log MSD against log t over the lags in `window` (nan if fewer than two)."""
    sel = (t >= window[0]) & (t <= window[1]) & (msd > 0)
    if sel.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(t[sel]), np.log(msd[sel]), 1)[0])


def local_exponent(t: np.ndarray, msd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """d log MSD / d log t between consecutive lags, at their geometric midpoints."""
    lt, lm = np.log(t), np.log(msd)
    return np.exp(0.5 * (lt[1:] + lt[:-1])), np.diff(lm) / np.diff(lt)


def crossover(t: np.ndarray, msd: np.ndarray, level: float = LEVEL) -> float:
    """The lag after which the local exponent stays >= level, interpolated in log t between
    the two lags it crosses between (t[0] if it never falls below, nan if it ends below)."""
    mid, slope = local_exponent(t, msd)
    below = np.flatnonzero(slope < level)
    if below.size == 0:
        return float(t[0])
    i = int(below[-1])
    if i + 1 >= slope.size:
        return float("nan")
    lo, hi = np.log(mid[i]), np.log(mid[i + 1])
    frac = (level - slope[i]) / (slope[i + 1] - slope[i])
    return float(np.exp(lo + frac * (hi - lo)))


def fit_intersection(t: np.ndarray, msd: np.ndarray, short: tuple[float, float],
                     long: tuple[float, float]) -> float:
    """Where the power laws fitted over the short and the long window meet (nan if parallel
    or either fit lacks two lags)."""
    fits = []
    for window in (short, long):
        sel = (t >= window[0]) & (t <= window[1]) & (msd > 0)
        if sel.sum() < 2:
            return float("nan")
        fits.append(np.polyfit(np.log(t[sel]), np.log(msd[sel]), 1))
    (a1, b1), (a2, b2) = fits
    return float(np.exp((b1 - b2) / (a2 - a1))) if abs(a2 - a1) > 1e-9 else float("nan")


def drift_diffusion(xy: np.ndarray, dt: float) -> tuple[float, float, float]:
    """(v_d, D_eff, 4 D_eff / v_d^2) at a lag of half the run: the mean displacement's speed,
    the variance about it over 4 t, and the time at which drift and spread are equal."""
    k = max(1, (xy.shape[0] - 1) // 2)
    d = (xy[k:] - xy[:-k]).reshape(-1, 2)
    mean = d.mean(axis=0)
    t = k * dt
    v = float(np.hypot(*mean) / t)
    diff = float(np.mean(np.sum((d - mean) ** 2, axis=1)) / (4 * t))
    return v, diff, 4 * diff / v**2 if v > 0 else float("nan")
