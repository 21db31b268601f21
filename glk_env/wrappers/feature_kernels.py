"""Compiled prediction features (numba); the numpy code of `glk_env.wrappers.features`
(`prediction_features(..., backend="numpy")`, `slots_of(..., backend="numpy")`) is the spec.

Per slot k (scene row r = rows[k], its most probable mode m) and feature horizon h
(t = clip(horizons[h], 0, times[-1]); j the first grid index with times[j] >= t - EPS_T):

    value(t) = v_j                                     if |times[j] - t| <= EPS_T
             = (1 - w) v_{j-1} + w v_j,  w = (t - t_{j-1}) / (t_j - t_{j-1})   otherwise
               (t_{-1} = 0 and v_{-1} = the start position, or 0 for the variances)
    x, y     = value of mean[r, m, :, 0:2]  (static objects: their position)  - origin if relative
               then, in the ego frame (c, s = cos, sin of the ego's heading, given):
               x, y = c x + s y, -s x + c y
    std      = sqrt(max(value of (cov[r, m, :, 0, 0], cov[r, m, :, 1, 1]), 0))  (static: 0)
               (ego frame: of c^2 Sxx + 2cs Sxy + s^2 Syy and s^2 Sxx - 2cs Sxy + c^2 Syy,
               Sxy the value of cov[r, m, :, 0, 1])
    x'       = -1 + (x - lo) / half,  s' = s / half,  half = (hi - lo) / 2   where normalised
               (clipped to [-1, 1] and [0, 1] when `clip`)

the same operations in the same order as the reference, so the float32 features are equal
(`error_model="numpy"`: a degenerate range divides to inf / NaN as numpy does, no exception).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from glk_env.metrics.pending import EPS_T

__all__ = ["features_kernel", "slots_kernel"]


@njit(cache=True, nogil=True, error_model="numpy")
def _grid_point(times: np.ndarray, horizon: float) -> tuple[float, int, bool]:
    """`(t, j, on_grid)`: the clipped offset t (s), the first grid index with
    `times[j] >= t - EPS_T`, and whether `times[j]` is t (within EPS_T)."""
    t = min(max(horizon, 0.0), times[-1])
    j = 0
    while j < times.shape[0] - 1 and times[j] < t - EPS_T:
        j += 1
    return t, j, abs(times[j] - t) <= EPS_T


@njit(cache=True, nogil=True, error_model="numpy")
def _lerp(t: float, t0: float, t1: float, v0: float, v1: float) -> float:
    """`(1 - w) v0 + w v1`, `w = (t - t0) / (t1 - t0)` (the reference's operation order)."""
    w = (t - t0) / (t1 - t0)
    return (1.0 - w) * v0 + w * v1


@njit(cache=True, nogil=True, error_model="numpy")
def _clip(v: float, lo: float, hi: float) -> float:
    """np.clip of one value (NaN stays NaN)."""
    if v < lo:
        return lo
    if v > hi:
        return hi
    return v


@njit(cache=True, nogil=True, error_model="numpy")
def _value(times: np.ndarray, t: float, j: int, on_grid: bool, v: np.ndarray,
           v_start: float) -> float:
    """The series `v [T]` at offset t (`_grid_point`'s t, j, on_grid), from `v_start` at 0."""
    if on_grid:
        return v[j]  # type: ignore[no-any-return]
    if j == 0:
        return _lerp(t, 0.0, times[0], v_start, v[0])
    return _lerp(t, times[j - 1], times[j], v[j - 1], v[j])


@njit(cache=True, nogil=True, error_model="numpy")
def _write_slot(out: np.ndarray, k: int, times: np.ndarray, mean: np.ndarray, cov: np.ndarray,
                r: int, m: int, start: np.ndarray, horizons: np.ndarray, ego: bool, c: float,
                s: float) -> None:
    """out[k, :, 1:] = the interpolated mean (and std when F = 5) of agent r, mode m; the std
    of the covariance rotated by (c, s) when `ego`."""
    for h in range(horizons.shape[0]):
        t, j, on_grid = _grid_point(times, horizons[h])
        for d in range(2):
            out[k, h, 1 + d] = _value(times, t, j, on_grid, mean[r, m, :, d], start[r, d])
        if out.shape[2] != 5:
            continue
        sxx = _value(times, t, j, on_grid, cov[r, m, :, 0, 0], 0.0)
        syy = _value(times, t, j, on_grid, cov[r, m, :, 1, 1], 0.0)
        if ego:  # (the reference's operation order)
            sxy = _value(times, t, j, on_grid, cov[r, m, :, 0, 1], 0.0)
            sxx, syy = (c * c * sxx + 2.0 * c * s * sxy + s * s * syy,
                        s * s * sxx - 2.0 * c * s * sxy + c * c * syy)
        out[k, h, 3] = math.sqrt(0.0 if sxx < 0.0 else sxx)
        out[k, h, 4] = math.sqrt(0.0 if syy < 0.0 else syy)


@njit(cache=True, nogil=True, error_model="numpy")
def features_kernel(
    times: np.ndarray, mean: np.ndarray, cov: np.ndarray, modes: np.ndarray, start: np.ndarray,
    rows: np.ndarray, static: np.ndarray, static_xy: np.ndarray, origin: np.ndarray,
    horizons: np.ndarray, relative: bool, normalize: np.ndarray, clip: bool,
    xy_range: np.ndarray, include_std: bool, ego: bool = False, c: float = 1.0,
    s: float = 0.0,
) -> np.ndarray:
    """`[K, H, F]` float32 features (F = 5 with `include_std`, else 3; see the module docstring).

    Args:
        times: `[T]` s, the prediction grid; mean `[N, M, T, 4]`, cov `[N, M, T, 4, 4]`.
        modes: `[N]` int64 the most probable mode of each agent.
        start: `[N, 2]` m, the agents' positions at issue.
        rows, static, static_xy, origin: the `Slots` (`[K]`, `[K]`, `[K, 2]` m, `[2]` m).
        horizons: `[H]` s. relative, normalize `[2]` bool, clip, xy_range `[2, 2]` m: the
            `Normalisation`.
        ego, c, s: the ego frame, and the cos and sin of the ego's heading (its x axis).
    """
    n_slots, n_h = rows.shape[0], horizons.shape[0]
    out = np.zeros((n_slots, n_h, 5 if include_std else 3))
    for k in range(n_slots):
        if rows[k] >= 0:
            _write_slot(out, k, times, mean, cov, rows[k], modes[rows[k]], start, horizons,
                        ego, c, s)
        if static[k]:  # (the reference's order: a static position wins over a row's)
            for h in range(n_h):
                out[k, h, 1], out[k, h, 2] = static_xy[k, 0], static_xy[k, 1]
        if rows[k] < 0 and not static[k]:
            continue  # an empty slot stays all zeros
        for h in range(n_h):
            out[k, h, 0] = 1.0
            if relative:
                out[k, h, 1] -= origin[0]
                out[k, h, 2] -= origin[1]
            if ego:
                x, y = out[k, h, 1], out[k, h, 2]
                out[k, h, 1], out[k, h, 2] = c * x + s * y, -s * x + c * y
            for d in range(2):
                if normalize[d]:
                    lo = xy_range[d, 0]
                    half = 0.5 * (xy_range[d, 1] - lo)
                    v = -1.0 + (out[k, h, 1 + d] - lo) / half
                    out[k, h, 1 + d] = _clip(v, -1.0, 1.0) if clip else v
                    if include_std:
                        sd = out[k, h, 3 + d] / half
                        out[k, h, 3 + d] = _clip(sd, 0.0, 1.0) if clip else sd
    return out.astype(np.float32)


@njit(cache=True, nogil=True, error_model="numpy")
def slots_kernel(scene_ids: np.ndarray, ids: np.ndarray, count: int,
                 given_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`(rows [count] int64, static [count] bool, static_xy [count, 2] m)` of the observed
    `ids` (the first `count`): the first scene row holding each id (-1 where none), static
    where `given_xy [G, 2]` has a finite x and no agent is (G = 0: no static objects)."""
    rows = np.full(count, -1, np.int64)
    static = np.zeros(count, np.bool_)
    static_xy = np.zeros((count, 2))
    for k in range(min(count, ids.shape[0])):
        for n in range(scene_ids.shape[0]):
            if scene_ids[n] == ids[k]:
                rows[k] = n
                break
    for k in range(min(count, given_xy.shape[0])):
        if math.isfinite(given_xy[k, 0]) and rows[k] < 0:
            static[k] = True
            static_xy[k, 0], static_xy[k, 1] = given_xy[k, 0], given_xy[k, 1]
    return rows, static, static_xy
