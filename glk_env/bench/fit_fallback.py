"""The CV fallback's variance fitted apart from the blend (`glk-fit --fallback separate`, default).

Where lane keeping is invalid (no usable lane, heading beyond the threshold) a GLK model predicts
with the constant-velocity model, `Sigma_t = A Sigma_{t-1} A^T + diag(sigma_fallback2)`
(`LaneFollowingPredictor`). Which agents those are is fixed by the association, which holds no
variance, and an agent is either on a lane (every mode a blend row) or on the fallback (one CV
mode). The bench NLL is a mean over predictions, so with a separate `sigma_fallback2` it splits

    NLL = (R_lane NLL_lane(sigma_cv2, sigma_ls2) + R_fb NLL_fb(sigma_fallback2)) / R

and each part is minimised on its own rows (the ADE likewise: the fallback's mean holds no
variance): the lane parameters by the chosen objective (`fit_model` for "nll",
`fit_gain_scale` for "ade-scale") on the lane rows, the fallback variance by maximum
likelihood on the fallback rows (`fit_fallback_variance`).

**Fallback, scalar: closed form up to the covariance floor.** From Sigma_0 = 0 the CV recursion
with `q I` gives Sigma_t(q) = q Sigma_t(1), so the maximum-likelihood q is q0 times the
maximum-likelihood scale of the prediction at q0 (`ml_scale`: c* = mean(r2) / 2 without the
bench's 0.01 m^2 floor, a 1-D search with it). **pos-vel** (`[q_p, q_p, q_v, q_v]`) is not a
scale: Nelder-Mead over log q_p, log q_v (`fit_model`'s optimiser), from the scalar optimum.

**Too few fallback rows** (fewer than `MIN_FALLBACK_ROWS`; the synthetic recording has none, its
cars all follow lanes): the same fit on every row with the `cv` model (the fallback is that
model), recorded as `fallback.fitted_on = "all rows (cv)"`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import replace
from typing import Any

import numpy as np

from glk_env.bench.fit import (
    ModelFit,
    StackedInstants,
    _expand,
    _start_values,
    fit_model,
    fitted_params,
    glk_gain_noise,
    stacked_nll,
)
from glk_env.bench.fit_gain_scale import _ade, fit_gain_scale, ml_scale, stacked_prediction
from glk_env.bench.protocol import Protocol
from glk_env.predictors.base import make

__all__ = [
    "FALLBACK_PARAM",
    "MIN_FALLBACK_ROWS",
    "fallback_rows",
    "fit_fallback_variance",
    "fit_separate",
    "select_rows",
    "takes_fallback",
]

FALLBACK_PARAM = "sigma_fallback2"
MIN_FALLBACK_ROWS = 10
"""Fallback predictions below which their variance is fitted on every row with `cv` instead."""


def takes_fallback(model: str) -> bool:
    """True when the registered `model` has a separate fallback variance (the GLK blends)."""
    try:
        make(model, **{FALLBACK_PARAM: 1.0})
    except TypeError:
        return False
    return True


def select_rows(stacked: StackedInstants, rows: np.ndarray) -> StackedInstants:
    """The stacked instants' rows `rows` (`[R]` bool) as stacked instants of their own."""
    return StackedInstants(stacked.scene.select(rows), stacked.truth[rows])


def fallback_rows(
    model: str, stacked: StackedInstants, protocol: Protocol,
    fixed: Mapping[str, Any] | None = None,
) -> np.ndarray:
    """`[R]` bool: the stacked rows `model` predicts by its CV fallback (no usable lane), from
    its lane plan (association, heading threshold, routes), which no variance enters."""
    predictor = make(model, **dict(fixed or {}))
    scene = stacked.scene
    plan = predictor.plan(scene, protocol.horizon_s)  # type: ignore[attr-defined]
    on_lane = np.zeros(scene.num_agents, bool)
    on_lane[plan.agent] = True
    return scene.valid & ~on_lane


