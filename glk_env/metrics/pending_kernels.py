"""Compiled steps of the online scorer's pending predictions (numba); the numpy code of
`glk_env.metrics.pending.PendingRing` (`record`, `tracks_at`) and
`glk_env.metrics.online_scores.score_rows(backend="numpy")` is the spec.

- `advance_ring`: record the truth of every due slot, list the slots whose horizon is
  reached (reference: `OnlineScorer._advance_reference` with `PendingRing.record`);
- `score_slot`: interpolate one model's prediction of a slot to its evaluation points and
  score it (reference: `PendingRing.tracks_at` and `score_rows(backend="numpy")`);
  `score_slots`: `score_slot` of each of a slot's G models, in one call.

Why: the reference spends ~60 numpy calls per env step on arrays of a few hundred numbers;
these two calls do the same arithmetic in one pass each. The conventions are the
reference's, restated where the kernel implements them:

    due_k  = tau_k > eps and tau_k <= h + eps,            tau_k = now - t_issue_k
    done_k = tau_k > h + eps or (due_k and tau_k >= h - eps)
    x(tau) = (1 - w) x(t_{j-1}) + w x(t_j),  w = (tau - t_{j-1}) / (t_j - t_{j-1}),
             x(t_0 = 0) = the position at issue (zero covariance); w = 1 on a grid point
    w_m    = p_m / sum_usable p   (usable: valid, finite, >= 0; equal when the sum is 0)
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from glk_env.metrics.kernels import score_rows_kernel

__all__ = ["advance_ring", "score_slot", "score_slots"]


@njit(cache=True, nogil=True)
def advance_ring(
    seq: np.ndarray, t_issue: np.ndarray, rows: np.ndarray, horizon: float, now: float,
    eps: float, ids: np.ndarray, alive: np.ndarray, pts_truth: np.ndarray,
    pts_tau: np.ndarray, points: np.ndarray, sorted_ids: np.ndarray, order: np.ndarray,
    valid: np.ndarray, position: np.ndarray,
) -> np.ndarray:
    """Add the evaluation point `now` (s) to every live, due slot of a ring and return the
    slots whose horizon is reached (or passed), in slot order.

    Args:
        seq, t_issue, rows: `[K]` the ring's issue numbers (-1: free), issue times (s) and
            agents per slot.
        horizon, now, eps: s.
        ids, alive: `[K, N]` the slots' agents and whether each was observed at every point.
        pts_truth, pts_tau, points: `[K, P, N, 2]` m, `[K, P]` s, `[K]`: appended to (the
            caller guarantees room for one more point per slot).
        sorted_ids, order: the scene's ids sorted (stable) and the sorting permutation.
        valid, position: the scene's `[N0]` bool and `[N0, 2]` m.
    """
    n_ids = sorted_ids.shape[0]
    done = np.empty(seq.shape[0], np.int64)
    n_done = 0
    for k in range(seq.shape[0]):
        if seq[k] < 0:
            continue
        tau = now - t_issue[k]
        due = tau > eps and tau <= horizon + eps
        if due:
            p = points[k]
            for i in range(rows[k]):
                if n_ids == 0:  # nobody in the scene: no truth, the agent is gone
                    pts_truth[k, p, i, 0] = 0.0
                    pts_truth[k, p, i, 1] = 0.0
                    alive[k, i] = False
                    continue
                j = min(np.searchsorted(sorted_ids, ids[k, i]), n_ids - 1)
                row = order[j]
                pts_truth[k, p, i, 0] = position[row, 0]
                pts_truth[k, p, i, 1] = position[row, 1]
                alive[k, i] = alive[k, i] and sorted_ids[j] == ids[k, i] and valid[row]
            pts_tau[k, p] = tau
            points[k] = p + 1
        if tau > horizon + eps or (due and tau >= horizon - eps):
            done[n_done] = k
            n_done += 1
    return done[:n_done]


@njit(cache=True, nogil=True)
def _interpolation(times: np.ndarray, taus: np.ndarray, eps: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """Per evaluation point: the grid point at or after it `j`, its weight `w` and whether
    the left neighbour is the issue instant; and whether every point is on the grid."""
    p_n = taus.shape[0]
    j = np.empty(p_n, np.int64)
    w = np.empty(p_n)
    from_start = np.empty(p_n, np.bool_)
    on_grid = True
    for p in range(p_n):
        t = min(taus[p], times[-1])
        j[p] = np.searchsorted(times, t - eps)
        t1 = times[j[p]]
        t0 = times[j[p] - 1] if j[p] > 0 else 0.0
        w[p] = 1.0 if abs(t1 - t) <= eps else (t - t0) / (t1 - t0)
        from_start[p] = j[p] == 0
        on_grid = on_grid and w[p] == 1.0
    return j, w, from_start, on_grid


@njit(cache=True, nogil=True)
def _log_weights(pr: np.ndarray, ok: np.ndarray, src: np.ndarray) -> np.ndarray:
    """`[R, M]` log mixture weights of the rows `src` (`mixture_weights`; -inf: left out)."""
    m_n = pr.shape[1]
    logw = np.empty((src.shape[0], m_n))
    for r in range(src.shape[0]):
        a = src[r]
        total, count = 0.0, 0
        for m in range(m_n):
            p = pr[a, m] if ok[a, m] else 0.0
            if ok[a, m] and math.isfinite(p) and p >= 0:
                total += p
                count += 1
        for m in range(m_n):
            p = pr[a, m] if ok[a, m] else 0.0
            usable = ok[a, m] and math.isfinite(p) and p >= 0
            if total > 0:
                logw[r, m] = math.log(p / total) if usable else -np.inf
            else:
                logw[r, m] = math.log(1.0 / max(count, 1)) if usable else -np.inf
    return logw


@njit(cache=True, nogil=True)  # error_model="numpy" here made the call 2x slower
def score_slot(
    mu: np.ndarray, sig: np.ndarray, pr: np.ndarray, ok: np.ndarray, src: np.ndarray,
    cols: np.ndarray, start: np.ndarray, truth: np.ndarray, times: np.ndarray,
    taus: np.ndarray, eps: float, at: np.ndarray, last: np.ndarray, floor_m2: float,
    out: np.ndarray, hz: np.ndarray,
) -> int:
    """One model's scores of the complete agents of one slot (`score_rows_kernel` on the
    prediction interpolated to the slot's evaluation points).

    Args:
        mu, sig: the model's `[N0, M, T, D]` mean and `[N0, M, T, D, D]` covariance (the
            first two state components are the position, m and m^2), on `times [T]` s.
        pr, ok: `[N0, M]` mode probabilities and validity.
        src: `[R]` the prediction rows of the scored agents; `cols`: `[R]` their columns in
            the slot (`start [N, 2]` m, the positions at issue; `truth [P', N, 2]` m, the
            truth at the slot's points).
        taus: `[P]` s, the evaluation points' offsets; `at`, `last`: as `score_rows_kernel`.
        out, hz: `[3, R]`, `[R, Hr]` written (see `score_rows_kernel`).

    Returns:
        -1, or the first row with a non-finite value (the reference names it).
    """
    r_n, m_n, p_n = src.shape[0], mu.shape[1], taus.shape[0]
    j, w, from_start, on_grid = _interpolation(times, taus, eps)
    pred = np.empty((r_n, m_n, p_n, 2))
    cov = np.empty((r_n, m_n, p_n, 2, 2))
    tru = np.empty((r_n, p_n, 2))
    mode_valid = np.empty((r_n, m_n), np.bool_)
    for r in range(r_n):
        a, c = src[r], cols[r]
        for p in range(p_n):
            tru[r, p, 0], tru[r, p, 1] = truth[p, c, 0], truth[p, c, 1]
        for m in range(m_n):
            mode_valid[r, m] = ok[a, m]
            for p in range(p_n):
                j1 = j[p]
                for u in range(2):
                    x1 = mu[a, m, j1, u]
                    if on_grid:  # the grid value itself, as the reference takes it
                        pred[r, m, p, u] = x1
                    else:
                        x0 = start[c, u] if from_start[p] else mu[a, m, j1 - 1, u]
                        pred[r, m, p, u] = (1.0 - w[p]) * x0 + w[p] * x1
                    for v in range(2):
                        s1 = sig[a, m, j1, u, v]
                        if on_grid:
                            cov[r, m, p, u, v] = s1
                        else:
                            s0 = 0.0 if from_start[p] else sig[a, m, j1 - 1, u, v]
                            cov[r, m, p, u, v] = (1.0 - w[p]) * s0 + w[p] * s1
    logw = _log_weights(pr, ok, src)
    return score_rows_kernel(pred, cov, tru, logw, mode_valid, at, last, floor_m2, out, hz)


@njit(cache=True, nogil=True)
def score_slots(
    mus: tuple, sigs: tuple, prs: tuple, oks: tuple,  # type: ignore[type-arg]
    src: np.ndarray, cols: np.ndarray, start: np.ndarray, truth: np.ndarray,
    times: np.ndarray, taus: np.ndarray, eps: float, at: np.ndarray, last: np.ndarray,
    floor_m2: float, out: np.ndarray, hz: np.ndarray,
) -> int:
    """`score_slot` of model g = 0 .. G-1 of a slot into `out[g] [3, R]` and `hz[g] [R, Hr]`:
    the tracks come as homogeneous tuples `mus`, `sigs`, `prs`, `oks` (G arrays of one type
    each); the other arguments as `score_slot`'s. One call instead of G (the same numbers:
    each model is `score_slot` itself). Returns -1, or the first bad row of the first model
    that has one."""
    for g in range(len(mus)):
        bad = score_slot(mus[g], sigs[g], prs[g], oks[g], src, cols, start, truth, times, taus,
                         eps, at, last, floor_m2, out[g], hz[g])
        if bad >= 0:
            return bad
    return -1
