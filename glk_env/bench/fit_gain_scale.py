"""The split fit (`glk-fit --objective ade-scale`): the GLK gain for the mean, one scale for the
spread.

**Invariance (Theorem 1).** For c > 0 map (s_cv^2, s_ls^2) -> (c s_cv^2, c s_ls^2), per component:

    K'     = c s_cv^2 / (c s_cv^2 + c s_ls^2)              = K
    Sigma' = c^2 s_cv^2 s_ls^2 / (c (s_cv^2 + s_ls^2))      = c Sigma

The mean recursion mu_t = (I - K) A mu_{t-1} + K g(mu_{t-1}) holds no variance (A is dt, g is
the route geometry), so from the same mu_0, mu'_t = mu_t for every t. M_t = (I - K) A +
K grad_g(mu_{t-1}) depends on K and mu_{t-1} only (eq. nabla: theta_l, v / |v|, dt), so
M'_t = M_t, and by induction from Sigma'_0 = 0 = c Sigma_0:

    Sigma'_t = M_t Sigma'_{t-1} M_t^T + c Sigma = c (M_t Sigma_{t-1} M_t^T + Sigma) = c Sigma_t.

The same argument covers every other covariance input of the lane-following models: the CV
fallback (Sigma_cv = diag(s_cv^2) -> c Sigma_cv, M = A), lane snapping (K = I, noise s_ls^2 -> c)
and Remark 1 (it multiplies s_ls^2 by a factor of the initial offset, which c leaves alone); the
modes and their probabilities come from the association, which holds no variance. So scaling
both variances by c leaves every mean and probability unchanged and multiplies every covariance
by c (`scaled_variances`; tested with hypothesis in `tests/test_fit_gain_scale.py`: exactly
for c a power of 2, to rounding otherwise).

**Hence the fit separates** (one gain cannot be chosen for both the mean and the spread, but
Theorem 1 has two free numbers: the ratio s_ls^2 / s_cv^2, i.e. K, and a common level):

1. *Gain, for the mean*: K (one per component group: scalar, or positions and velocities for
   pos-vel) minimises the bench's ADE (most probable mode, the number `glk-bench` reports),
   searched as logit K within `GAIN_BOUNDS` on a grid of `GAIN_GRID` points, then refined
   (bounded Brent for one gain, Nelder-Mead for two), at the reference level
   s_cv^2 = start (default: the model's default), s_ls^2 = s_cv^2 (1 - K) / K.
2. *Scale, for the spread*: c maximises the bench's likelihood (minimises its NLL) of that
   one prediction with every covariance times c: by the invariance no rollout is needed.
   Without the covariance floor it is closed-form: per point NLL = r2 / (2 c) + log c + const
   (2-D), so c* = mean(r2) / 2 with the bench's averaging (`closed_form_scale`); with the floor
   (`COV_FLOOR_M2`) and for mixtures it is a 1-D search in log c on a grid around that value,
   refined by bounded Brent (`ml_scale`).

The fitted parameters are s_cv^2 = c s0, s_ls^2 = c s0 (1 - K) / K. Models whose mean does not
depend on their variances (cv: K = 0; ls-cv: K = I) have no gain: all their parameters set the
spread, and the split fit is the joint NLL fit (`fit_recording` records `objective` either way).

With the fallback shared (`glk-fit --fallback shared`), GLK's CV fallback (agents with no
usable lane) takes the same s_cv^2, so K also fixes the ratio of the fallback's spread to the
lane rows' (s_cv^2 / Sigma = 1 / (1 - K)); a large K widens the fallback rows (measured in
`experiments/calibration_cross.py`). The default, `--fallback separate`
(`glk_env.bench.fit_fallback`), runs this fit on the lane rows only and fits the fallback's
own `sigma_fallback2` on the fallback rows; `scaled_variances` scales it with the others.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy.optimize import minimize, minimize_scalar

from glk_env.bench.fit import (
    _LOG_BOUND,
    ModelFit,
    StackedInstants,
    _expand,
    _start_values,
    fitted_params,
    glk_gain_noise,
    stacked_nll,
)
from glk_env.bench.protocol import Protocol, aligned_prediction, is_stateful, score_sample_index
from glk_env.metrics.displacement import ade, masked_mean
from glk_env.metrics.probabilistic import mixture_nll, regularised_mahalanobis
from glk_env.predictors.base import Predictor, make

__all__ = [
    "GAIN_BOUNDS",
    "GAIN_GRID",
    "AlignedPrediction",
    "closed_form_scale",
    "fit_gain_scale",
    "has_gain",
    "ml_scale",
    "scaled_variances",
    "stacked_prediction",
]

GAIN_BOUNDS = (1e-3, 1.0 - 1e-3)
"""Per-step K searched (K = 0 is CV, K = 1 lane snapping, both outside Theorem 1's open range)."""
GAIN_GRID = 15
"""Grid points in logit K before the refinement (at most `max_evals` // 2)."""
_VARIANCES = ("sigma_cv2", "sigma_ls2", "sigma_fallback2")  # what `scaled_variances` scales
_SCALE_GRID = np.linspace(-12.0, 12.0, 49)  # log c around the closed form: e^-12 .. e^12


AlignedPrediction = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""`(xy [R, M, T, 2], cov [R, M, T, 2, 2], prob [R, M], mode_valid [R, M])` at the score points."""


def scaled_variances(params: Mapping[str, Any], c: float) -> dict[str, Any]:
    """`params` with every variance of `FIT_PARAMS` times `c` (> 0): same means, covariance x c."""
    if not (math.isfinite(c) and c > 0):
        raise ValueError(f"scale c must be a finite number > 0, got {c!r}")
    return {k: (np.asarray(v, dtype=np.float64) * c if k in _VARIANCES else v)
            for k, v in params.items()}


def has_gain(model: str) -> bool:
    """True for the GLK blends: both variances fitted and K strictly between 0 and I."""
    return (set(fitted_params(model)) == {"sigma_cv2", "sigma_ls2"}
            and getattr(make(model), "blend", None) == "glk")


def stacked_prediction(
    predictor: Predictor, stacked: StackedInstants, protocol: Protocol
) -> AlignedPrediction:
    """One prediction of the stacked scene, aligned to its rows and sampled at the score points."""
    pred = predictor.predict(stacked.scene, protocol.horizon_s, protocol.predict_dt)
    return aligned_prediction(pred, stacked.scene.ids, score_sample_index(protocol))


def _best_mode(prob: np.ndarray, mode_valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`(best [R], has [R])`: the most probable valid mode, as the bench takes it."""
    return np.argmax(np.where(mode_valid, prob, -1.0), axis=1), np.any(mode_valid, axis=1)


def _ade(aligned: AlignedPrediction, truth: np.ndarray) -> float:
    """The bench's "ade": mean over predictions of the most probable mode's ADE, m."""
    xy, _, prob, mode_valid = aligned
    best, has = _best_mode(prob, mode_valid)
    per_mode = ade(xy, truth)  # [R, M]
    return masked_mean(np.take_along_axis(per_mode, best[:, None], axis=1)[:, 0], has)[0]


def _nll(aligned: AlignedPrediction, truth: np.ndarray, c: float) -> float:
    """The bench's "nll" with every covariance times `c`, nats."""
    xy, cov, prob, mode_valid = aligned
    return masked_mean(mixture_nll(xy, c * cov, truth, prob, None, mode_valid))[0]


def closed_form_scale(aligned: AlignedPrediction, truth: np.ndarray, floor_m2: float) -> float:
    """c* = mean(r2) / 2: the maximum-likelihood scale of the most probable mode's covariance
    S + floor I (r2 = d^T (S + floor I)^-1 d, averaged per prediction, then over predictions),
    exact when the floor does not scale with c (i.e. when it is negligible) and M = 1."""
    xy, cov, prob, mode_valid = aligned
    best, has = _best_mode(prob, mode_valid)
    take = np.take_along_axis
    mean = take(xy, best[:, None, None, None], axis=1)[:, 0]
    s = take(cov, best[:, None, None, None, None], axis=1)[:, 0]
    r2, _, finite = regularised_mahalanobis(mean, s, truth, floor_m2)
    per_pred = np.where(finite, r2, 0.0).sum(1) / np.maximum(finite.sum(1), 1)
    return masked_mean(per_pred, has & finite.any(1))[0] / 2.0


def ml_scale(
    aligned: AlignedPrediction, truth: np.ndarray, max_iter: int = 60
) -> tuple[float, float, bool]:
    """`(c, nll, converged)`: the scale of every covariance minimising the bench NLL (module
    docstring, step 2): a grid in log c around `closed_form_scale`, then bounded Brent between
    the best grid point's neighbours."""
    c0 = closed_form_scale(aligned, truth, 1e-12)
    if not (math.isfinite(c0) and c0 > 0):
        return 1.0, _nll(aligned, truth, 1.0), False
    grid = np.clip(math.log(c0) + _SCALE_GRID, -_LOG_BOUND, _LOG_BOUND)
    values = np.array([_nll(aligned, truth, math.exp(g)) for g in grid])
    j = int(np.nanargmin(np.where(np.isfinite(values), values, np.inf)))
    lo, hi = grid[max(j - 1, 0)], grid[min(j + 1, grid.size - 1)]
    if hi <= lo:
        return math.exp(grid[j]), float(values[j]), False
    res = minimize_scalar(lambda lc: _nll(aligned, truth, math.exp(lc)), bounds=(lo, hi),
                          method="bounded", options={"maxiter": max_iter, "xatol": 1e-6})
    if res.fun <= values[j]:
        return math.exp(float(res.x)), float(res.fun), bool(res.success)
    return math.exp(grid[j]), float(values[j]), bool(res.success)


def _logit_bounds() -> tuple[float, float]:
    lo, hi = GAIN_BOUNDS
    return math.log(lo / (1 - lo)), math.log(hi / (1 - hi))


def _gains(logits: np.ndarray) -> np.ndarray:
    lo, hi = _logit_bounds()
    return 1.0 / (1.0 + np.exp(-np.clip(logits, lo, hi)))


def _params_at(
    level: np.ndarray, gains: np.ndarray, components: str, c: float = 1.0
) -> dict[str, float | list[float]]:
    """s_cv^2 = c s0, s_ls^2 = c s0 (1 - K) / K per group (`level`, `gains` `[G]`)."""
    cv = c * level
    return {"sigma_cv2": _expand(cv, components),
            "sigma_ls2": _expand(cv * (1.0 - gains) / gains, components)}


def _search_gain(
    ade_of: Any, groups: int, max_evals: int
) -> tuple[np.ndarray, bool]:
    """`(logits [G], converged)` minimising `ade_of(logits)` (module docstring, step 1)."""
    lo, hi = _logit_bounds()
    grid = np.linspace(lo, hi, max(2, min(GAIN_GRID, max_evals // 2)))
    diag = [ade_of(np.full(groups, g)) for g in grid]
    j = int(np.argmin(diag))  # ties: the smallest gain
    best = np.full(groups, grid[j])
    budget = max_evals - grid.size
    if budget < 1:
        return best, False
    step = grid[1] - grid[0]
    if groups == 1:
        res = minimize_scalar(lambda u: ade_of(np.array([u])),
                              bounds=(max(lo, grid[j] - step), min(hi, grid[j] + step)),
                              method="bounded", options={"maxiter": budget, "xatol": 1e-3})
        x, ok = np.array([float(res.x)]), bool(res.success)
    else:
        simplex = np.vstack([best, best + step * np.eye(groups)])
        res = minimize(ade_of, best, method="Nelder-Mead",
                       options={"maxfev": budget, "xatol": 1e-3, "fatol": 1e-6,
                                "initial_simplex": np.clip(simplex, lo, hi)})
        x, ok = np.clip(np.asarray(res.x), lo, hi), bool(res.success)
    return (x if ade_of(x) < ade_of(best) else best), ok


def fit_gain_scale(
    model: str,
    stacked: StackedInstants,
    protocol: Protocol,
    *,
    start: Mapping[str, Any] | None = None,
    components: str = "scalar",
    max_evals: int = 60,
    fixed: Mapping[str, Any] | None = None,
) -> ModelFit:
    """The split fit of a GLK blend (module docstring): K by ADE, then c by maximum likelihood.

    Args as `glk_env.bench.fit.fit_model`; `start` sets the reference level s0 (its
    `sigma_cv2`) and the start NLL; `max_evals` bounds the rollouts of the gain search (the
    scale search needs none). ValueError for a model without a gain (`has_gain`).
    """
    if isinstance(max_evals, bool) or not isinstance(max_evals, int) or max_evals < 1:
        raise ValueError(f"max_evals must be an integer >= 1, got {max_evals!r}")
    if components not in ("scalar", "pos-vel"):
        raise ValueError(f"components must be 'scalar' or 'pos-vel', got {components!r}")
    fixed = dict(fixed or {})
    if is_stateful(make(model, **fixed)):
        raise ValueError(f"model {model!r} is stateful; glk-fit fits stateless models only")
    if not has_gain(model):
        raise ValueError(f"model {model!r} has no GLK gain: its mean does not depend on its "
                         "variances, fit it by the joint NLL (objective 'nll')")
    names = fitted_params(model)
    x0 = _start_values(model, names, components, start)
    level = x0[names.index("sigma_cv2")]  # [G] s0
    start_params = {n: _expand(x0[i], components) for i, n in enumerate(names)}

    def predictor(params: Mapping[str, Any]) -> Predictor:
        return make(model, **fixed, **{k: np.asarray(v) for k, v in params.items()})

    seen: dict[tuple[float, ...], float] = {}

    def ade_of(logits: np.ndarray) -> float:
        key = tuple(float(v) for v in _gains(np.asarray(logits)))
        if key not in seen:
            params = _params_at(level, np.asarray(key), components)
            value = _ade(stacked_prediction(predictor(params), stacked, protocol), stacked.truth)
            seen[key] = value if math.isfinite(value) else 1e300
        return seen[key]

    logits, gain_ok = _search_gain(ade_of, level.size, max_evals)
    gains = _gains(logits)
    aligned = stacked_prediction(predictor(_params_at(level, gains, components)), stacked,
                                 protocol)
    c, _, scale_ok = ml_scale(aligned, stacked.truth)
    params = _params_at(level, gains, components, c)
    k, q = glk_gain_noise(np.broadcast_to(params["sigma_cv2"], (4,)),
                          np.broadcast_to(params["sigma_ls2"], (4,)))
    return ModelFit(
        model=model, components=components, params=params, start=start_params,
        nll_start=stacked_nll(predictor(start_params), stacked, protocol),
        nll=stacked_nll(predictor(params), stacked, protocol),  # the model's own score
        evaluations=len(seen) + 1, converged=gain_ok and scale_ok,
        gain=k.tolist(), noise=q.tolist(), objective="ade-scale",
        ade=_ade(aligned, stacked.truth), scale=c,
    )
