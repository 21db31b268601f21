"""Compiled point-to-segment primitives: the one projection every query and rollout uses.

The kernels read *packed segment arrays*: 1-D float64 arrays indexed by a flat segment
index `f`, where a polyline (a lane or a route) owns the contiguous range `lo .. hi`
(inclusive) of flat indices:

- `ax[f], ay[f]`: segment start (m); `ux[f], uy[f]`: unit tangent; `ln[f]`: length (m);
- `s0[f]`: arc length (m) of the segment start along its polyline.

Conventions (those of `glk_env.geometry.projection` and `glk_env.geometry.routes`):

- The segment is chosen by the squared *clamped* distance from the point to the segment
  (the foot clamped to `[0, ln]`).
- Candidates are `c_i = clamp(hint - 1 + i, lo, hi)` for `i = 0 .. window` (so
  `hint - 1 .. hint + window - 1`, clamped: clamping repeats end segments, in order).
  `window < 0` is the full search: `hint = lo`, `window = hi - lo + 1`.
- Tie rule: `j` = the first candidate with the smallest squared distance; then, once,
  the next candidate `j + 1` wins when `d2[j + 1] <= d2[j] + tie_tol`. Routes use
  `tie_tol = TIE_TOLERANCE_M2` (1e-9 m^2: in the outer wedge of a vertex, where both
  neighbours clamp to it, the later segment wins, so the heading does not depend on
  rounding). `tie_tol = -inf` (`LOWER_INDEX_TIES`) gives the map-level convention of
  `projection.py` (exact ties go to the lower index). Only the adjacent candidate is
  compared: a route may pass the same place twice (loops).
- On the chosen segment the foot `t = (p - a) . u` is clipped to `[0, ln]`, except on the
  first segment of the range (`f == lo`: no lower clip, `s < s0[lo]` before the start) and
  the last (`f == hi`: no upper clip): the ends extrapolate linearly.
- `d = cross(u, p - a) = ux (py - ay) - uy (px - ax)`, positive to the LEFT.
- `locate`: the segment holding arc length `s`, i.e. `s0[f] <= s < s0[f] + ln[f]`, the first
  segment for `s` before the start and the last beyond the end. It walks from a hint (at
  most `max_walk` moves) and falls back to a full search (the number of interior segment
  starts `s0[lo + 1 .. hi]` at or below `s`).
- `place`: `xy = a + (s - s0) u` on segment `f` (extended as a line) and its tangent `u`.

All kernels are `numba.njit(cache=True)`: the first call in a fresh process compiles or
loads them from numba's cache (`NUMBA_CACHE_DIR`). Plain arithmetic only (no fastmath), so
the results equal the same formulas evaluated by numpy.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = [
    "LOWER_INDEX_TIES",
    "TIE_TOLERANCE_M2",
    "clamped_sq_distance",
    "locate",
    "locate_points",
    "place",
    "project_point",
    "project_points",
]

TIE_TOLERANCE_M2 = 1e-9  # squared distances this close count as a tie (the later segment wins)
LOWER_INDEX_TIES = -np.inf  # tie_tol for "first minimum wins" (projection.py's convention)


@njit(cache=True, nogil=True, inline="always")
def clamped_sq_distance(
    px: float, py: float, ax: float, ay: float, ux: float, uy: float, ln: float
) -> tuple[float, float, float, float]:
    """`(rx, ry, along, d2)`: offset from the segment start (m), unclamped along-track
    coordinate (m) and squared distance (m^2) to the foot clamped to `[0, ln]`."""
    rx = px - ax
    ry = py - ay
    along = rx * ux
    along += ry * uy
    tc = min(max(along, 0.0), ln)
    ex = rx - tc * ux
    ey = ry - tc * uy
    return rx, ry, along, ex * ex + ey * ey


@njit(cache=True, nogil=True, inline="always")
def project_point(
    px: float,
    py: float,
    ax: np.ndarray,
    ay: np.ndarray,
    ux: np.ndarray,
    uy: np.ndarray,
    ln: np.ndarray,
    s0: np.ndarray,
    lo: int,
    hi: int,
    hint: int,
    window: int,
    tie_tol: float,
) -> tuple[float, float, int, float]:
    """Project point `(px, py)` m onto flat segments `lo .. hi`: `(s, d, f, distance)`.

    `f` is the chosen flat segment, `distance` the clamped distance (m). Candidates, tie rule
    and end extrapolation: see the module docstring (`window < 0`: full search).
    """
    if window < 0:
        hint = lo
        window = hi - lo + 1
    # Every array is read inside the candidate loop only, and the chosen candidate's values
    # travel as scalars: an array read after the loop (or in one branch only) leaves numba's
    # reference-count pruning an incref / decref pair per array in the caller's step loop,
    # which cost ~8x this whole projection.
    best_i = -1
    best_d2 = np.inf
    best_f = lo
    best_rx = best_ry = best_al = best_ux = best_uy = best_ln = best_s0 = 0.0
    # the candidate after the first minimum, for the tie rule
    next_d2 = np.inf
    next_f = lo
    next_rx = next_ry = next_al = next_ux = next_uy = next_ln = next_s0 = 0.0
    for i in range(window + 1):
        f = min(max(hint - 1 + i, lo), hi)
        fux, fuy, fln, fs0 = ux[f], uy[f], ln[f], s0[f]
        rx, ry, al, d2 = clamped_sq_distance(px, py, ax[f], ay[f], fux, fuy, fln)
        if i == 0 or d2 < best_d2:  # the first minimum (NaN only at candidate 0, as argmin)
            best_i, best_d2, best_f, best_rx, best_ry, best_al = i, d2, f, rx, ry, al
            best_ux, best_uy, best_ln, best_s0 = fux, fuy, fln, fs0
        elif i == best_i + 1:
            next_d2, next_f, next_rx, next_ry, next_al = d2, f, rx, ry, al
            next_ux, next_uy, next_ln, next_s0 = fux, fuy, fln, fs0
        if i == best_i:  # a new minimum: its successor is not known yet
            next_d2 = np.inf
    if best_i + 1 <= window and next_d2 <= best_d2 + tie_tol:
        best_d2, best_f, best_rx, best_ry, best_al = next_d2, next_f, next_rx, next_ry, next_al
        best_ux, best_uy, best_ln, best_s0 = next_ux, next_uy, next_ln, next_s0
    t = best_al
    if best_f != lo:
        t = max(t, 0.0)
    if best_f != hi:
        t = min(t, best_ln)
    d = best_ux * best_ry - best_uy * best_rx  # cross(u, p - a), left positive
    return best_s0 + t, d, best_f, np.sqrt(best_d2)


@njit(cache=True, nogil=True, inline="always")
def locate(
    s: float,
    s0: np.ndarray,
    ln: np.ndarray,
    lo: int,
    hi: int,
    hint: int,
    max_walk: int,
) -> int:
    """The flat segment of `lo .. hi` holding arc length `s` m (see the module docstring).

    Walks from `hint` (clamped to the range) at most `max(max_walk, 1)` segments, then
    searches the whole range.
    """
    f = min(max(hint, lo), hi)
    walk = max(max_walk, 1)
    # One loop with one exit, no early return and no test after it: the walk (up to `walk`
    # moves, each followed by a check) and then, if it did not arrive, the full search. A
    # `break`, a `return` or a branch after the loop lets LLVM split its exit, and numba's
    # reference-count pruning then leaves an incref / decref pair per array in the caller's
    # loop (costing several times the search itself).
    k = 0
    j = lo + 1  # the full search: interior segment starts at or below s, counted
    count = 0
    done = False
    while not done:
        if k <= walk:
            start = s0[f]
            fwd = s >= start + ln[f] and f < hi
            back = s < start and f > lo
            done = not (fwd or back)
            if not done and k < walk:
                f += 1 if fwd else -1
            k += 1
        elif j <= hi:
            if s0[j] <= s:
                count += 1
            j += 1
        else:
            f = lo + count
            done = True
    return f


@njit(cache=True, nogil=True, inline="always")
def place(
    s: float,
    f: int,
    ax: np.ndarray,
    ay: np.ndarray,
    ux: np.ndarray,
    uy: np.ndarray,
    s0: np.ndarray,
) -> tuple[float, float, float, float]:
    """`(x, y, ux, uy)`: the point at arc length `s` m on flat segment `f` (extended as a
    line), `a + (s - s0) u`, and its unit tangent."""
    ds = s - s0[f]
    return ax[f] + ds * ux[f], ay[f] + ds * uy[f], ux[f], uy[f]


@njit(cache=True, nogil=True)
def project_points(
    px: np.ndarray,
    py: np.ndarray,
    ax: np.ndarray,
    ay: np.ndarray,
    ux: np.ndarray,
    uy: np.ndarray,
    ln: np.ndarray,
    s0: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    hint: np.ndarray,
    window: int,
    tie_tol: float,
    out_s: np.ndarray,
    out_d: np.ndarray,
    out_f: np.ndarray,
    out_dist: np.ndarray,
) -> None:
    """`project_point` for Q points `[Q]` with ranges `lo, hi [Q]` and flat hints `[Q]`,
    into `out_s, out_d, out_dist [Q]` (m) and `out_f [Q]` (int)."""
    for q in range(px.shape[0]):
        s, d, f, dist = project_point(
            px[q], py[q], ax, ay, ux, uy, ln, s0, lo[q], hi[q], hint[q], window, tie_tol
        )
        out_s[q] = s
        out_d[q] = d
        out_f[q] = f
        out_dist[q] = dist


@njit(cache=True, nogil=True)
def locate_points(
    s: np.ndarray,
    s0: np.ndarray,
    ln: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    hint: np.ndarray,
    max_walk: int,
    out_f: np.ndarray,
) -> None:
    """`locate` for Q arc lengths `s [Q]` m with ranges `lo, hi [Q]` and flat hints `[Q]`."""
    for q in range(s.shape[0]):
        out_f[q] = locate(s[q], s0, ln, lo[q], hi[q], hint[q], max_walk)
