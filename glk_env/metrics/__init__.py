"""Metrics on arrays with masks: ADE/FDE (min, weighted, miss rate), Gaussian NLL, sorted plots.

Plots live in `glk_env.metrics.plots` (imported on demand, it pulls in matplotlib). The online
scorer, which feeds these functions the predictions and truths of a running episode, is
`glk_env.metrics.online.OnlineScorer` (not imported here: it pulls in the predictors).
"""

from glk_env.metrics.displacement import (
    DEFAULT_MISS_THRESHOLD_M,
    ade,
    ade_from_errors,
    best_mode,
    displacement_errors,
    fde,
    fde_from_errors,
    is_miss,
    masked_mean,
    masked_min,
    min_ade,
    min_fde,
    miss_indicator,
    miss_rate,
    weighted_ade,
    weighted_fde,
)
from glk_env.metrics.probabilistic import (
    COV_FLOOR_M2,
    gaussian_nll,
    mean_over_instants,
    mixture_nll,
    mixture_nll_per_step,
)

__all__ = [
    "COV_FLOOR_M2",
    "DEFAULT_MISS_THRESHOLD_M",
    "ade",
    "ade_from_errors",
    "best_mode",
    "displacement_errors",
    "fde",
    "fde_from_errors",
    "gaussian_nll",
    "is_miss",
    "masked_mean",
    "masked_min",
    "mean_over_instants",
    "min_ade",
    "min_fde",
    "miss_indicator",
    "miss_rate",
    "mixture_nll",
    "mixture_nll_per_step",
    "weighted_ade",
    "weighted_fde",
]