def fit_fallback_variance(
    model: str,
    stacked: StackedInstants,
    protocol: Protocol,
    *,
    param: str = FALLBACK_PARAM,
    start: float | None = None,
    components: str = "scalar",
    max_evals: int = 60,
    fixed: Mapping[str, Any] | None = None,
) -> tuple[float | list[float], float, int, bool]:
    """`(value, nll, evaluations, converged)`: the maximum-likelihood `param` of `model` on
    every row of `stacked` (module docstring), where `model` predicts those rows by CV with
    `param` as its per-step variance (the fallback rows of a GLK model, or `cv` and sigma_cv2).
    `start` (> 0) is the reference level q0 (default: the model's default of `param`)."""
    fixed = dict(fixed or {})
    if start is None:
        start = float(np.mean(getattr(make(model, **fixed), param)))
    if not (math.isfinite(start) and start > 0):
        raise ValueError(f"start: the fallback variance must be a number > 0, got {start!r}")
    aligned = stacked_prediction(make(model, **fixed, **{param: start}), stacked, protocol)
    c, nll, ok = ml_scale(aligned, stacked.truth)  # Sigma_t(q) = (q / q0) Sigma_t(q0)
    q = c * start
    if components == "scalar":
        return q, nll, 1, ok
    fit = fit_model(model, stacked, protocol, start={param: q}, components=components,
                    max_evals=max_evals, fixed=fixed, names=(param,))
    return fit.params[param], fit.nll, fit.evaluations + 1, fit.converged


def _fallback_fit(
    model: str, stacked: StackedInstants, protocol: Protocol, rows: np.ndarray,
    components: str, max_evals: int,
) -> tuple[float | list[float], dict[str, Any], int, bool]:
    """The fallback variance on its own rows, or on every row with `cv` (too few of them)."""
    n = int(rows.sum())
    if n >= MIN_FALLBACK_ROWS:
        value, nll, evals, ok = fit_fallback_variance(
            model, select_rows(stacked, rows), protocol, components=components,
            max_evals=max_evals)
        where = "fallback rows"
    else:
        value, nll, evals, ok = fit_fallback_variance(
            "cv", stacked, protocol, param="sigma_cv2", components=components,
            max_evals=max_evals)
        where = "all rows (cv)"
    record = {"fitted_on": where, "rows": n, "of": int(rows.size), "nll": nll,
              "converged": ok}
    return value, record, evals, ok


def fit_separate(
    model: str,
    stacked: StackedInstants,
    protocol: Protocol,
    *,
    objective: str = "nll",
    start: Mapping[str, Any] | None = None,
    components: str = "scalar",
    max_evals: int = 60,
) -> ModelFit:
    """Fit a GLK model with a separate fallback variance (module docstring): the lane
    parameters (`FIT_PARAMS`) by `objective` on the lane rows, `sigma_fallback2` by maximum
    likelihood on the fallback rows. `nll_start` (the start values, fallback shared as before
    the option), `nll` and, for "ade-scale", `ade` are the bench's on every row."""
    if not takes_fallback(model):
        raise ValueError(f"model {model!r} has no {FALLBACK_PARAM}: fit it with the fallback "
                         "shared")
    fb = fallback_rows(model, stacked, protocol)
    lane = stacked.scene.valid & ~fb
    names = fitted_params(model)
    if lane.any():
        lane_stack = select_rows(stacked, lane)
        fitter = fit_gain_scale if objective == "ade-scale" else fit_model
        part = fitter(model, lane_stack, protocol, start=start, components=components,
                      max_evals=max_evals)
    else:  # no lane row: the lane parameters change nothing on this recording, keep the start
        x0 = _start_values(model, names, components, start)
        begin = {n: _expand(x0[i], components) for i, n in enumerate(names)}
        k, q = glk_gain_noise(np.broadcast_to(begin["sigma_cv2"], (4,)),
                              np.broadcast_to(begin["sigma_ls2"], (4,)))
        part = ModelFit(model=model, components=components, params=dict(begin), start=begin,
                        nll_start=math.nan, nll=math.nan, evaluations=0, converged=True,
                        gain=k.tolist(), noise=q.tolist())
    value, record, evals, ok = _fallback_fit(model, stacked, protocol, fb, components,
                                             max_evals)
    params = {n: part.params[n] for n in names} | {FALLBACK_PARAM: value}
    final = make(model, **{k: np.asarray(v) for k, v in params.items()})
    start_model = make(model, **{k: np.asarray(v) for k, v in part.start.items()})
    record["lane_rows"] = int(lane.sum())
    out = replace(part, params=params, nll=stacked_nll(final, stacked, protocol),
                  nll_start=stacked_nll(start_model, stacked, protocol),
                  evaluations=part.evaluations + evals, converged=part.converged and ok,
                  fallback=record, objective=objective)
    if out.ade is not None:
        out = replace(out, ade=_ade(stacked_prediction(final, stacked, protocol),
                                    stacked.truth))
    return out
