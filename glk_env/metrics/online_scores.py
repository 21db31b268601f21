"""The online scorer's numbers for a batch of complete predictions, from the metrics functions.

A row is one (agent, model) prediction whose evaluation points have all arrived: P instants
at offsets `taus [P]` s after issue, the predicted modes there and the true positions. Every
number is one of `glk_env.metrics`' definitions applied to these arrays:

    e_{r,m,p}   = displacement_errors(pred, truth)                 [R, M, P] m (valid modes)
    ADE_{r,m}   = ade_from_errors(e)     (mean over the points)     [R, M]
    FDE_{r,m}   = fde_from_errors(e)     (the last point)           [R, M]
    minADE_r    = masked_min(ADE), minFDE_r = masked_min(FDE)       [R]
    miss_r      = miss_indicator(minFDE, threshold)                 [R]
    NLL_r       = mean_over_instants(mixture_nll_per_step(...))     [R] nats
    e_{r,h}     = e_{r, best_mode(ADE), p_h}, p_h = last point with tau_p <= h   [R, Hr]

With `points="horizons"` ADE and NLL take the points p_h of the reporting horizons (one per
horizon that has a point at or before it; a point may serve several horizons) instead of
every point.

`backend="numba"` (default) computes the same numbers in one compiled call
(`glk_env.metrics.kernels.score_rows_kernel`); the numpy composition above is its reference,
and `tests/test_metrics_kernels.py` holds the two equal. Bad input (a non-finite truth or
valid-mode value) is reported by the reference's ValueError.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from glk_env.metrics.displacement import (
    ade_from_errors,
    best_mode,
    displacement_errors,
    fde_from_errors,
    masked_min,
    miss_indicator,
)
from glk_env.metrics.kernels import score_rows_kernel
from glk_env.metrics.pending import EPS_T
from glk_env.metrics.probabilistic import (
    mean_over_instants,
    mixture_nll_per_step,
    mixture_weights,
)

__all__ = ["RowScores", "score_points", "score_rows"]


@dataclass(frozen=True)
class RowScores:
    """Per row: `ade`, `fde` (minADE / minFDE, m), `nll` (nats), `miss` (1.0 / 0.0), each
    `[R]`, and `horizon_errors [R, Hr]` m (NaN where no point precedes the horizon)."""

    ade: np.ndarray
    fde: np.ndarray
    nll: np.ndarray
    miss: np.ndarray
    horizon_errors: np.ndarray


def score_points(taus: np.ndarray, horizons_s: np.ndarray, points: str
                 ) -> tuple[np.ndarray, np.ndarray]:
    """`(at [A], last [Hr])`: the points ADE and NLL average over (`points`, see the module
    docstring), and p_h, the last point at or before each reporting horizon (-1: none);
    `taus [P]` s increasing, `horizons_s [Hr]` s sorted."""
    last = np.searchsorted(taus, horizons_s + EPS_T, side="right") - 1
    has = last >= 0
    at = last[has] if points == "horizons" and has.any() else np.arange(taus.size)
    return at, last


def score_rows(
    pred: np.ndarray,
    cov: np.ndarray,
    truth: np.ndarray,
    prob: np.ndarray,
    mode_valid: np.ndarray,
    taus: np.ndarray,
    horizons_s: np.ndarray,
    points: str,
    floor_m2: float,
    threshold_m: float,
    backend: str = "numba",
) -> RowScores:
    """Scores of R complete predictions (see the module docstring).

    Args:
        pred: `[R, M, P, 2]` m, the modes' mean positions at the evaluation points.
        cov: `[R, M, P, 2, 2]` m^2, their position covariances.
        truth: `[R, P, 2]` m.
        prob: `[R, M]` mode probabilities; `mode_valid`: `[R, M]` bool.
        taus: `[P]` s, the points' offsets after issue (increasing).
        horizons_s: `[Hr]` s, the reporting horizons (sorted).
        points: "steps" or "horizons" (what ADE and NLL average over).
        floor_m2: covariance floor of the NLL, m^2; threshold_m: miss threshold, m.
        backend: "numba" (the compiled kernel) or "numpy" (the reference).
    """
    at, last = score_points(taus, horizons_s, points)
    has = last >= 0
    if backend == "numba":
        with np.errstate(divide="ignore"):
            logw = np.log(mixture_weights(prob, mode_valid))  # -inf for the modes left out
        out = np.empty((3, pred.shape[0]))
        hz = np.empty((pred.shape[0], horizons_s.size))
        bad = score_rows_kernel(np.ascontiguousarray(pred, dtype=np.float64),
                                np.ascontiguousarray(cov, dtype=np.float64),
                                np.ascontiguousarray(truth, dtype=np.float64), logw,
                                np.ascontiguousarray(mode_valid, dtype=bool), at, last,
                                float(floor_m2), out, hz)
        if bad < 0:
            return RowScores(ade=out[0], fde=out[1], nll=out[2],
                             miss=miss_indicator(out[1], threshold_m), horizon_errors=hz)
        # a non-finite value: the reference names it (ValueError)
    elif backend != "numpy":
        raise ValueError(f"backend must be 'numba' or 'numpy', got {backend!r}")
    err = displacement_errors(pred, truth, None, mode_valid)  # [R, M, P]
    valid = np.ones(truth.shape[:2], dtype=bool)  # complete rows: every point arrived
    nll_t = mixture_nll_per_step(pred, cov, truth, prob, None, mode_valid, floor_m2)  # [R, P]
    if points == "horizons" and has.any():
        ade_modes = ade_from_errors(err[:, :, at], np.ones((err.shape[0], at.size), bool))
        nll = mean_over_instants(nll_t[:, at])
    else:
        ade_modes = ade_from_errors(err, valid)
        nll = mean_over_instants(nll_t)
    best = best_mode(ade_modes, mode_valid)  # [R], the minADE mode
    min_fde = masked_min(fde_from_errors(err, valid), mode_valid)
    best_err = np.take_along_axis(err, best[:, None, None], axis=1)[:, 0]  # [R, P]
    hz = np.where(has, best_err[:, np.maximum(last, 0)], np.nan)
    return RowScores(ade=masked_min(ade_modes, mode_valid), fde=min_fde, nll=nll,
                     miss=miss_indicator(min_fde, threshold_m), horizon_errors=hz)
