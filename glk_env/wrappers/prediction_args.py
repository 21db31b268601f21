"""`PredictionWrapper`'s argument checks: model names, horizons against the source's layout,
the scorer's construction, and the check that a reset did not reconfigure the env.

Every check raises a ValueError naming the argument (and the value) at construction.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from glk_env.predictors import Predictor, available, make
from glk_env.wrappers.scoring import OnlineScorer
from glk_env.wrappers.source import ObservationLayout

__all__ = [
    "Horizons",
    "check_models",
    "check_observation_shape",
    "check_ranges",
    "check_settings_unchanged",
    "make_models",
    "scorer_of",
    "slot_count",
]


def check_models(predictor: str, score: tuple[str, ...], names: list[str]) -> None:
    """The feature model and the scored models are registry names, scored ones unique."""
    if predictor not in names:
        raise ValueError(f"predictor: unknown model {predictor!r}; available: {names}")
    bad = [s for s in score if s not in names]
    if bad:
        raise ValueError(f"score: unknown model(s) {bad}; available: {names}")
    if len(set(score)) != len(score):
        raise ValueError(f"score: duplicated names in {list(score)}")


def make_models(predictor: str, score: tuple[str, ...],
                predictor_params: Mapping[str, Mapping[str, Any]] | None
                ) -> dict[str, Predictor]:
    """One shared instance per model name, feature model first (stateful models observe
    each scene once); `predictor_params` name -> `make` keyword arguments."""
    params = dict(predictor_params or {})
    names = available()
    unknown = sorted(set(params) - set(names))  # params of known, unused models are kept
    if unknown:                                  # for configs shared by several variants
        raise ValueError(f"predictor_params: unknown model(s) {unknown}; available: {names}")
    return {name: make(name, **dict(params.get(name, {}))) for name in
            dict.fromkeys((predictor, *score))}


def _on_grid(h: float, dt: float) -> float:
    """`h` rounded up to the model grid `dt, 2 dt, ...`, s."""
    return dt * math.ceil(h / dt - 1e-9)


@dataclass(frozen=True)
class Horizons:
    """The checked horizons: feature horizons `features [H]` s, the models' prediction horizons
    on the `dt` grid (`feature_grid`, `score_grid`, s), `score_every` steps."""

    features: np.ndarray
    feature_grid: float
    score_grid: float
    score_every: int
    dt: float

    @classmethod
    def check(cls, horizons_s: Sequence[float], dt: float, score_horizon_s: float | None,
              score_every: int, scoring: bool, layout: ObservationLayout) -> Horizons:
        """Checked against the layout's `duration_s` (the truth must be observable) and
        `step_s` (a scored prediction must meet its truth at a later step)."""
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be > 0, got {dt!r}")
        hz = np.asarray(tuple(horizons_s), dtype=np.float64)
        if hz.ndim != 1 or hz.size == 0 or not np.all(np.isfinite(hz)) or np.any(hz <= 0):
            raise ValueError(f"horizons_s must be non-empty and > 0, got {list(horizons_s)}")
        if np.any(np.diff(hz) <= 0):
            raise ValueError(f"horizons_s must be sorted and unique, got {hz.tolist()}")
        score_h = float(hz[-1]) if score_horizon_s is None else score_horizon_s
        if not (np.isfinite(score_h) and score_h > 0):
            raise ValueError(f"score_horizon_s must be > 0, got {score_horizon_s!r}")
        dt, score_grid = float(dt), _on_grid(float(score_h), float(dt))
        duration = layout.duration_s
        if duration is not None and hz[-1] > duration + 1e-9:
            raise ValueError(f"horizons_s={hz.tolist()} reach beyond the episode duration "
                             f"{duration:g} s: the truth could never be observed")
        if duration is not None and score_grid > duration + 1e-9:
            raise ValueError(f"score_horizon_s={score_h} (on the dt={dt} s grid: "
                             f"{score_grid:g} s) is beyond the episode duration {duration:g} s")
        step = layout.step_s
        if scoring and step is not None and score_grid < step - 1e-9:
            raise ValueError(
                f"score_horizon_s={score_h} is shorter than one env step ({step:g} s at "
                f"policy_frequency={1.0 / step:g} Hz): no scored prediction could meet its truth"
            )
        if int(score_every) != score_every or score_every < 1:
            raise ValueError(f"score_every must be an integer >= 1, got {score_every!r}")
        return cls(hz, _on_grid(float(hz[-1]), dt), score_grid, int(score_every), dt)


def scorer_of(models: Mapping[str, Predictor], hz: Horizons, layout: ObservationLayout,
              score_horizons_s: Sequence[float] | None, miss_threshold_m: float,
              score_points: str) -> OnlineScorer | None:
    """The `OnlineScorer` of the scored models (None without any); warns when a reporting
    horizon falls between two env steps (it is scored at the step before it)."""
    if not models:
        return None
    if score_horizons_s is None:
        rep = hz.features[hz.features <= hz.score_grid + 1e-9]
    else:
        rep = np.asarray(tuple(score_horizons_s), dtype=np.float64)
    step = layout.step_s
    if step is not None:
        between = [float(h) for h in rep if abs(h / step - round(h / step)) > 1e-6]
        if between:
            warnings.warn(
                f"score horizons {between} s fall between env steps ({step:g} s at "
                f"policy_frequency={1.0 / step:g} Hz): each is scored at the step before it",
                stacklevel=3,
            )
    return OnlineScorer(
        dict(models), horizon_s=hz.score_grid, dt=hz.dt,
        horizons_s=tuple(rep.tolist()) if rep.size else None, every=hz.score_every,
        miss_threshold_m=miss_threshold_m, observe=False, points=score_points,
    )


def check_ranges(features_range: Mapping[str, Sequence[float]] | None
                 ) -> dict[str, list[float]] | None:
    """The user's x/y ranges, m, as `{"x": [lo, hi], ...}` with hi > lo."""
    if features_range is None:
        return None
    out = {k: [float(v[0]), float(v[1])] for k, v in features_range.items()}
    for key, (lo, hi) in out.items():
        if key not in ("x", "y") or not hi > lo:
            raise ValueError(f"features_range[{key!r}] must be x/y with hi > lo")
    return out


