"""Compiled metric kernels (numba); the numpy code of `glk_env.metrics.probabilistic` is the spec.

| quantity | kernel | numpy reference |
|---|---|---|
| mixture NLL per instant | `mixture_nll_rows` | `mixture_nll_per_step(..., backend="numpy")` |
| the online scorer's row scores | `score_rows_kernel` | `score_rows(..., backend="numpy")` |

The NLL of one mode is that of `gaussian_nll` (via `regularised_mahalanobis`): the 2x2 position
covariance is symmetrised, its eigenvalues clipped at 0 and floored,

    S' = V diag(lam1, lam2) V^T,  lam = max(tr/2 +- sqrt(((a - d)/2)^2 + b^2), 0) + floor
    NLL = 1/2 (u^2 / lam1 + v^2 / lam2) + 1/2 log(lam1 lam2) + log(2 pi),  (u, v) = V^T d

(for a positive semi-definite S the clip does nothing and the kernel uses the equal
`d^T (S + floor I)^-1 d` and `log det (S + floor I)` in closed form: no trigonometry),
and the mixture is -log sum_m exp(log w_m - NLL_m) (log-sum-exp over the modes with w_m > 0 and
a finite NLL_m). The loop runs per (prediction, instant) and writes straight into the output,
so one call replaces the ~40 numpy calls of the reference (~120 for the row scores); each
row is computed on its own (the result of a row does not depend on the others).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["mixture_nll_rows", "score_rows_kernel"]

_LOG_2PI = math.log(2.0 * math.pi)


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _mode_nll(mx: float, my: float, c00: float, c01: float, c10: float, c11: float,
              tx: float, ty: float, floor_m2: float) -> float:
    """NLL of the truth (tx, ty) under N((mx, my), [[c00, c01], [c10, c11]] regularised)."""
    dx, dy = tx - mx, ty - my
    b = 0.5 * (c01 + c10)
    if c00 >= 0.0 and c11 >= 0.0 and c00 * c11 >= b * b:
        # positive semi-definite (the usual case): clipping does nothing, S' = S + floor I,
        # and its inverse and determinant have closed forms (no trigonometry)
        a, d = c00 + floor_m2, c11 + floor_m2
        det = a * d - b * b
        r2 = (d * dx * dx - 2.0 * b * dx * dy + a * dy * dy) / det
        return 0.5 * r2 + 0.5 * math.log(det) + _LOG_2PI
    # closed-form eigen-decomposition of the symmetric 2x2 [[c00, b], [b, c11]]
    half_tr = 0.5 * (c00 + c11)
    rad = math.hypot(0.5 * (c00 - c11), b)
    lam1 = max(half_tr + rad, 0.0) + floor_m2
    lam2 = max(half_tr - rad, 0.0) + floor_m2
    phi = 0.5 * math.atan2(2.0 * b, c00 - c11)  # angle of the lam1 eigenvector
    cs, sn = math.cos(phi), math.sin(phi)
    u = cs * dx + sn * dy
    v = -sn * dx + cs * dy
    r2 = u * u / lam1 + v * v / lam2
    return 0.5 * r2 + 0.5 * (math.log(lam1) + math.log(lam2)) + _LOG_2PI


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _mixture_point_nll(pred: np.ndarray, cov: np.ndarray, truth: np.ndarray,
                       logw: np.ndarray, r: int, s: int, floor_m2: float,
                       terms: np.ndarray) -> float:
    """-log sum_k w_k N(truth_{r,s} | mode k) of row r at point s over the modes with a
    weight and a finite NLL (NaN when there is none); `terms [M]` is scratch space."""
    # one exit per loop and one return (no `continue`, no early return): numba then prunes
    # the arrays' reference counts, which otherwise cost the caller an atomic pair per array
    # per point (see CONTRIBUTING, compiled kernels)
    top = -np.inf
    for k in range(pred.shape[1]):
        term = -np.inf
        if logw[r, k] != -np.inf:
            nll = _mode_nll(pred[r, k, s, 0], pred[r, k, s, 1], cov[r, k, s, 0, 0],
                            cov[r, k, s, 0, 1], cov[r, k, s, 1, 0], cov[r, k, s, 1, 1],
                            truth[r, s, 0], truth[r, s, 1], floor_m2)
            if math.isfinite(nll):
                term = logw[r, k] - nll
                top = max(top, term)
        terms[k] = term
    # log sum_k exp(terms_k) = top + log sum_k exp(terms_k - top)
    total = 0.0
    for k in range(pred.shape[1] if top != -np.inf else 0):
        if terms[k] != -np.inf:
            total += math.exp(terms[k] - top)
    return -(top + math.log(total)) if top != -np.inf else np.nan


@njit(cache=True, nogil=True, error_model="numpy")
def mixture_nll_rows(
    pred: np.ndarray,
    cov: np.ndarray,
    truth: np.ndarray,
    logw: np.ndarray,
    valid: np.ndarray,
    floor_m2: float,
    out: np.ndarray,
) -> None:
    """Write NLL_t = -log sum_m w_m N(truth_t | pred_{m,t}, cov_{m,t}) into `out [N, T]`.

    Args:
        pred: `[N, M, T, 2]` m (C-contiguous float64).
        cov: `[N, M, T, 2, 2]` m^2.
        truth: `[N, T, 2]` m.
        logw: `[N, M]` log mixture weights, -inf for modes left out.
        valid: `[N, T]` bool; NaN is written at invalid instants.
        floor_m2: covariance floor, m^2 (> 0).
        out: `[N, T]` float64; NaN where no mode has a finite term.
    """
    terms = np.empty(pred.shape[1])
    for i in range(pred.shape[0]):
        for s in range(pred.shape[2]):
            out[i, s] = (_mixture_point_nll(pred, cov, truth, logw, i, s, floor_m2, terms)
                         if valid[i, s] else np.nan)

@njit(cache=True, nogil=True, error_model="numpy")
def _row_is_finite(pred: np.ndarray, cov: np.ndarray, truth: np.ndarray,
                   mode_valid: np.ndarray, r: int) -> bool:
    """Whether row r's truth, and its valid modes' means and covariances, are finite."""
    for s in range(pred.shape[2]):
        if not (math.isfinite(truth[r, s, 0]) and math.isfinite(truth[r, s, 1])):
            return False
        for k in range(pred.shape[1]):
            if not mode_valid[r, k]:
                continue
            if not (math.isfinite(pred[r, k, s, 0]) and math.isfinite(pred[r, k, s, 1])):
                return False
            for i in range(2):
                for j in range(2):
                    if not math.isfinite(cov[r, k, s, i, j]):
                        return False
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def score_rows_kernel(
    pred: np.ndarray,
    cov: np.ndarray,
    truth: np.ndarray,
    logw: np.ndarray,
    mode_valid: np.ndarray,
    at: np.ndarray,
    last: np.ndarray,
    floor_m2: float,
    out: np.ndarray,
    hz: np.ndarray,
) -> int:
    """The online scorer's row scores (`glk_env.metrics.online_scores.score_rows`, whose
    numpy composition is the reference) for R complete predictions.

    Args:
        pred, cov, truth, mode_valid: as `score_rows` (`[R, M, P, 2]`, `[R, M, P, 2, 2]`,
            `[R, P, 2]`, `[R, M]`; C-contiguous).
        logw: `[R, M]` log mixture weights (-inf for modes left out).
        at: `[A]` int, the points ADE and NLL average over.
        last: `[Hr]` int, the point of each reporting horizon (-1: none).
        floor_m2: covariance floor, m^2.
        out: `[3, R]` written: minADE (over `at`), minFDE (the last point), NLL (mean over
            `at` of the per-point mixture NLL, NaN if none is finite), m, m, nats.
        hz: `[R, Hr]` written: the minADE mode's displacement at `last`, NaN where -1.

    Returns:
        -1, or the first row with a non-finite truth or valid-mode value (nothing written
        from that row on).
    """
    r_n, m_n, p_n = pred.shape[0], pred.shape[1], pred.shape[2]
    terms = np.empty(m_n)
    for r in range(r_n):
        if not _row_is_finite(pred, cov, truth, mode_valid, r):
            return r
        best, best_ade, min_fde = -1, np.inf, np.inf
        for k in range(m_n):
            if not mode_valid[r, k]:
                continue
            # ADE_k = sum_a e_{k, at_a} / A; FDE_k = e_{k, P-1}
            total = 0.0
            for a in at:
                total += math.hypot(pred[r, k, a, 0] - truth[r, a, 0],
                                    pred[r, k, a, 1] - truth[r, a, 1])
            ade_k = total / at.size
            if ade_k < best_ade:
                best, best_ade = k, ade_k
            s = p_n - 1
            min_fde = min(min_fde, math.hypot(pred[r, k, s, 0] - truth[r, s, 0],
                                              pred[r, k, s, 1] - truth[r, s, 1]))
        out[0, r] = best_ade if best >= 0 else np.nan
        out[1, r] = min_fde if best >= 0 else np.nan
        # NLL: mean over `at` of -log sum_k w_k N(truth | mode k), defined points only
        nll_sum, nll_count = 0.0, 0
        for a in at:
            nll = _mixture_point_nll(pred, cov, truth, logw, r, a, floor_m2, terms)
            if math.isfinite(nll):
                nll_sum += nll
                nll_count += 1
        out[2, r] = nll_sum / nll_count if nll_count else np.nan
        for h in range(last.size):
            s = last[h]
            if s < 0 or best < 0:
                hz[r, h] = np.nan
            else:
                hz[r, h] = math.hypot(pred[r, best, s, 0] - truth[r, s, 0],
                                      pred[r, best, s, 1] - truth[r, s, 1])
    return -1
