"""Displacement metrics (paper, Section "Metrics"): ADE, FDE, min-over-modes, weighted, miss rate.

Shapes used throughout:
    pred: `[N, M, T, 2]` m, predicted positions of N predictions, M modes, T instants.
    truth: `[N, T, 2]` m, the ground truth at the same instants.
    valid: `[N, T]` bool, False where the ground truth is missing (default: all True).
    mode_valid: `[N, M]` bool, False for padded modes (default: all True).

Definitions (the paper's words):
    displacement e_{n,m,t} = || pred_{n,m,t} - truth_{n,t} ||_2
    ADE_{n,m} = mean over valid t of e_{n,m,t}        ("averages the displacement over the horizon")
    FDE_{n,m} = e_{n,m,t_last}, t_last = last valid t  ("takes the last one")
    minADE_n = min over valid modes of ADE_{n,m}       ("the prediction closest to the ground
    minFDE_n = min over valid modes of FDE_{n,m}         truth is used for the evaluation")

Degenerate legal input never raises: a prediction with no valid instant, or no valid mode, gets
NaN (the quantity is undefined there) and is left out by `masked_mean`, which returns
`(nan, 0)` when nothing is left. Nothing else is ever NaN. Masked-out entries may hold
anything (NaN padding); a non-finite truth at a valid instant, or a non-finite prediction of a
valid mode at a valid instant, is bad input: a ValueError names the first one.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "DEFAULT_MISS_THRESHOLD_M",
    "ade",
    "ade_from_errors",
    "best_mode",
    "displacement_errors",
    "fde",
    "fde_from_errors",
    "is_miss",
    "masked_mean",
    "masked_min",
    "min_ade",
    "min_fde",
    "miss_indicator",
    "miss_rate",
    "weighted_ade",
    "weighted_fde",
]

DEFAULT_MISS_THRESHOLD_M = 2.0  # m, the usual miss threshold on the best mode's FDE


def _check(
    pred: np.ndarray,
    truth: np.ndarray,
    valid: np.ndarray | None,
    mode_valid: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    pred = np.asarray(pred, dtype=np.float64)
    truth = np.asarray(truth, dtype=np.float64)
    if pred.ndim != 4 or pred.shape[-1] != 2:
        raise ValueError(f"pred must have shape [N, M, T, 2], got {pred.shape}")
    n, m, t, _ = pred.shape
    if truth.shape != (n, t, 2):
        raise ValueError(f"truth must have shape [N, T, 2] = {(n, t, 2)}, got {truth.shape}")
    if valid is None:
        valid = np.ones((n, t), dtype=bool)
    valid = np.asarray(valid, dtype=bool)
    if valid.shape != (n, t):
        raise ValueError(f"valid must have shape [N, T] = {(n, t)}, got {valid.shape}")
    if mode_valid is None:
        mode_valid = np.ones((n, m), dtype=bool)
    mode_valid = np.asarray(mode_valid, dtype=bool)
    if mode_valid.shape != (n, m):
        raise ValueError(f"mode_valid must have shape [N, M] = {(n, m)}, got {mode_valid.shape}")
    _require_finite(pred, truth, valid, mode_valid)
    return pred, truth, valid, mode_valid


def _require_finite(
    pred: np.ndarray, truth: np.ndarray, valid: np.ndarray, mode_valid: np.ndarray
) -> None:
    """ValueError naming the first non-finite truth at a valid instant, or prediction of a
    valid mode at a valid instant (a predictor's NaN must not pass for a missing mode)."""
    bad_truth = valid & ~np.isfinite(truth).all(axis=-1)
    if bad_truth.any():
        i, t = np.argwhere(bad_truth)[0]
        raise ValueError(f"truth[{i}, {t}] = {truth[i, t].tolist()} is not finite at an "
                         "instant marked valid")
    used = mode_valid[:, :, None] & valid[:, None, :]
    bad = used & ~np.isfinite(pred).all(axis=-1)
    if bad.any():
        i, k, t = np.argwhere(bad)[0]
        raise ValueError(f"pred[{i}, {k}, {t}] = {pred[i, k, t].tolist()} is not finite in a "
                         "valid mode at a valid instant")


def displacement_errors(
    pred: np.ndarray,
    truth: np.ndarray,
    valid: np.ndarray | None = None,
    mode_valid: np.ndarray | None = None,
) -> np.ndarray:
    """`[N, M, T]` m, e_{n,m,t} = ||pred - truth||; 0 where `valid` is False.

    Args:
        pred: `[N, M, T, 2]` m.
        truth: `[N, T, 2]` m.
        valid: `[N, T]` bool, default all True.
        mode_valid: `[N, M]` bool, default all True; the predictions of invalid modes may
            hold anything (their errors are then NaN), those of valid ones must be finite.
    """
    pred, truth, valid, _ = _check(pred, truth, valid, mode_valid)
    return _errors(pred, truth, valid)


def _errors(pred: np.ndarray, truth: np.ndarray, valid: np.ndarray) -> np.ndarray:
    # Zero the masked truth first so that garbage there (NaN fill) cannot leak into the result.
    diff = pred - np.where(valid[..., None], truth, 0.0)[:, None]
    err = np.hypot(diff[..., 0], diff[..., 1])
    return np.where(valid[:, None, :], err, 0.0)


def ade(pred: np.ndarray, truth: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """`[N, M]` m, ADE_{n,m} = sum_t valid e_{n,m,t} / sum_t valid; NaN where no t is valid.

    Args: see the module docstring (`pred [N, M, T, 2]`, `truth [N, T, 2]`, `valid [N, T]`).
    """
    pred, truth, valid, _ = _check(pred, truth, valid)
    return _ade(pred, truth, valid)


def _ade(pred: np.ndarray, truth: np.ndarray, valid: np.ndarray) -> np.ndarray:
    return ade_from_errors(_errors(pred, truth, valid), valid)


def ade_from_errors(err: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """`[N, M]` m, ADE_{n,m} = sum_t valid e_{n,m,t} / sum_t valid from the displacement
    errors `err [N, M, T]` (0 where not valid, as `displacement_errors` gives them) and
    `valid [N, T]`; NaN where no t is valid."""
    count = valid.sum(axis=1)  # [N]
    # summed along contiguous rows: a row's sum does not depend on the other rows
    total = np.ascontiguousarray(err).sum(axis=2)  # [N, M]
    with np.errstate(invalid="ignore", divide="ignore"):
        out = total / count[:, None]
    return np.where(count[:, None] > 0, out, np.nan)


def fde(pred: np.ndarray, truth: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """`[N, M]` m, the error at the last valid instant of each prediction; NaN where none is.

    Args: see the module docstring (`pred [N, M, T, 2]`, `truth [N, T, 2]`, `valid [N, T]`).
    """
    pred, truth, valid, _ = _check(pred, truth, valid)
    return _fde(pred, truth, valid)


def _fde(pred: np.ndarray, truth: np.ndarray, valid: np.ndarray) -> np.ndarray:
    return fde_from_errors(_errors(pred, truth, valid), valid)


def fde_from_errors(err: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """`[N, M]` m, FDE_{n,m} = e_{n,m,t_last} at the last valid instant t_last of each
    prediction, from `err [N, M, T]` and `valid [N, T]`; NaN where no instant is valid."""
    t = valid.shape[1]
    if t == 0:
        return np.full(err.shape[:2], np.nan)
    # index of the last True per row: T-1 - argmax of the reversed row
    last = t - 1 - np.argmax(valid[:, ::-1], axis=1)
    any_valid = np.any(valid, axis=1)  # `valid.any(axis=1)` is typed as maybe a scalar
    out = np.take_along_axis(err, last[:, None, None], axis=2)[..., 0]
    return np.where(any_valid[:, None], out, np.nan)


def masked_min(values: np.ndarray, mode_valid: np.ndarray) -> np.ndarray:
    """`[N]` min over modes of `[N, M]` values (e.g. `ade_from_errors`: minADE), skipping
    invalid modes (`mode_valid [N, M]` False) and NaN; NaN if none is left."""
    usable = mode_valid & np.isfinite(values)
    filled = np.where(usable, values, np.inf)
    out = filled.min(axis=1, initial=np.inf)
    return np.where(usable.any(axis=1), out, np.nan)


def best_mode(per_mode_error: np.ndarray, mode_valid: np.ndarray | None = None) -> np.ndarray:
    """`[N]` int, argmin over valid modes of a `[N, M]` error (-1 where no mode is usable)."""
    values = np.asarray(per_mode_error, dtype=np.float64)
    if values.ndim != 2:
        raise ValueError(f"per_mode_error must have shape [N, M], got {values.shape}")
    if mode_valid is None:
        mode_valid = np.ones(values.shape, dtype=bool)
    usable = np.asarray(mode_valid, dtype=bool) & np.isfinite(values)
    if values.shape[1] == 0:
        return np.full(values.shape[0], -1, dtype=np.int64)
    idx = np.argmin(np.where(usable, values, np.inf), axis=1)
    return np.where(usable.any(axis=1), idx, -1).astype(np.int64)


def min_ade(
    pred: np.ndarray,
    truth: np.ndarray,
    valid: np.ndarray | None = None,
    mode_valid: np.ndarray | None = None,
) -> np.ndarray:
    """`[N]` m, minADE_n = min over valid modes of ADE_{n,m}; NaN where undefined."""
    pred, truth, valid, mode_valid = _check(pred, truth, valid, mode_valid)
    return masked_min(_ade(pred, truth, valid), mode_valid)


def min_fde(
    pred: np.ndarray,
    truth: np.ndarray,
    valid: np.ndarray | None = None,
    mode_valid: np.ndarray | None = None,
) -> np.ndarray:
    """`[N]` m, minFDE_n = min over valid modes of FDE_{n,m}; NaN where undefined."""
    pred, truth, valid, mode_valid = _check(pred, truth, valid, mode_valid)
    return masked_min(_fde(pred, truth, valid), mode_valid)


def _weighted(values: np.ndarray, prob: np.ndarray, mode_valid: np.ndarray) -> np.ndarray:
    prob = np.asarray(prob, dtype=np.float64)
    if prob.shape != values.shape:
        raise ValueError(f"prob must have shape [N, M] = {values.shape}, got {prob.shape}")
    usable = mode_valid & np.isfinite(values) & np.isfinite(prob) & (prob > 0)
    w = np.where(usable, prob, 0.0)
    total = w.sum(axis=1)
    num = np.where(usable, values, 0.0) * w
    with np.errstate(invalid="ignore", divide="ignore"):
        out = num.sum(axis=1) / total
    return np.where(total > 0, out, np.nan)


def weighted_ade(
    pred: np.ndarray,
    truth: np.ndarray,
    prob: np.ndarray,
    valid: np.ndarray | None = None,
    mode_valid: np.ndarray | None = None,
) -> np.ndarray:
    """`[N]` m, sum_m p_m ADE_{n,m} / sum_m p_m over valid modes with p_m > 0; NaN if none.

    Args:
        prob: `[N, M]` mode probabilities (renormalised over the usable modes).
    """
    pred, truth, valid, mode_valid = _check(pred, truth, valid, mode_valid)
    return _weighted(_ade(pred, truth, valid), prob, mode_valid)


def weighted_fde(
    pred: np.ndarray,
    truth: np.ndarray,
    prob: np.ndarray,
    valid: np.ndarray | None = None,
    mode_valid: np.ndarray | None = None,
) -> np.ndarray:
    """`[N]` m, sum_m p_m FDE_{n,m} / sum_m p_m over valid modes with p_m > 0; NaN if none."""
    pred, truth, valid, mode_valid = _check(pred, truth, valid, mode_valid)
    return _weighted(_fde(pred, truth, valid), prob, mode_valid)


def is_miss(
    pred: np.ndarray,
    truth: np.ndarray,
    valid: np.ndarray | None = None,
    mode_valid: np.ndarray | None = None,
    threshold_m: float = DEFAULT_MISS_THRESHOLD_M,
) -> np.ndarray:
    """`[N]` float: 1.0 where minFDE_n > threshold_m, 0.0 where not, NaN where undefined."""
    if not (np.isfinite(threshold_m) and threshold_m >= 0):
        raise ValueError(f"threshold_m must be a finite number >= 0, got {threshold_m!r}")
    return miss_indicator(min_fde(pred, truth, valid, mode_valid), threshold_m)


def miss_indicator(min_fde_m: np.ndarray, threshold_m: float = DEFAULT_MISS_THRESHOLD_M
                   ) -> np.ndarray:
    """`[N]` float from minFDE `[N]` m: 1.0 where minFDE > threshold_m (a miss), 0.0 where
    not, NaN where minFDE is undefined (NaN)."""
    mfde = np.asarray(min_fde_m, dtype=np.float64)
    return np.where(np.isfinite(mfde), (mfde > threshold_m).astype(np.float64), np.nan)


def miss_rate(
    pred: np.ndarray,
    truth: np.ndarray,
    valid: np.ndarray | None = None,
    mode_valid: np.ndarray | None = None,
    threshold_m: float = DEFAULT_MISS_THRESHOLD_M,
) -> float:
    """Fraction of predictions whose best mode misses the final truth by more than threshold_m.

    NaN when no prediction has a defined minFDE (e.g. N = 0).
    """
    return masked_mean(is_miss(pred, truth, valid, mode_valid, threshold_m))[0]


def masked_mean(values: np.ndarray, mask: np.ndarray | None = None) -> tuple[float, int]:
    """(mean, count) over the finite entries of `values` where `mask` is True.

    Returns `(nan, 0)` when no entry qualifies (the mean of nothing is undefined).
    """
    values = np.asarray(values, dtype=np.float64)
    keep = np.isfinite(values)
    if mask is not None:
        keep &= np.broadcast_to(np.asarray(mask, dtype=bool), values.shape)
    count = int(keep.sum())
    if count == 0:
        return float("nan"), 0
    return float(values[keep].mean()), count
