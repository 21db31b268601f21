"""Compiled pieces of `IDMParticleFilter`'s Bayes update (`backend="numba"`).

They redo, row by row, exactly the arithmetic of the numpy reference in
`glk_env.predictors.particle_filter` (`_idm_kernel`, `IDMParticleFilter._weigh_numpy`,
`systematic_resample`, `_derived`), so the filter's numbers and its random stream are the same
bit for bit:

- the hot arrays are float32 and every constant is cast to float32 first, as numpy does with
  a Python scalar against a float32 array;
- `exp` is *not* compiled: numpy's SIMD float32 exp and libm's differ in the last bit for
  about 40 % of arguments, so the caller runs `np.exp` on the buffer between
  `likelihood_exponent` and `posterior`; the effective sample size stays numpy's `einsum`
  for the same reason (its summation order is numpy's own);
- the row sum is numpy's pairwise summation (`_pairwise_sum`, the algorithm of numpy's
  float reductions: 8 accumulators per block of <= 128, halves split at multiples of 8);
- the random numbers are drawn by the caller with the reference's calls, in its order.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = [
    "best_estimate",
    "due_updates",
    "likelihood_exponent",
    "lookup_rows",
    "posterior",
    "reanchor",
    "resample_rows",
    "sorted_observations",
]

_BLOCK = 128  # numpy's PW_BLOCKSIZE


@njit(cache=True)
def likelihood_exponent(
    k: np.ndarray, rows: np.ndarray, upd: np.ndarray, a_v: np.ndarray, a_gap: np.ndarray,
    a_vlead: np.ndarray, dt: np.ndarray, v_obs: np.ndarray, min_gap: float, max_decel: float,
    speed_sigma: float, accel_sigma: float, clip_desired_gap: bool, out: np.ndarray,
) -> None:
    """`out[i, p] = -(v_t - v_hat)^2 / (2 sigma^2)` for the rows `rows [m]` where `upd [m]`.

    `k [6, V, P]` float32 kernel constants (`_derived`); `a_*` the anchors `[V]` (float64);
    `dt, v_obs [m]`; `out [>= m, P]` float32. The IDM (eq. IDM_a, IDM_s with the constants
    hoisted, see `_idm_kernel`):
        s* = s0 + (s1 / sqrt(v0)) sqrt(v) + v T + v (v - v_lead) / (2 sqrt(a_max b))
        a  = max(a_max [1 - v^4 v0^-4 - (s* / s)^2], -max_decel)
        v_hat = max(v + a dt, 0),  sigma^2 = speed_sigma^2 + (accel_sigma dt)^2
    with `max(0, s*)` where `clip_desired_gap`.
    """
    f32 = np.float32
    one, zero = f32(1.0), f32(0.0)
    floor_a = f32(-max_decel)
    ss2 = f32(speed_sigma**2)
    acc = f32(accel_sigma)
    for i in range(rows.shape[0]):
        if not upd[i]:
            out[i, :] = zero  # exp(0) = 1; the row is only renormalised
            continue
        r = rows[i]
        v = f32(max(a_v[r], 0.0))
        inv_s = one / f32(max(a_gap[r], min_gap))
        vl = f32(max(a_vlead[r], 0.0))
        sv = np.sqrt(v)
        closing = v * (v - vl)
        vv = v * v
        v4 = vv * vv
        dtc = f32(dt[i])
        adt = acc * dtc
        scale = f32(-0.5) / (ss2 + adt * adt)
        vo = f32(v_obs[i])
        for p in range(out.shape[1]):
            s_star = k[1, r, p] * sv
            s_star += k[2, r, p]
            s_star += k[3, r, p] * v
            s_star += k[4, r, p] * closing
            if clip_desired_gap:
                s_star = max(s_star, zero)
            q = s_star * inv_s
            q = q * q
            q += k[0, r, p] * v4
            a = (one - q) * k[5, r, p]
            a = max(a, floor_a)
            v_hat = max(a * dtc + v, zero)
            e = vo - v_hat
            out[i, p] = (e * e) * scale


@njit(cache=True)
def _block_sum(a: np.ndarray, lo: int, n: int) -> np.float32:
    """numpy's float32 sum of one block `a[lo : lo + n]`, n <= 128: 8 accumulators."""
    if n < 8:
        res = np.float32(0.0)
        for i in range(n):
            res += a[lo + i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - (n % 8):
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


_STACK = 64  # halving from 2^63 elements: the deepest `_pairwise_sum` stack


@njit(cache=True)
def _sum_stack() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Scratch of `_pairwise_sum_into`: `(los, ns, stage, vals)`."""
    return (np.empty(_STACK, np.int64), np.empty(_STACK, np.int64),
            np.zeros(_STACK, np.int64), np.empty(_STACK + 1, np.float32))


@njit(cache=True)
def _pairwise_sum(a: np.ndarray, lo: int, n: int) -> np.float32:
    """numpy's pairwise float32 sum of `a[lo : lo + n]` (same order, same rounding).

    numpy splits `n > 128` at `n2 = n // 2 - (n // 2) % 8` and adds the two halves' sums; the
    recursion is unrolled onto an explicit stack (numba's cache does not keep recursive
    functions reliably): `_pairwise_sum_into` with a fresh stack.
    """
    if n <= _BLOCK:
        return _block_sum(a, lo, n)
    los, ns, stage, vals = _sum_stack()
    return _pairwise_sum_into(a, lo, n, los, ns, stage, vals)


@njit(cache=True)
def _pairwise_sum_into(a: np.ndarray, lo: int, n: int, los: np.ndarray, ns: np.ndarray,
                       stage: np.ndarray, vals: np.ndarray) -> np.float32:
    """`_pairwise_sum` on the caller's stack arrays (`_sum_stack`; reused across calls, so
    a loop of sums allocates nothing)."""
    if n <= _BLOCK:
        return _block_sum(a, lo, n)
    top, nv = 0, 0
    los[0], ns[0], stage[0] = lo, n, 0  # 0: left next, 1: right next, 2: add
    while top >= 0:
        m = ns[top]
        if m <= _BLOCK:
            vals[nv] = _block_sum(a, los[top], m)
            nv += 1
            top -= 1
            continue
        n2 = m // 2
        n2 -= n2 % 8
        if stage[top] < 2:
            first = stage[top] == 0
            stage[top] += 1
            los[top + 1] = los[top] if first else los[top] + n2
            ns[top + 1] = n2 if first else m - n2
            stage[top + 1] = 0
            top += 1
        else:
            vals[nv - 2] = vals[nv - 2] + vals[nv - 1]  # sum(left) + sum(right)
            nv -= 1
            top -= 1
    return vals[0]


@njit(cache=True)
def posterior(
    lik: np.ndarray, w: np.ndarray, rows: np.ndarray, upd: np.ndarray, in_place: bool,
    outlier_floor: float, theta: np.ndarray, best: np.ndarray, count: np.ndarray,
) -> None:
    """`w_i <- w_i (lik_i + floor) / sum`, then the best particle and the update count.

    `lik [>= m, P]` float32 holds `exp(exponent)` of `rows [m]`; where `upd` is False the
    factor is 1 (the row is only renormalised, as the reference's block path does).
    `in_place`: the weights `w [V, P]` are updated at `rows` (the block path; then
    `rows = arange(m)`); otherwise the new weights go to `lik` (the reference's gather path)
    and the caller stores them. `best [V, 6]`, `count [V]` change at the updated rows.
    """
    floor = np.float32(outlier_floor)
    p_count = lik.shape[1]
    los, ns, stage, vals = _sum_stack()
    for i in range(rows.shape[0]):
        r = rows[i]
        row = w[r] if in_place else lik[i]
        # separate loops without branches inside, so each one vectorises
        if in_place:
            if upd[i]:
                for p in range(p_count):
                    row[p] = row[p] * (lik[i, p] + floor)
        else:
            for p in range(p_count):
                row[p] = (lik[i, p] + floor) * w[r, p]
        total = _pairwise_sum_into(row, 0, p_count, los, ns, stage, vals)
        for p in range(p_count):
            row[p] = row[p] / total
        top, j = -np.inf, 0
        for p in range(p_count):
            if row[p] > top:
                top, j = row[p], p
        if upd[i]:
            for c in range(6):
                best[r, c] = theta[c, r, j]
            count[r] += 1


@njit(cache=True)
def resample_rows(
    w: np.ndarray, sub: np.ndarray, srows: np.ndarray, u: np.ndarray, normal: np.ndarray,
    jitter: bool, low: np.ndarray, high: np.ndarray, scale: np.ndarray, v0_floor: float,
    theta: np.ndarray, k: np.ndarray,
) -> None:
    """Systematic resampling of weight rows `w[sub]` into state rows `srows`, with jitter.

    As `systematic_resample` (one offset `u [m]`; the copies of particle j are the positions
    `(u + i) / P` below its cumulative weight), then `theta + scale * normal` clipped to
    `[low, high]` when `jitter`, the kernel constants of `_derived` and uniform weights.
    `normal [6, m, P]` float64 (unused without jitter); `theta [6, V, P]`, `k` float32.
    """
    p_count = w.shape[1]
    idx = np.empty(p_count, np.int64)
    th = np.empty((6, p_count))
    for i in range(sub.shape[0]):
        row, r = sub[i], srows[i]
        total = 0.0
        start = 0
        for j in range(p_count):
            total += np.float64(w[row, j])
        cum = 0.0
        for j in range(p_count):
            cum += np.float64(w[row, j])
            below = np.ceil(p_count * (cum / total) - u[i]) if j < p_count - 1 else p_count
            stop = min(max(np.int64(below), 0), p_count)
            for c in range(start, stop):
                idx[c] = j
            start = max(start, stop)
        for c in range(6):
            for p in range(p_count):
                x = theta[c, r, idx[p]]
                if jitter:
                    x = min(max(x + scale[c] * normal[c, i, p], low[c]), high[c])
                th[c, p] = x
        for p in range(p_count):
            for c in range(6):  # element by element: a slice per particle costs a view
                theta[c, r, p] = th[c, p]
            inv_v0 = 1.0 / max(th[0, p], v0_floor)
            k[0, r, p] = (inv_v0 * inv_v0) ** 2
            k[1, r, p] = th[2, p] * np.sqrt(inv_v0)
            k[2, r, p] = th[1, p]
            k[3, r, p] = th[3, p]
            k[4, r, p] = 0.5 / np.sqrt(max(th[4, p] * th[5, p], 1e-6))
            k[5, r, p] = th[4, p]
            w[row, p] = np.float32(1.0 / p_count)


@njit(cache=True)
def lookup_rows(sorted_ids: np.ndarray, order: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """`[N]` state row of each id (-1 when not tracked): binary search of `ids [N]` in the
    tracked ids sorted (`sorted_ids [V] = ids_of_rows[order]`)."""
    n = sorted_ids.shape[0]
    out = np.full(ids.shape[0], -1, np.int64)
    if n == 0:
        return out
    pos = np.searchsorted(sorted_ids, ids)
    for i in range(ids.shape[0]):
        p = min(pos[i], n - 1)
        if sorted_ids[p] == ids[i]:
            out[i] = order[p]
    return out


@njit(cache=True)
def best_estimate(
    rows: np.ndarray, best: np.ndarray, count: np.ndarray, prior_mean: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """`(theta [N, 6], informative [N])` of `IDMParticleFilter.estimate(method="best")`:
    the best particle `best [V, 6]` and update count `count [V]` of each state row `rows
    [N]`, the prior mean `[6]` and 0 where the row is -1 (untracked)."""
    n = rows.shape[0]
    out = np.empty((n, 6))
    informative = np.zeros(n, np.int64)
    for i in range(n):
        r = rows[i]
        for k in range(6):
            out[i, k] = best[r, k] if r >= 0 else prior_mean[k]
        if r >= 0:
            informative[i] = count[r]
    return out, informative


@njit(cache=True)
def sorted_observations(
    ids: np.ndarray, speed: np.ndarray, gap: np.ndarray, lead_speed: np.ndarray,
    has_leader: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """`IDMParticleFilter.update`'s observations `[N]` in id order (stable), with
    `lead_ok = has_leader & finite(gap) & finite(lead_speed)` and, where not `lead_ok`,
    `gap = 1e3`, `lead_speed = 0`: `(ids, speed, gap, lead_speed, lead_ok)`."""
    order = np.argsort(ids, kind="mergesort")
    n = ids.shape[0]
    ids_s, speed_s = ids[order], speed[order]
    gap_s, lead_s = np.empty(n), np.empty(n)
    lead_ok = np.empty(n, np.bool_)
    for i in range(n):
        o = order[i]
        ok = has_leader[o] and math.isfinite(gap[o]) and math.isfinite(lead_speed[o])
        lead_ok[i] = ok
        gap_s[i] = gap[o] if ok else 1e3
        lead_s[i] = lead_speed[o] if ok else 0.0
    return ids_s, speed_s, gap_s, lead_s, lead_ok


@njit(cache=True)
def due_updates(
    rows: np.ndarray, fresh: np.ndarray, time: float, a_time: np.ndarray, a_lead: np.ndarray,
    min_interval: float, forget_after: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`(dt [N] s, due [N], informative [N])` of the observed state rows `rows [N]`:
    `dt = time - anchor time`, due = not fresh, `dt > 0` and `dt >= min_interval`;
    informative = due, a leader at the anchor and `dt <= forget_after`."""
    n = rows.shape[0]
    dt = np.empty(n)
    due = np.empty(n, np.bool_)
    informative = np.empty(n, np.bool_)
    for i in range(n):
        r = rows[i]
        d = time - a_time[r]
        dt[i] = d
        du = (not fresh[i]) and d > 0 and d >= min_interval
        due[i] = du
        informative[i] = du and a_lead[r] and d <= forget_after
    return dt, due, informative


@njit(cache=True)
def reanchor(
    rows: np.ndarray, due: np.ndarray, time: float, speed: np.ndarray, gap: np.ndarray,
    lead_speed: np.ndarray, lead_ok: np.ndarray, a_time: np.ndarray, a_v: np.ndarray,
    a_gap: np.ndarray, a_vlead: np.ndarray, a_lead: np.ndarray, last_seen: np.ndarray,
    tracked: int, forget_after: float,
) -> bool:
    """Anchor the due rows at this observation, `last_seen = max(last_seen, time)` of every
    observed row; True when some of the `tracked` rows went unseen longer than
    `forget_after` s (the caller drops them)."""
    for i in range(rows.shape[0]):
        if due[i]:
            r = rows[i]
            a_time[r], a_v[r], a_gap[r] = time, speed[i], gap[i]
            a_vlead[r], a_lead[r] = lead_speed[i], lead_ok[i]
    for i in range(rows.shape[0]):
        r = rows[i]
        last_seen[r] = max(last_seen[r], time)
    for r in range(tracked):
        if time - last_seen[r] > forget_after:
            return True
    return False
