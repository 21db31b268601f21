"""The predictor interface, the `Prediction` it returns, and the registry of named models."""

from __future__ import annotations

import abc
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from glk_env.scene import Scene

__all__ = [
    "Prediction",
    "Predictor",
    "available",
    "make",
    "register",
    "time_grid",
]


def time_grid(horizon_s: float, dt: float) -> np.ndarray:
    """`[T]` s, the prediction instants dt, 2 dt, ..., horizon_s after the scene.

    Raises ValueError unless 0 < dt <= horizon_s and horizon_s is (close to) a multiple of dt.
    """
    # math.isfinite: np.isfinite on a Python float costs a ufunc call (~1 us), every predict
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be > 0, got {dt!r}")
    if not (math.isfinite(horizon_s) and horizon_s >= dt):
        raise ValueError(f"horizon_s must be >= dt ({dt}), got {horizon_s!r}")
    steps = horizon_s / dt
    t_count = round(steps)
    if abs(steps - t_count) > 1e-6 * max(1.0, steps):
        raise ValueError(f"horizon_s={horizon_s} is not a multiple of dt={dt}")
    return dt * np.arange(1, t_count + 1, dtype=np.float64)


@dataclass(frozen=True)
class Prediction:
    """Predicted futures of N agents, M modes each, at T instants.

    Attributes:
        ids: `[N]` int64 agent ids, in the scene's order.
        times: `[T]` s after the scene's time (dt, ..., horizon).
        mean: `[N, M, T, 4]` (x, y, vx, vy) in m and m/s.
        cov: `[N, M, T, 4, 4]` covariance of the state, symmetric positive semi-definite.
        prob: `[N, M]` mode probabilities, summing to 1 over valid modes of each agent.
        valid: `[N, M]` bool; padded modes are False (their mean/cov are finite zeros).
        lane: `[N, M]` int, the index (in the scene's LaneMap) of the first lane the mode
            follows, -1 where the mode is a constant-velocity fallback (no lane nearby, or the
            heading differs from the lane by more than the threshold).
        model: the registry name of the model that made it.
    """

    ids: np.ndarray
    times: np.ndarray
    mean: np.ndarray
    cov: np.ndarray
    prob: np.ndarray
    valid: np.ndarray
    lane: np.ndarray
    model: str = ""

    def validate(self) -> None:
        n, m, t = self.mean.shape[:3]
        checks = {
            "ids": (self.ids.shape, (n,)),
            "times": (self.times.shape, (t,)),
            "mean": (self.mean.shape, (n, m, t, 4)),
            "cov": (self.cov.shape, (n, m, t, 4, 4)),
            "prob": (self.prob.shape, (n, m)),
            "valid": (self.valid.shape, (n, m)),
            "lane": (self.lane.shape, (n, m)),
        }
        for name, (got, want) in checks.items():
            if got != want:
                raise ValueError(f"Prediction.{name} has shape {got}, expected {want}")

    @property
    def num_agents(self) -> int:
        return int(self.mean.shape[0])

    @property
    def num_modes(self) -> int:
        return int(self.mean.shape[1])

    @property
    def xy(self) -> np.ndarray:
        """`[N, M, T, 2]` predicted positions, m."""
        return self.mean[..., :2]

    @property
    def position_cov(self) -> np.ndarray:
        """`[N, M, T, 2, 2]` position covariance, m^2."""
        return self.cov[..., :2, :2]

    def best_mode(self) -> np.ndarray:
        """`[N]` index of the most probable valid mode."""
        return np.argmax(np.where(self.valid, self.prob, -1.0), axis=1)

    def most_likely(self) -> Prediction:
        """A unimodal prediction holding each agent's most probable mode."""
        k = self.best_mode()[:, None]
        take = np.take_along_axis
        return Prediction(
            ids=self.ids,
            times=self.times,
            mean=take(self.mean, k[:, :, None, None], axis=1),
            cov=take(self.cov, k[:, :, None, None, None], axis=1),
            prob=np.ones((self.num_agents, 1)),
            valid=take(self.valid, k, axis=1),
            lane=take(self.lane, k, axis=1),
            model=self.model,
        )


class Predictor(abc.ABC):
    """A trajectory predictor, batched over all agents of a scene.

    Stateless models only implement `predict`. Stateful ones (the IDM particle filter) also
    override `observe`, which callers feed with every observed scene in time order.
    """

    name: str = ""

    def reset(self) -> None:
        """Forget all state (a new episode or recording)."""
        return None  # stateless by default

    def observe(self, scene: Scene) -> None:
        """Take in one observed scene (time-ordered). Stateless models ignore it."""
        return None  # stateless by default

    @abc.abstractmethod
    def predict(self, scene: Scene, horizon_s: float, dt: float) -> Prediction:
        """Predict every agent of `scene` at `time_grid(horizon_s, dt)`."""


_REGISTRY: dict[str, Callable[..., Predictor]] = {}


def register(name: str) -> Callable[[Callable[..., Predictor]], Callable[..., Predictor]]:
    """Decorator registering a predictor factory under `name`; duplicate names are refused."""

    def deco(factory: Callable[..., Predictor]) -> Callable[..., Predictor]:
        if name in _REGISTRY:
            raise ValueError(f"predictor {name!r} is already registered")
        _REGISTRY[name] = factory
        return factory

    return deco


def make(name: str, **params: Any) -> Predictor:
    """Instantiate a registered predictor, e.g. `make("glk-cv", sigma_cv=1.0)`.

    Raises ValueError listing the available names when `name` is unknown, and TypeError naming
    the parameter when a keyword is not accepted by that model.
    """
    from glk_env import predictors as _pkg  # noqa: F401  (fills the registry)

    try:
        factory = _REGISTRY[name]
    except KeyError:
        raise ValueError(
            f"unknown predictor {name!r}; available: {', '.join(available())}"
        ) from None
    try:
        predictor = factory(**params)
    except TypeError as exc:
        raise TypeError(f"predictor {name!r}: {exc}") from exc
    predictor.name = name
    return predictor


def available() -> list[str]:
    """The registered predictor names, sorted."""
    from glk_env import predictors as _pkg  # noqa: F401

    return sorted(_REGISTRY)
