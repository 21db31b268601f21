"""Calibration of predicted distributions: coverage of the p-ellipses and of the mixture's HDR.

A prediction is calibrated when a fraction p of the true positions falls inside its region of
probability p. Each truth is reduced to its *level* u in [0, 1]: the probability of the smallest
region of the predicted distribution that still contains it. The coverage at p is the fraction
of truths with u <= p; a calibrated model has coverage p (u is uniform), an over-confident one
less, an under-confident one more.

One Gaussian (a mode): the regions are the ellipses {x : r2(x) <= q}, with the squared
Mahalanobis distance r2 = (x - mu)^T S^-1 (x - mu). For a 2-D Gaussian r2 ~ chi-square(2),
whose CDF is closed-form, so

    u = F_chi2(2)(r2) = 1 - exp(-r2 / 2),        q_p = F^-1(p) = -2 log(1 - p)

(q_0.68 = 2.279, q_0.95 = 5.991). The covariance is regularised exactly as in the NLL
(`glk_env.metrics.probabilistic`: symmetrised, negative eigenvalues clipped, + `COV_FLOOR_M2` I),
so a deterministic prediction has a 0.1 m ellipse, not an empty one.

A Gaussian mixture f(x) = sum_m w_m N(x | mu_m, S_m) (the -mm models): the region of
probability p is its highest-density region HDR_p = {x : f(x) >= c_p}, the smallest region with
P(X in HDR_p) = p. The truth's level is

    u = P_{X ~ f}( f(X) >= f(truth) ),

so truth in HDR_p  <=>  u <= p. For one component the HDR is the ellipse and u is the chi-square
level above. For several, u has no closed form and is estimated by Monte Carlo, stratified over
the components with common random numbers (deterministic for a seed):

    u_hat = sum_m w_m (1/S) sum_s 1[ f(mu_m + L_m z_s) >= f(truth) ],   z_s ~ N(0, I_2)

with L_m the Cholesky factor of the regularised S_m and the same S standard-normal draws z_s
(`numpy.random.default_rng(seed)`) for every component and prediction. Its standard error is at
most sqrt(u (1 - u) / S) (0.007 at u = 0.95 with the default S = 1000). Rows with a single usable
mode take the exact chi-square level. Weights are the mode probabilities renormalised as in the
mixture NLL (`mixture_weights`).
"""

from __future__ import annotations

import numpy as np

from glk_env.metrics.displacement import masked_mean
from glk_env.metrics.probabilistic import (
    COV_FLOOR_M2,
    _check,
    mixture_weights,
    regularised_mahalanobis,
)

__all__ = [
    "DEFAULT_HDR_SAMPLES",
    "DEFAULT_HDR_SEED",
    "chi2_2_quantile",
    "coverage",
    "ellipse_level",
    "mixture_hdr_level",
]

DEFAULT_HDR_SAMPLES = 1000  # Monte Carlo draws per component for the mixture level
DEFAULT_HDR_SEED = 0
_LOG_2PI = float(np.log(2.0 * np.pi))
_CHUNK_ELEMENTS = 2_000_000  # bound on the [B, M, S, M] density evaluations held at once


def chi2_2_quantile(level: float | np.ndarray) -> np.ndarray:
    """q_p = -2 log(1 - p): the squared Mahalanobis radius of the 2-D p-ellipse, p in [0, 1)."""
    p = np.asarray(level, dtype=np.float64)
    if not np.all((p >= 0) & (p < 1)):
        raise ValueError(f"level must be in [0, 1), got {level!r}")
    return -2.0 * np.log1p(-p)


