"""Metrics on arrays with masks: ADE/FDE (min, weighted, miss rate), Gaussian NLL, sorted plots.

Plots live in `glk_env.metrics.plots` (imported on demand, it pulls in matplotlib).
"""

from glk_env.metrics.displacement import (
    DEFAULT_MISS_THRESHOLD_M,
    ade,
    best_mode,
    displacement_errors,
    fde,
    is_miss,
    masked_mean,
    min_ade,
    min_fde,
    miss_rate,
    weighted_ade,
    weighted_fde,
)
from glk_env.metrics.probabilistic import (
    COV_FLOOR_M2,
    gaussian_nll,
    mixture_nll,
    mixture_nll_per_step,
)

__all__ = [
    "COV_FLOOR_M2",
    "DEFAULT_MISS_THRESHOLD_M",
    "ade",
    "best_mode",
    "displacement_errors",
    "fde",
    "gaussian_nll",
    "is_miss",
    "masked_mean",
    "min_ade",
    "min_fde",
    "miss_rate",
    "mixture_nll",
    "mixture_nll_per_step",
    "weighted_ade",
    "weighted_fde",
]
