"""Maximum-likelihood variances: choose sigma_cv^2 and sigma_ls^2 by the bench's NLL (`glk-fit`).

The objective is exactly the number `glk-bench` reports as "nll" for a model on a recording: the
Gaussian-mixture NLL of the true positions at the score points, averaged over the points and
then over the predictions (`evaluate_recording`, same protocol, same scored set). The scored
instants (scenes, agents, truths) are built once and stacked into one scene
(`stack_instants`), so each evaluation is one prediction call (equal to predicting every
instant, `bench_nll`, for models that predict each agent on its own).
Stateless models only: a stateful one (the IDM particle filter) needs every frame replayed.

Parameters, per model, among `FIT_PARAMS` those the model takes (cv: sigma_cv2; ls-cv, glk-cv and
the -mm variants: both; ls-cv's sigma_cv2 is its CV fallback's variance). The GLK models' own
fallback variance `sigma_fallback2` is fitted apart on the fallback rows by default
(`fit_recording(fallback="separate")`, `glk_env.bench.fit_fallback`); with "shared" the fallback
takes the blend's sigma_cv2 and every row fits the two variances, as here.
They are optimised as logarithms (variances stay > 0, and a factor is a step of the same size
anywhere) with Nelder-Mead (`scipy.optimize.minimize`, derivative-free: the objective is a
rollout over a lane map, with kinks where the association changes), from a start that defaults
to the package defaults, for at most `max_evals` evaluations.

The GLK gain is not a free parameter. Theorem 1 fixes both the gain and the step noise by the two
variances, per component:

    K = s_cv^2 / (s_cv^2 + s_ls^2),      Sigma = s_cv^2 s_ls^2 / (s_cv^2 + s_ls^2),

and the map is a bijection of (s_cv^2, s_ls^2) in (0, inf)^2 onto (K, Sigma) in (0, 1) x (0, inf)
with inverse s_cv^2 = Sigma / (1 - K), s_ls^2 = Sigma / K. Fitting the two variances is
therefore fitting the gain (which alone sets the mean: how fast the prediction turns onto the
lane) and the noise level (which, with K, sets the spread) together; a third "gain" parameter
would be a model outside Theorem 1. `ModelFit` reports K and Sigma beside the variances.

Objectives (`OBJECTIVES`, `fit_recording(objective=...)`, `glk-fit --objective`): "nll" (the
default, all of the above) or "ade-scale": scaling both variances by c keeps K, hence the mean,
and scales every covariance by c, so the gain can be chosen for the mean (the bench ADE) and the
common scale for the spread (the bench NLL): `glk_env.bench.fit_gain_scale`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy.optimize import minimize

from glk_env.bench.protocol import (
    Protocol,
    _eligible,
    _issue_frames,
    aligned_prediction,
    is_stateful,
    score_sample_index,
)
from glk_env.data.recording import Recording
from glk_env.metrics.displacement import masked_mean
from glk_env.metrics.probabilistic import mixture_nll
from glk_env.predictors.base import Predictor, make
from glk_env.scene import AgentHistory, Scene

__all__ = [
    "COMPONENTS",
    "DEFAULT_FALLBACK",
    "DEFAULT_OBJECTIVE",
    "FALLBACKS",
    "FIT_PARAMS",
    "OBJECTIVES",
    "FitInstant",
    "ModelFit",
    "StackedInstants",
    "bench_nll",
    "fit_instants",
    "fit_model",
    "fit_recording",
    "fitted_params",
    "glk_gain_noise",
    "stack_instants",
    "stacked_nll",
]

FIT_PARAMS: tuple[str, ...] = ("sigma_cv2", "sigma_ls2")
"""The per-step variances the fit chooses (m^2 and (m/s)^2, one scalar each)."""


@dataclass(frozen=True)
class FitInstant:
    """One issue instant of the bench: its scene, the scored agents and their truth.

    Attributes:
        scene: `Scene` at the issue instant (with the protocol's history).
        ids: `[n]` agent ids scored there.
        truth: `[n, T, 2]` m, their positions at the score points.
    """

    scene: Scene
    ids: np.ndarray
    truth: np.ndarray


@dataclass(frozen=True)
class ModelFit:
    """The result of fitting one model.

    Attributes:
        model: registry name.
        components: "scalar" (one variance per model, the paper's brevity) or "pos-vel"
            (one for the positions, one for the velocities: `[p, p, v, v]`).
        params: fitted parameter -> value (a float, or the `[4]` per-component list).
        start: the start values (same form).
        nll_start: the bench NLL at the start, nats.
        nll: the bench NLL at `params`, nats.
        evaluations: objective evaluations used.
        converged: the optimiser's own convergence flag (False when it ran out of
            evaluations; the result is still the best point seen).
        gain: `[4]` per-step GLK gain K (Theorem 1) per component, for the GLK blends (None
            for the others: lane snapping has K = I whatever its variances).
        noise: `[4]` per-step GLK noise Sigma per component, likewise.
        objective: "nll" (every parameter by the bench NLL) or "ade-scale" (the gain by the
            bench ADE, then a common scale of both variances by the NLL:
            `glk_env.bench.fit_gain_scale`; for a model without a gain it is the NLL fit).
        ade: the bench ADE, m, of the fitted gain ("ade-scale" with a gain; else None).
        scale: the maximum-likelihood common scale c of the variances (likewise).
        fallback: with the fallback variance fitted apart (`fit_fallback.fit_separate`): where
            it was fitted (`fitted_on`: "fallback rows" or "all rows (cv)"), the fallback
            `rows` of `of`, their NLL, `converged`, and the `lane_rows` the lane parameters
            were fitted on; None when the fallback shares sigma_cv2.
    """

    model: str
    components: str
    params: dict[str, float | list[float]]
    start: dict[str, float | list[float]]
    nll_start: float
    nll: float
    evaluations: int
    converged: bool
    gain: list[float] | None = None
    noise: list[float] | None = None
    objective: str = "nll"
    ade: float | None = None
    scale: float | None = None
    fallback: dict[str, Any] | None = None

    def to_json(self) -> dict[str, Any]:
        """The provenance record `glk-fit` writes under "fit" for this model."""
        out: dict[str, Any] = {
            "components": self.components, "start": self.start, "nll_start": self.nll_start,
            "nll": self.nll, "evaluations": self.evaluations, "converged": self.converged,
            "objective": self.objective,
        }
        if self.gain is not None:
            out.update(gain=self.gain, noise=self.noise)
        if self.ade is not None:
            out.update(ade=self.ade, scale=self.scale)
        if self.fallback is not None:
            out["fallback"] = self.fallback
        return out


def glk_gain_noise(
    sigma_cv2: float | np.ndarray, sigma_ls2: float | np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Theorem 1 per component: K = cv / (cv + ls), Sigma = cv ls / (cv + ls) (same shapes)."""
    cv, ls = np.asarray(sigma_cv2, dtype=np.float64), np.asarray(sigma_ls2, dtype=np.float64)
    total = cv + ls
    return cv / total, cv * ls / total


def fit_instants(recording: Recording, protocol: Protocol) -> list[FitInstant]:
    """The bench's scored instants of `recording` under `protocol` (issue frames, eligibility
    and truth exactly as `evaluate_recording` takes them)."""
    protocol.validate()
    out: list[FitInstant] = []
    for frame in _issue_frames(recording, protocol):
        scene = recording.scene_at(float(frame) / recording.fps, history_s=protocol.history_s,
                                   history_dt=protocol.history_dt)
        idx, truth = _eligible(recording, scene.ids, int(frame), protocol)
        if idx.size:
            out.append(FitInstant(scene, scene.ids[idx], truth))
    return out


def bench_nll(predictor: Predictor, instants: Sequence[FitInstant], protocol: Protocol) -> float:
    """The bench's "nll" of a stateless `predictor` on `instants`, nats (NaN: no prediction)."""
    if is_stateful(predictor):
        raise ValueError(f"{predictor.name or type(predictor).__name__} is stateful (it "
                         "observes every frame); bench_nll scores stateless models only")
    sample = score_sample_index(protocol)
    parts = []
    for inst in instants:
        pred = predictor.predict(inst.scene, protocol.horizon_s, protocol.predict_dt)
        xy, cov, prob, mode_valid = aligned_prediction(pred, inst.ids, sample)
        parts.append(mixture_nll(xy, cov, inst.truth, prob, None, mode_valid))
    return masked_mean(np.concatenate(parts) if parts else np.zeros(0))[0]


@dataclass(frozen=True)
class StackedInstants:
    """Every scored agent of every instant as one scene (row r = agent `ids[r]` at its instant).

    For a stateless model whose prediction of an agent depends on that agent (and the map)
    only, predicting this scene once equals predicting each instant (tested), at the cost of
    one rollout instead of one per instant.

    Attributes:
        scene: `Scene` of R rows with ids 0..R-1 (the shared lane map; stacked history).
        truth: `[R, T, 2]` m.
    """

    scene: Scene
    truth: np.ndarray


def stack_instants(instants: Sequence[FitInstant]) -> StackedInstants:
    """The scored agents of `instants` stacked into one scene (see `StackedInstants`)."""
    if not instants:
        raise ValueError("no instants to stack")
    rows = []
    for inst in instants:
        sc = inst.scene
        take = np.searchsorted(sc.ids, inst.ids) if np.all(np.diff(sc.ids) > 0) else \
            np.array([int(np.flatnonzero(sc.ids == i)[0]) for i in inst.ids])
        rows.append((sc, take))
    hist = [sc.history for sc, _ in rows]
    history = None
    if all(h is not None for h in hist):
        steps = {h.num_steps for h in hist if h is not None}
        dts = {h.dt for h in hist if h is not None}
        if len(steps) != 1 or len(dts) != 1:
            raise ValueError("instants with different history lengths cannot be stacked")
        history = AgentHistory(
            **{f: np.concatenate([getattr(h, f)[k] for h, (_, k) in zip(hist, rows,
                                                                        strict=True)])
               for f in ("position", "velocity", "heading", "valid")},
            dt=next(iter(dts)),
        )
    cat = {f: np.concatenate([getattr(sc, f)[k] for sc, k in rows])
           for f in ("position", "velocity", "heading", "size", "valid")}
    scene = Scene(ids=np.arange(cat["valid"].shape[0], dtype=np.int64), **cat,
                  time=float(instants[0].scene.time), lanes=instants[0].scene.lanes,
                  history=history)
    scene.validate()
    return StackedInstants(scene, np.concatenate([inst.truth for inst in instants]))


def stacked_nll(predictor: Predictor, stacked: StackedInstants, protocol: Protocol) -> float:
    """`bench_nll` computed on the stacked scene: one prediction call for all instants."""
    if is_stateful(predictor):
        raise ValueError(f"{predictor.name or type(predictor).__name__} is stateful; "
                         "stacked_nll scores stateless models only")
    pred = predictor.predict(stacked.scene, protocol.horizon_s, protocol.predict_dt)
    xy, cov, prob, mode_valid = aligned_prediction(pred, stacked.scene.ids,
                                                   score_sample_index(protocol))
    return masked_mean(mixture_nll(xy, cov, stacked.truth, prob, None, mode_valid))[0]


def fitted_params(model: str) -> tuple[str, ...]:
    """The names in `FIT_PARAMS` that the registered `model` accepts."""
    names = []
    for name in FIT_PARAMS:
        try:
            make(model, **{name: 1.0})
        except TypeError:
            continue
        names.append(name)
    if not names:
        raise ValueError(f"model {model!r} takes none of {list(FIT_PARAMS)}: nothing to fit")
    return tuple(names)


COMPONENTS = ("scalar", "pos-vel")
OBJECTIVES: dict[str, str] = {
    "nll": "glk-bench nll (nats): every variance by maximum likelihood",
    "ade-scale": "glk-bench ade (m) for the GLK gain, then glk-bench nll (nats) for a common "
                 "scale of both variances (fit_gain_scale); nll alone for models without a gain",
}
"""`glk-fit --objective` choices -> the description recorded in the parameter file."""
FALLBACKS: dict[str, str] = {
    "separate": "the GLK models' CV fallback variance sigma_fallback2 by maximum likelihood on "
                "the fallback rows, the lane parameters on the lane rows (fit_fallback)",
    "shared": "the CV fallback takes the blend's sigma_cv2, every row fits the lane parameters",
}
"""`glk-fit --fallback` choices -> the description recorded in the parameter file."""
DEFAULT_FALLBACK = "separate"
DEFAULT_OBJECTIVE = "nll"
"""The joint maximum likelihood of the issue: kept as the default because the split fit's
held-out figures are not better on both recordings (docs/models.md, "Calibration")."""
_LOG_BOUND = 30.0  # |log variance| cap: e^30 is far past any useful variance, and finite


def _expand(values: np.ndarray, components: str) -> float | list[float]:
    """One fitted parameter's free values -> the model's keyword value."""
    if components == "scalar":
        return float(values[0])
    return [float(values[0])] * 2 + [float(values[1])] * 2  # [px, py, vx, vy]


def _defaults(model: str, names: Sequence[str], components: str) -> np.ndarray:
    """`[len(names), G]` the model's default variances in the free form (G = 1 or 2)."""
    p = make(model)
    rows = []
    for n in names:
        v = np.broadcast_to(np.asarray(getattr(p, n), dtype=np.float64), (4,))
        rows.append([v.mean()] if components == "scalar" else [v[:2].mean(), v[2:].mean()])
    return np.asarray(rows)


def _start_values(
    model: str, names: Sequence[str], components: str, start: Mapping[str, Any] | None
) -> np.ndarray:
    x0 = _defaults(model, names, components)
    for k, v in (start or {}).items():
        if k not in names:
            raise ValueError(f"start: {model!r} fits {list(names)}, not {k!r}")
        arr = np.asarray(v, dtype=np.float64).ravel()
        if arr.size not in (1, x0.shape[1]) or not np.all(np.isfinite(arr) & (arr > 0)):
            raise ValueError(f"start: {k} must be a number > 0 (or {x0.shape[1]} of them for "
                             f"components={components!r}), got {v!r}")
        x0[list(names).index(k)] = arr
    return x0


def fit_model(
    model: str,
    stacked: StackedInstants,
    protocol: Protocol,
    *,
    start: Mapping[str, Any] | None = None,
    components: str = "scalar",
    max_evals: int = 60,
    fixed: Mapping[str, Any] | None = None,
    names: Sequence[str] | None = None,
) -> ModelFit:
    """Maximum-likelihood `FIT_PARAMS` of `model` on the stacked instants (module docstring).

    Args:
        model: a registered, stateless model name.
        stacked: `stack_instants(fit_instants(recording, protocol))`.
        protocol: the protocol the instants were built with.
        start: start values (default: the model's defaults); a name outside the fitted set
            is a ValueError.
        components: "scalar" (one variance per parameter) or "pos-vel" (positions and
            velocities apart).
        max_evals: the optimiser's budget of objective evaluations (>= 1).
        fixed: further keyword arguments of the model, held fixed.
        names: the variances to fit (default `fitted_params(model)`; `fit_fallback` fits
            `sigma_fallback2` alone).
    """
    if isinstance(max_evals, bool) or not isinstance(max_evals, int) or max_evals < 1:
        raise ValueError(f"max_evals must be an integer >= 1, got {max_evals!r}")
    if components not in COMPONENTS:
        raise ValueError(f"components must be one of {COMPONENTS}, got {components!r}")
    names = fitted_params(model) if names is None else tuple(names)
    fixed = dict(fixed or {})
    if is_stateful(make(model, **fixed)):
        raise ValueError(f"model {model!r} is stateful; glk-fit fits stateless models only")
    x0 = _start_values(model, names, components, start)
    shape = x0.shape
    seen: dict[tuple[float, ...], float] = {}

    def params_of(log_x: np.ndarray) -> dict[str, float | list[float]]:
        x = np.exp(np.clip(log_x, -_LOG_BOUND, _LOG_BOUND)).reshape(shape)
        return {n: _expand(x[i], components) for i, n in enumerate(names)}

    def objective(log_x: np.ndarray) -> float:
        key = tuple(float(v) for v in np.clip(log_x, -_LOG_BOUND, _LOG_BOUND))
        if key not in seen:
            kw = {k: np.asarray(v) for k, v in params_of(log_x).items()}
            nll = stacked_nll(make(model, **fixed, **kw), stacked, protocol)
            seen[key] = nll if math.isfinite(nll) else 1e300
        return seen[key]

    log0 = np.log(x0).ravel()
    nll0 = objective(log0)
    res = minimize(objective, log0, method="Nelder-Mead",
                   options={"maxfev": max_evals, "xatol": 1e-3, "fatol": 1e-5,
                            "initial_simplex": _simplex(log0)})
    best = min(seen, key=seen.__getitem__)  # the best point seen (ties: the first)
    params = params_of(np.asarray(best))
    gain = noise = None
    if set(names) == set(FIT_PARAMS) and getattr(make(model), "blend", None) == "glk":
        k, q = glk_gain_noise(np.broadcast_to(params["sigma_cv2"], (4,)),
                              np.broadcast_to(params["sigma_ls2"], (4,)))
        gain, noise = k.tolist(), q.tolist()
    return ModelFit(model=model, components=components, params=params,
                    start={n: _expand(x0[i], components) for i, n in enumerate(names)},
                    nll_start=nll0, nll=seen[best],
                    evaluations=len(seen), converged=bool(res.success), gain=gain, noise=noise)


def _simplex(log0: np.ndarray) -> np.ndarray:
    """Start simplex: a factor e (one unit of log) along each axis, so the first steps probe
    the scale of the variances rather than scipy's 5 % default."""
    return np.vstack([log0, log0 + np.eye(log0.size)])


def fit_recording(
    recording: Recording,
    models: Sequence[str],
    protocol: Protocol | None = None,
    *,
    start: Mapping[str, Any] | None = None,
    components: str = "scalar",
    max_evals: int = 60,
    objective: str = DEFAULT_OBJECTIVE,
    fallback: str = DEFAULT_FALLBACK,
) -> dict[str, ModelFit]:
    """Fit each of `models` on `recording` (instants built and stacked once); `start` applies
    to every model for the names it fits; `objective` one of `OBJECTIVES`; `fallback` one of
    `FALLBACKS` ("separate": the GLK models get `sigma_fallback2`, `fit_fallback`)."""
    # imported here: fit_gain_scale and fit_fallback build on this module's pieces
    from glk_env.bench.fit_fallback import fit_separate, takes_fallback
    from glk_env.bench.fit_gain_scale import fit_gain_scale, has_gain

    if objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {list(OBJECTIVES)}, got {objective!r}")
    if fallback not in FALLBACKS:
        raise ValueError(f"fallback must be one of {list(FALLBACKS)}, got {fallback!r}")
    protocol = protocol or Protocol()
    instants = fit_instants(recording, protocol)
    if not instants:
        raise ValueError(f"{recording.name}: no prediction has a complete future under the "
                         "protocol; nothing to fit")
    stacked = stack_instants(instants)
    out = {}
    for model in models:
        names = fitted_params(model)
        own = {k: v for k, v in (start or {}).items() if k in names}
        if fallback == "separate" and takes_fallback(model):
            out[model] = fit_separate(model, stacked, protocol, objective=objective, start=own,
                                      components=components, max_evals=max_evals)
        elif objective == "ade-scale" and has_gain(model):
            out[model] = fit_gain_scale(model, stacked, protocol, start=own,
                                        components=components, max_evals=max_evals)
        else:
            fit = fit_model(model, stacked, protocol, start=own, components=components,
                            max_evals=max_evals)
            out[model] = replace(fit, objective=objective)  # no gain: the NLL fit is the split
    return out
