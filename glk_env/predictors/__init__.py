"""Predictors from "Gaussian Lane Keeping: A Robust Prediction Baseline", batched with numpy.

`make(name, **params)` builds one by its registry name; `available()` lists the names.
"""

from glk_env.predictors.base import Prediction, Predictor, available, make, register, time_grid

__all__ = ["Prediction", "Predictor", "available", "make", "register", "time_grid"]