def ellipse_level(
    mean: np.ndarray,
    cov: np.ndarray,
    truth: np.ndarray,
    floor_m2: float = COV_FLOOR_M2,
) -> np.ndarray:
    """`[...]` u = 1 - exp(-r2 / 2), the level of the smallest ellipse of N(mean, cov + floor I)
    containing `truth`; the truth is inside the p-ellipse iff u <= p.

    Args:
        mean: `[..., 2]` m.
        cov: `[..., 2, 2]` m^2 (regularised as in `gaussian_nll`).
        truth: `[..., 2]` m; the three broadcast together.
        floor_m2: covariance floor, m^2.
    NaN where an input is not finite.
    """
    r2, _, finite = regularised_mahalanobis(mean, cov, truth, floor_m2)
    return np.where(finite, -np.expm1(-0.5 * r2), np.nan)


def _regularised(cov: np.ndarray, floor_m2: float) -> np.ndarray:
    """`[..., 2, 2]` sym(cov) with eigenvalues clipped at 0, + floor I (as the NLL uses)."""
    sym = 0.5 * (cov + np.swapaxes(cov, -1, -2))
    lam, vec = np.linalg.eigh(sym)
    lam = np.maximum(lam, 0.0) + floor_m2
    return (vec * lam[..., None, :]) @ np.swapaxes(vec, -1, -2)


def _log_mixture_density(
    x: np.ndarray, mu: np.ndarray, inv: np.ndarray, logdet: np.ndarray, logw: np.ndarray
) -> np.ndarray:
    """`[B, ...]` log f(x) of points `x [B, ..., 2]` under B mixtures of components
    `mu [B, M, 2]`, inverse covariances `inv [B, M, 2, 2]`, `logdet [B, M]`, `logw [B, M]`."""
    extra = x.ndim - 2  # axes between B and the coordinate
    shape = (x.shape[0],) + (1,) * extra + mu.shape[1:2]  # [B, 1.., M]
    dx = x[..., 0, None] - mu[..., 0].reshape(shape)  # [B, ..., M]
    dy = x[..., 1, None] - mu[..., 1].reshape(shape)
    # r2 = d^T S^-1 d for the symmetric 2x2 inverse
    r2 = (inv[..., 0, 0].reshape(shape) * dx * dx
          + 2.0 * inv[..., 0, 1].reshape(shape) * dx * dy
          + inv[..., 1, 1].reshape(shape) * dy * dy)
    # log sum_m w_m N_m(x), with log N_m = -r2/2 - log det S_m / 2 - log 2pi
    terms = logw.reshape(shape) - 0.5 * logdet.reshape(shape) - _LOG_2PI - 0.5 * r2
    top = terms.max(axis=-1, keepdims=True)  # finite: every mixture has a component w > 0
    return top[..., 0] + np.log(np.exp(terms - top).sum(axis=-1))


def _hdr_level_rows(
    mu: np.ndarray, cov: np.ndarray, w: np.ndarray, truth: np.ndarray, z: np.ndarray
) -> np.ndarray:
    """`[B]` Monte Carlo u of B mixtures: `mu [B, M, 2]`, regularised `cov [B, M, 2, 2]`,
    weights `w [B, M]` (0 for unused components), `truth [B, 2]`, draws `z [S, 2]`."""
    chol = np.linalg.cholesky(cov)  # [B, M, 2, 2]
    inv = np.linalg.inv(cov)
    inv = 0.5 * (inv + np.swapaxes(inv, -1, -2))
    logdet = 2.0 * np.log(np.diagonal(chol, axis1=-2, axis2=-1)).sum(axis=-1)  # [B, M]
    with np.errstate(divide="ignore"):
        logw = np.log(w)
    # x_{b,m,s} = mu_{b,m} + L_{b,m} z_s
    x = mu[:, :, None, :] + np.einsum("bmij,sj->bmsi", chol, z)  # [B, M, S, 2]
    log_f_x = _log_mixture_density(x, mu, inv, logdet, logw)  # [B, M, S]
    log_f_truth = _log_mixture_density(truth, mu, inv, logdet, logw)  # [B]
    above = (log_f_x >= log_f_truth[:, None, None]).mean(axis=2)  # [B, M]
    return (w * above).sum(axis=1)


