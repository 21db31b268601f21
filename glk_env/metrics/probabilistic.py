"""Probabilistic metrics: Gaussian and Gaussian-mixture negative log-likelihood of the truth.

GLK predicts a Gaussian per instant (Theorem 1: mean mu_t and covariance Sigma_t); its quality as
a distribution is the NLL of the true position under the predicted 2x2 position covariance:

    NLL(x | mu, S) = 1/2 (x - mu)^T S^-1 (x - mu) + 1/2 log det S + log(2 pi)      (2-D, nats)

For M modes with weights w_m (mode probabilities renormalised over usable modes), per instant

    NLL_t = -log sum_m w_m N(x_t | mu_{m,t}, S_{m,t})      (log-sum-exp over modes)

and a prediction's NLL is the mean of NLL_t over its valid instants (marginal per instant, as
the predictors give no cross-time covariance).

Singular covariances: every covariance is regularised as S' = S + floor I with
`COV_FLOOR_M2 = 1e-2 m^2` (a 0.1 m std, about the positional accuracy of drone tracks; after
clipping negative eigenvalues of a slightly indefinite input to 0), so a deterministic
prediction (Sigma = 0) gives a large but finite NLL. The online scorer
(`glk_env.metrics.online`) calls these functions too, so bench and online NLL agree. In the
mixture functions NaN appears only where the quantity is undefined (a prediction with no valid
instant or no usable mode); as in `glk_env.metrics.displacement`, a non-finite truth at a valid
instant, or a non-finite mean or covariance of a valid mode there, is a ValueError naming it.
`gaussian_nll` itself is elementwise and gives NaN where its inputs are not finite.
"""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp

from glk_env.metrics.displacement import _require_finite
from glk_env.metrics.kernels import mixture_nll_rows

__all__ = [
    "COV_FLOOR_M2",
    "gaussian_nll",
    "mean_over_instants",
    "mixture_nll",
    "mixture_nll_per_step",
    "mixture_weights",
    "regularised_mahalanobis",
]

COV_FLOOR_M2 = 1e-2  # m^2, added to every covariance's diagonal (bench and online scorer)
_LOG_2PI = float(np.log(2.0 * np.pi))
_BACKENDS = ("numba", "numpy")


def gaussian_nll(
    mean: np.ndarray,
    cov: np.ndarray,
    truth: np.ndarray,
    floor_m2: float = COV_FLOOR_M2,
) -> np.ndarray:
    """`[...]` nats, NLL of `truth [..., 2]` under N(mean `[..., 2]`, cov `[..., 2, 2]` + floor I).

    `mean`, `cov` and `truth` broadcast together over the leading axes. The covariance is
    symmetrised, negative eigenvalues are clipped to 0 and `floor_m2` (m^2, > 0) is added.
    NaN where mean, cov or truth is not finite.
    """
    r2, logdet, finite = regularised_mahalanobis(mean, cov, truth, floor_m2)
    # 1/2 d^T S^-1 d + 1/2 log det S + log 2pi
    nll = 0.5 * r2 + 0.5 * logdet + _LOG_2PI
    return np.where(finite, nll, np.nan)


