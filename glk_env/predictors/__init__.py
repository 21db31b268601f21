"""Predictors from "Gaussian Lane Keeping: A Robust Prediction Baseline", batched with numpy.

`make(name, **params)` builds one by its registry name; `available()` lists the names.
Importing the model modules below fills the registry.
"""

import glk_env.predictors.interactive  # noqa: F401  (registers ls-idm, glk-idm and their -mm)
from glk_env.predictors import curvature, cv, glk, lane_snap, learned, multimodal  # noqa: F401
from glk_env.predictors.base import Prediction, Predictor, available, make, register, time_grid
from glk_env.predictors.blend import glk_jacobian, glk_rollout, glk_step, lane_snap_step
from glk_env.predictors.joint import predict_together, predict_together_timed
from glk_env.predictors.route_cues import RouteCues

__all__ = [
    "Prediction",
    "Predictor",
    "RouteCues",
    "available",
    "glk_jacobian",
    "glk_rollout",
    "glk_step",
    "lane_snap_step",
    "make",
    "predict_together",
    "predict_together_timed",
    "register",
    "time_grid",
]