def _differs(a: Any, b: Any) -> bool:
    if isinstance(a, spaces.Space) or isinstance(b, spaces.Space):
        return not (type(a) is type(b) and a == b)
    return bool(a != b)


def check_settings_unchanged(built: ObservationLayout, built_space: spaces.Space,
                             now: ObservationLayout, env: Any) -> None:
    """ValueError when the env's observation space or the layout's options differ from the
    ones the wrapper was built for (the env was reconfigured)."""
    old = {"observation_space": built_space, **built.options}
    new = {"observation_space": env.observation_space, **now.options}
    changed = [key for key in old if _differs(new.get(key), old[key])]
    if changed:
        detail = ", ".join(f"{k}: {old[k]!r} -> {new.get(k)!r}"
                           for k in changed if k != "observation_space")
        raise ValueError(
            f"PredictionWrapper: the env was reconfigured after the wrapper was built "
            f"({', '.join(changed)}{'; ' + detail if detail else ''}); the wrapper's "
            "observation space and checks were made for the old settings - wrap the "
            "reconfigured env in a new PredictionWrapper"
        )


def slot_count(vehicles: int | None, layout: ObservationLayout) -> int:
    """K slots: `vehicles`, default the observation's rows (5 without)."""
    if vehicles is None:
        vehicles = layout.rows if layout.rows is not None else 5
    if int(vehicles) != vehicles or vehicles < 1:
        raise ValueError(f"vehicles must be an integer >= 1, got {vehicles!r}")
    return int(vehicles)


def check_observation_shape(observation: Any, space: spaces.Space,
                            layout: ObservationLayout) -> None:
    """ValueError when a Box observation breaks its own space's shape."""
    want = getattr(space, "shape", None)
    if isinstance(space, spaces.Box) and np.shape(observation) != want:
        hint = ""
        if layout.options.get("vehicles_count") == 1:
            hint = (" (some older highway-env releases list every vehicle when "
                    "vehicles_count=1; use >= 2 or a newer highway-env)")
        raise ValueError(
            f"PredictionWrapper: the env returned an observation of shape "
            f"{np.shape(observation)} for its observation space of shape {want}{hint}"
        )
