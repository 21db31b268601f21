"""Compiled metric kernels (numba); the numpy code of `glk_env.metrics.probabilistic` is the spec.

| quantity | kernel | numpy reference |
|---|---|---|
| mixture NLL per instant | `mixture_nll_rows` | `mixture_nll_per_step(..., backend="numpy")` |

The NLL of one mode is that of `gaussian_nll` (via `regularised_mahalanobis`): the 2x2 position
covariance is symmetrised, its eigenvalues clipped at 0 and floored,

    S' = V diag(lam1, lam2) V^T,  lam = max(tr/2 +- sqrt(((a - d)/2)^2 + b^2), 0) + floor
    NLL = 1/2 (u^2 / lam1 + v^2 / lam2) + 1/2 log(lam1 lam2) + log(2 pi),  (u, v) = V^T d

and the mixture is -log sum_m exp(log w_m - NLL_m) (log-sum-exp over the modes with w_m > 0 and
a finite NLL_m). The loop runs per (prediction, instant) and writes straight into the output,
so one call replaces the ~40 numpy calls of the reference; each row is computed on its own
(the result of a row does not depend on the others).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["mixture_nll_rows"]

_LOG_2PI = math.log(2.0 * math.pi)


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _mode_nll(mx: float, my: float, c00: float, c01: float, c10: float, c11: float,
              tx: float, ty: float, floor_m2: float) -> float:
    """NLL of the truth (tx, ty) under N((mx, my), [[c00, c01], [c10, c11]] regularised)."""
    dx, dy = tx - mx, ty - my
    b = 0.5 * (c01 + c10)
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
    n, m, t = pred.shape[0], pred.shape[1], pred.shape[2]
    terms = np.empty(m)
    for i in range(n):
        for s in range(t):
            if not valid[i, s]:
                out[i, s] = np.nan
                continue
            top = -np.inf
            for k in range(m):
                terms[k] = -np.inf
                if logw[i, k] == -np.inf:
                    continue
                nll = _mode_nll(pred[i, k, s, 0], pred[i, k, s, 1], cov[i, k, s, 0, 0],
                                cov[i, k, s, 0, 1], cov[i, k, s, 1, 0], cov[i, k, s, 1, 1],
                                truth[i, s, 0], truth[i, s, 1], floor_m2)
                if math.isfinite(nll):
                    terms[k] = logw[i, k] - nll
                    top = max(top, terms[k])
            if top == -np.inf:
                out[i, s] = np.nan
                continue
            # log sum_m exp(terms_m) = top + log sum_m exp(terms_m - top)
            total = 0.0
            for k in range(m):
                if terms[k] != -np.inf:
                    total += math.exp(terms[k] - top)
            out[i, s] = -(top + math.log(total))
