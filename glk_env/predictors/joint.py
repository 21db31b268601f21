"""Several models on one scene: `predict_together`, the one place where models share work.

    scene --MapIndex (the caller's)--> LanePlan per distinct PlanParams --> each model's
          rollout on its plan --> one Prediction per model

The lane-following models (`glk_env.predictors.glk.LaneFollowingPredictor` and its IDM
subclasses) whose `plan_params` are equal get the same `LanePlan`, computed once with the
caller's `MapIndex`; every other model predicts on its own. The predictions equal each
model's own `predict(scene, horizon_s, dt)`: a plan is a pure function of (parameters,
scene, map), so sharing it changes no number.

Callers that predict one scene with several models (the wrapper's scorer, the bench) call
this explicitly and keep one `MapIndex` per lane map across scenes.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

from glk_env.geometry.map_index import MapIndex
from glk_env.predictors.base import Prediction, Predictor
from glk_env.predictors.glk import LaneFollowingPredictor
from glk_env.predictors.lane_plan import LanePlan, PlanParams
from glk_env.scene import Scene

__all__ = ["predict_together", "predict_together_timed"]


def predict_together_timed(
    models: Sequence[Predictor],
    scene: Scene,
    horizon_s: float,
    dt: float,
    *,
    index: MapIndex | None = None,
) -> tuple[list[Prediction], list[float]]:
    """`predict_together`, and the wall time (s) charged to each model: its own rollout
    plus an equal share of the plan it shares with the others of the same `PlanParams`.

    `index`: the `MapIndex` of `scene.lanes` (built once for this call when None; a
    ValueError when it indexes another map).
    """
    if scene.lanes is not None:
        index = MapIndex.of(scene.lanes, index)
    plans: dict[PlanParams, LanePlan] = {}
    plan_seconds: dict[PlanParams, float] = {}
    sharers: dict[PlanParams, int] = {}
    keys: list[PlanParams | None] = []
    for model in models:
        key = model.plan_params if isinstance(model, LaneFollowingPredictor) else None
        keys.append(key)
        if key is not None:
            sharers[key] = sharers.get(key, 0) + 1
    predictions: list[Prediction] = []
    seconds: list[float] = []
    for model, key in zip(models, keys, strict=True):
        if key is None or not isinstance(model, LaneFollowingPredictor):
            tic = time.perf_counter()
            predictions.append(model.predict(scene, horizon_s, dt))
            seconds.append(time.perf_counter() - tic)
            continue
        if key not in plans:
            tic = time.perf_counter()
            plans[key] = model.plan(scene, horizon_s, index)
            plan_seconds[key] = time.perf_counter() - tic
        tic = time.perf_counter()
        predictions.append(model.predict(scene, horizon_s, dt, plan=plans[key]))
        seconds.append(time.perf_counter() - tic + plan_seconds[key] / sharers[key])
    return predictions, seconds


def predict_together(
    models: Sequence[Predictor],
    scene: Scene,
    horizon_s: float,
    dt: float,
    *,
    index: MapIndex | None = None,
) -> list[Prediction]:
    """Each model's prediction of `scene` over `horizon_s` at `dt` (s), in model order,
    every distinct `LanePlan` computed once (see the module docstring).

    Args:
        models: the predictors (any mix; the same object may appear twice).
        scene: the scene they all predict.
        horizon_s, dt: s, as `Predictor.predict`.
        index: the caller's `MapIndex` of `scene.lanes` (built for this call when None).
    """
    return predict_together_timed(models, scene, horizon_s, dt, index=index)[0]