def regularised_mahalanobis(
    mean: np.ndarray,
    cov: np.ndarray,
    truth: np.ndarray,
    floor_m2: float = COV_FLOOR_M2,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`(r2, logdet, finite)`, each `[...]`: r2 = d^T S'^-1 d (m^2 / m^2), log det S' and the
    mask of finite inputs, for d = truth - mean and S' = sym(cov) clipped at 0, + floor_m2 I.

    Shapes as `gaussian_nll`; where `finite` is False, r2 and logdet hold placeholders.
    """
    if not (np.isfinite(floor_m2) and floor_m2 > 0):
        raise ValueError(f"floor_m2 must be a finite number > 0, got {floor_m2!r}")
    mean = np.asarray(mean, dtype=np.float64)
    truth = np.asarray(truth, dtype=np.float64)
    cov = np.asarray(cov, dtype=np.float64)
    if mean.shape[-1:] != (2,) or truth.shape[-1:] != (2,) or cov.shape[-2:] != (2, 2):
        raise ValueError(
            f"need mean [..., 2], cov [..., 2, 2], truth [..., 2]; "
            f"got {mean.shape}, {cov.shape}, {truth.shape}"
        )
    diff = truth - mean  # [..., 2]
    lead = np.broadcast_shapes(diff.shape[:-1], cov.shape[:-2])
    diff = np.broadcast_to(diff, (*lead, 2))
    cov = np.broadcast_to(cov, (*lead, 2, 2))
    finite = np.isfinite(diff).all(axis=-1) & np.isfinite(cov).all(axis=(-2, -1))
    a = np.where(finite, cov[..., 0, 0], 1.0)
    d = np.where(finite, cov[..., 1, 1], 1.0)
    b = np.where(finite, 0.5 * (cov[..., 0, 1] + cov[..., 1, 0]), 0.0)
    dx = np.where(finite, diff[..., 0], 0.0)
    dy = np.where(finite, diff[..., 1], 0.0)
    # closed-form eigen-decomposition of the symmetric 2x2 [[a, b], [b, d]]
    half_tr = 0.5 * (a + d)
    rad = np.hypot(0.5 * (a - d), b)
    lam1 = np.maximum(half_tr + rad, 0.0) + floor_m2
    lam2 = np.maximum(half_tr - rad, 0.0) + floor_m2
    # eigenvector of lam1: angle phi with tan(2 phi) = 2b / (a - d)
    phi = 0.5 * np.arctan2(2.0 * b, a - d)
    u = np.cos(phi) * dx + np.sin(phi) * dy  # component along the lam1 eigenvector
    v = -np.sin(phi) * dx + np.cos(phi) * dy
    r2 = u * u / lam1 + v * v / lam2
    return r2, np.log(lam1) + np.log(lam2), finite


def _check(
    pred: np.ndarray,
    cov: np.ndarray,
    truth: np.ndarray,
    prob: np.ndarray | None,
    valid: np.ndarray | None,
    mode_valid: np.ndarray | None,
) -> tuple[np.ndarray, ...]:
    pred = np.asarray(pred, dtype=np.float64)
    if pred.ndim != 4 or pred.shape[-1] != 2:
        raise ValueError(f"pred must have shape [N, M, T, 2], got {pred.shape}")
    n, m, t, _ = pred.shape
    cov = np.asarray(cov, dtype=np.float64)
    if cov.shape != (n, m, t, 2, 2):
        raise ValueError(f"cov must have shape [N, M, T, 2, 2] = {(n, m, t, 2, 2)}, "
                         f"got {cov.shape}")
    truth = np.asarray(truth, dtype=np.float64)
    if truth.shape != (n, t, 2):
        raise ValueError(f"truth must have shape [N, T, 2] = {(n, t, 2)}, got {truth.shape}")
    prob = np.ones((n, m)) if prob is None else np.asarray(prob, dtype=np.float64)
    valid = np.ones((n, t), bool) if valid is None else np.asarray(valid, dtype=bool)
    mode_valid = np.ones((n, m), bool) if mode_valid is None else np.asarray(mode_valid, bool)
    for name, arr, shape in (("prob", prob, (n, m)), ("valid", valid, (n, t)),
                             ("mode_valid", mode_valid, (n, m))):
        if arr.shape != shape:
            raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    _require_finite(pred, truth, valid, mode_valid)
    used = mode_valid[:, :, None] & valid[:, None, :]
    bad = used & ~np.isfinite(cov).all(axis=(-2, -1))
    if bad.any():
        i, k, s = np.argwhere(bad)[0]
        raise ValueError(f"cov[{i}, {k}, {s}] = {cov[i, k, s].tolist()} is not finite in a "
                         "valid mode at a valid instant")
    return pred, cov, truth, prob, valid, mode_valid


def mixture_weights(prob: np.ndarray, mode_valid: np.ndarray) -> np.ndarray:
    """`[N, M]` mixture weights w_m: `prob [N, M]` renormalised over the usable modes (valid,
    finite, >= 0); equal over the usable modes where their probabilities sum to 0; 0 elsewhere.
    """
    usable = mode_valid & np.isfinite(prob) & (prob >= 0)
    w = np.where(usable, prob, 0.0)
    total = w.sum(axis=1, keepdims=True)
    equal = usable / np.maximum(usable.sum(axis=1, keepdims=True), 1)
    return np.where(total > 0, w / np.where(total > 0, total, 1.0), equal)


def mixture_nll_per_step(
    pred: np.ndarray,
    cov: np.ndarray,
    truth: np.ndarray,
    prob: np.ndarray | None = None,
    valid: np.ndarray | None = None,
    mode_valid: np.ndarray | None = None,
    floor_m2: float = COV_FLOOR_M2,
    backend: str = "numba",
) -> np.ndarray:
    """`[N, T]` nats, NLL_t = -log sum_m w_m N(truth_t | pred_{m,t}, cov_{m,t}).

    Args:
        pred: `[N, M, T, 2]` m, mode means.
        cov: `[N, M, T, 2, 2]` m^2, mode position covariances.
        truth: `[N, T, 2]` m.
        prob: `[N, M]` mode probabilities (default equal); renormalised over the usable modes
            (valid, finite, > 0); when all usable modes have probability 0, weights are equal.
        valid: `[N, T]` bool; invalid instants give NaN.
        mode_valid: `[N, M]` bool; invalid modes are left out.
        floor_m2: covariance floor, m^2.
        backend: "numba" (default, the compiled `glk_env.metrics.kernels.mixture_nll_rows`)
            or "numpy" (the reference below; equal to 1e-12, `tests/test_metrics_kernels.py`).
    """
    if backend not in _BACKENDS:
        raise ValueError(f"backend must be one of {_BACKENDS}, got {backend!r}")
    pred, cov, truth, prob, valid, mode_valid = _check(pred, cov, truth, prob, valid, mode_valid)
    if not (np.isfinite(floor_m2) and floor_m2 > 0):
        raise ValueError(f"floor_m2 must be a finite number > 0, got {floor_m2!r}")
    w = mixture_weights(prob, mode_valid)  # [N, M]
    with np.errstate(divide="ignore"):
        logw = np.log(w)  # -inf for the modes left out
    if backend == "numba":
        out = np.empty(valid.shape)
        mixture_nll_rows(np.ascontiguousarray(pred), np.ascontiguousarray(cov),
                         np.ascontiguousarray(truth), np.ascontiguousarray(logw),
                         np.ascontiguousarray(valid), float(floor_m2), out)
        return out
    comp = gaussian_nll(pred, cov, truth[:, None], floor_m2)  # [N, M, T]
    # log sum_m w_m exp(-nll_m) = logsumexp_m(log w_m - nll_m)
    terms = np.where(
        (w > 0)[:, :, None] & np.isfinite(comp), logw[:, :, None] - comp, -np.inf
    )  # [N, M, T]
    lse = logsumexp(terms, axis=1)  # [N, T]; -inf where no mode has a term
    return np.where(valid & np.isfinite(lse), -lse, np.nan)


def mean_over_instants(nll_t: np.ndarray) -> np.ndarray:
    """`[N]` nats, a prediction's NLL: the mean of its per-instant NLL `nll_t [N, T]` over the
    finite (defined) instants; NaN where none is."""
    nll_t = np.ascontiguousarray(nll_t)  # a row's sum does not depend on the other rows
    ok = np.isfinite(nll_t)
    count = ok.sum(axis=1)
    total = np.where(ok, nll_t, 0.0).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = total / count
    return np.where(count > 0, mean, np.nan)


def mixture_nll(
    pred: np.ndarray,
    cov: np.ndarray,
    truth: np.ndarray,
    prob: np.ndarray | None = None,
    valid: np.ndarray | None = None,
    mode_valid: np.ndarray | None = None,
    floor_m2: float = COV_FLOOR_M2,
    backend: str = "numba",
) -> np.ndarray:
    """`[N]` nats, the mean of `mixture_nll_per_step` over each prediction's defined instants.

    For M = 1 this is the plain Gaussian NLL averaged over time. NaN where no instant is
    defined (no valid instant, or no usable mode). Arguments as `mixture_nll_per_step`.
    """
    return mean_over_instants(
        mixture_nll_per_step(pred, cov, truth, prob, valid, mode_valid, floor_m2, backend)
    )