def mixture_hdr_level(
    pred: np.ndarray,
    cov: np.ndarray,
    truth: np.ndarray,
    prob: np.ndarray | None = None,
    valid: np.ndarray | None = None,
    mode_valid: np.ndarray | None = None,
    floor_m2: float = COV_FLOOR_M2,
    samples: int = DEFAULT_HDR_SAMPLES,
    seed: int = DEFAULT_HDR_SEED,
) -> np.ndarray:
    """`[N, T]` u = P_{X~f}(f(X) >= f(truth_t)): the truth is in the mixture's HDR_p iff u <= p.

    Args:
        pred: `[N, M, T, 2]` m, mode means.
        cov: `[N, M, T, 2, 2]` m^2, mode position covariances (regularised with `floor_m2`).
        truth: `[N, T, 2]` m.
        prob: `[N, M]` mode probabilities (renormalised as in `mixture_nll_per_step`).
        valid: `[N, T]` bool; invalid instants give NaN.
        mode_valid: `[N, M]` bool; invalid modes are left out.
        floor_m2: covariance floor, m^2.
        samples: Monte Carlo draws S per component (for rows with two or more usable modes).
        seed: seed of the draws (the same draws serve every row, so the result is a pure
            function of the inputs).
    NaN where the instant is invalid or no mode is usable; exact (chi-square) where one is.
    """
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        raise ValueError(f"samples must be an integer >= 1, got {samples!r}")
    pred, cov, truth, prob, valid, mode_valid = _check(pred, cov, truth, prob, valid, mode_valid)
    n, m, t, _ = pred.shape
    w = mixture_weights(prob, mode_valid)  # [N, M]
    used = w > 0
    n_used = used.sum(axis=1)  # [N]
    out = np.full((n, t), np.nan)
    single = np.flatnonzero(n_used == 1)
    if single.size:
        k = np.argmax(used[single], axis=1)
        out[single] = ellipse_level(pred[single, k], cov[single, k], truth[single], floor_m2)
    multi = np.flatnonzero(n_used >= 2)
    if multi.size:
        z = np.random.default_rng(seed).standard_normal((samples, 2))
        # rows (agent, instant) of the multimodal agents, components moved next to them
        mu_r = pred[multi].transpose(0, 2, 1, 3).reshape(-1, m, 2)  # [R, M, 2]
        cov_r = cov[multi].transpose(0, 2, 1, 3, 4).reshape(-1, m, 2, 2)
        w_r = np.repeat(w[multi], t, axis=0)  # [R, M]
        row_ok = valid[multi].reshape(-1)  # [R]
        # unused components and invalid instants: any finite stand-in (weight 0 / NaN later)
        ok = (w_r > 0) & row_ok[:, None]
        mu_r = np.where(ok[..., None], mu_r, 0.0)
        cov_r = _regularised(np.where(ok[..., None, None], cov_r, np.eye(2)), floor_m2)
        truth_r = np.where(row_ok[:, None], truth[multi].reshape(-1, 2), 0.0)
        level = np.empty(mu_r.shape[0])
        chunk = max(1, _CHUNK_ELEMENTS // (m * m * samples))
        for lo in range(0, mu_r.shape[0], chunk):
            sl = slice(lo, lo + chunk)
            level[sl] = _hdr_level_rows(mu_r[sl], cov_r[sl], w_r[sl], truth_r[sl], z)
        out[multi] = level.reshape(multi.size, t)
    return np.where(valid, out, np.nan)


def coverage(levels: np.ndarray, level: float, mask: np.ndarray | None = None) -> float:
    """Fraction of the finite `levels` (where `mask`) with u <= `level`: the share of truths
    inside the `level` region. NaN when no level qualifies."""
    chi2_2_quantile(level)  # validates 0 <= level < 1
    u = np.asarray(levels, dtype=np.float64)
    inside = np.where(np.isfinite(u), (u <= level).astype(np.float64), np.nan)
    return masked_mean(inside, mask)[0]
