"""Calibration metrics: chi-square(2) closed forms, Monte Carlo HDR level, invariances."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from glk_env.metrics.calibration import (
    chi2_2_quantile,
    coverage,
    ellipse_level,
    mixture_hdr_level,
)

TINY = 1e-12  # a floor that leaves the test covariances as they are


def test_chi2_2_quantiles_are_the_closed_form():
    # F(q) = 1 - exp(-q / 2) for chi-square with 2 degrees of freedom
    np.testing.assert_allclose(chi2_2_quantile(0.68), -2 * np.log(0.32), rtol=1e-15)
    np.testing.assert_allclose(chi2_2_quantile([0.5, 0.95]), [2 * np.log(2), -2 * np.log(0.05)])
    with pytest.raises(ValueError, match="level"):
        chi2_2_quantile(1.0)


def test_a_point_on_the_p_ellipse_has_level_p():
    cov = np.array([[4.0, 1.2], [1.2, 1.0]])
    lam, vec = np.linalg.eigh(cov)
    for p in (0.68, 0.95):
        r = np.sqrt(chi2_2_quantile(p))
        # x = mu + r sqrt(lam_i) e_i lies on the ellipse r2 = q_p
        for i in range(2):
            x = np.array([1.0, -2.0]) + r * np.sqrt(lam[i]) * vec[:, i]
            u = ellipse_level(np.array([1.0, -2.0]), cov, x, floor_m2=TINY)
            np.testing.assert_allclose(u, p, rtol=1e-9)


@pytest.mark.parametrize("cov", [np.diag([1.0, 1.0]), np.array([[9.0, -2.5], [-2.5, 1.0]])],
                         ids=["isotropic", "correlated"])
def test_gaussian_samples_cover_68_and_95_percent(cov):
    rng = np.random.default_rng(7)
    n = 40_000
    x = rng.multivariate_normal([3.0, 4.0], cov, size=n)
    u = ellipse_level(np.array([3.0, 4.0]), cov, x, floor_m2=TINY)
    for p in (0.68, 0.95):
        # binomial standard error sqrt(p (1 - p) / n) <= 0.0024; 5 of them
        assert abs(coverage(u, p) - p) < 5 * np.sqrt(p * (1 - p) / n)
    # and the level is uniform: its mean is 1/2
    assert abs(u.mean() - 0.5) < 5 * np.sqrt(1 / 12 / n)


def test_over_confident_covariance_covers_less():
    rng = np.random.default_rng(3)
    x = rng.standard_normal((20_000, 2))
    u_small = ellipse_level(np.zeros(2), 0.25 * np.eye(2), x, floor_m2=TINY)  # std 0.5, truth 1
    # exact: P(r2_true <= q / 4 ... ) = 1 - (1 - p)^(1/4)
    expected = 1 - 0.05 ** 0.25
    assert abs(coverage(u_small, 0.95) - expected) < 0.01
    assert coverage(u_small, 0.95) < 0.95


def test_the_floor_keeps_a_deterministic_prediction_finite():
    u = ellipse_level(np.zeros(2), np.zeros((2, 2)), np.array([0.05, 0.0]))
    # floor 0.01 m^2: r2 = 0.0025 / 0.01 = 0.25
    np.testing.assert_allclose(u, 1 - np.exp(-0.125))
    assert np.isnan(ellipse_level(np.zeros(2), np.eye(2), np.array([np.nan, 0.0])))


def _rotation(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


@settings(max_examples=60, deadline=None)
@given(
    theta=st.floats(-np.pi, np.pi),
    shift=st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3)),
    scale=st.floats(0.1, 10.0),
    a=st.floats(0.05, 20.0), d=st.floats(0.05, 20.0), rho=st.floats(-0.95, 0.95),
    truth=st.tuples(st.floats(-10, 10), st.floats(-10, 10)),
)
def test_ellipse_level_is_invariant_to_rigid_motion_and_scale(theta, shift, scale, a, d, rho,
                                                              truth):
    b = rho * np.sqrt(a * d)
    cov = np.array([[a, b], [b, d]])
    mu = np.array([1.0, 2.0])
    x = np.asarray(truth)
    rot = _rotation(theta)
    u = ellipse_level(mu, cov, x, floor_m2=1e-3)
    # rotate and translate everything: same level
    u_rot = ellipse_level(rot @ mu + shift, rot @ cov @ rot.T, rot @ x + shift, floor_m2=1e-3)
    np.testing.assert_allclose(u_rot, u, atol=1e-9)
    # scale lengths by c (covariance and floor by c^2): same level
    u_sc = ellipse_level(scale * mu, scale**2 * cov, scale * x, floor_m2=1e-3 * scale**2)
    np.testing.assert_allclose(u_sc, u, atol=1e-9)
    assert 0.0 <= u <= 1.0  # 1.0 once exp(-r2 / 2) underflows


def _bimodal(n: int, seed: int) -> tuple[np.ndarray, ...]:
    """Truths drawn from 0.3 N((0, 0), I) + 0.7 N((6, 0), diag(4, 0.5)) and that mixture."""
    rng = np.random.default_rng(seed)
    first = rng.random(n) < 0.3
    z = rng.standard_normal((n, 2))
    second = np.array([6.0, 0.0]) + z * np.sqrt([4.0, 0.5])
    truth = np.where(first[:, None], z, second)[:, None]  # [n, 1, 2]
    pred = np.zeros((n, 2, 1, 2))
    pred[:, 1, 0] = [6.0, 0.0]
    cov = np.zeros((n, 2, 1, 2, 2))
    cov[:, 0, 0] = np.eye(2)
    cov[:, 1, 0] = np.diag([4.0, 0.5])
    prob = np.tile([0.3, 0.7], (n, 1))
    return pred, cov, truth, prob


def test_mixture_hdr_covers_its_level_on_its_own_samples():
    pred, cov, truth, prob = _bimodal(3000, seed=11)
    u = mixture_hdr_level(pred, cov, truth, prob, floor_m2=TINY, samples=1000)
    for p in (0.68, 0.95):
        # binomial error over 3000 truths (<= 0.009) plus the Monte Carlo error of u (<= 0.016)
        assert abs(coverage(u, p) - p) < 0.025


def test_mixture_hdr_of_one_component_is_the_ellipse():
    # two identical components: f is that Gaussian, the HDR its ellipse (Monte Carlo path)
    rng = np.random.default_rng(5)
    cov1 = np.array([[2.0, 0.7], [0.7, 1.0]])
    truth = rng.multivariate_normal([0.0, 0.0], cov1, size=300)[:, None]
    pred = np.zeros((300, 2, 1, 2))
    cov = np.broadcast_to(cov1, (300, 2, 1, 2, 2)).copy()
    u_mc = mixture_hdr_level(pred, cov, truth, floor_m2=TINY, samples=4000)
    u_exact = ellipse_level(np.zeros(2), cov1, truth[:, 0], floor_m2=TINY)
    # Monte Carlo error of a proportion from 4000 draws: <= 0.008; 5 of them
    assert np.abs(u_mc[:, 0] - u_exact).max() < 0.04
    # one usable mode (the other invalid): the exact chi-square level is returned
    u_one = mixture_hdr_level(pred, cov, truth, mode_valid=np.tile([True, False], (300, 1)),
                              floor_m2=TINY)
    np.testing.assert_allclose(u_one[:, 0], u_exact, rtol=1e-12)


def test_mixture_hdr_is_deterministic_and_masks():
    pred, cov, truth, prob = _bimodal(50, seed=2)
    pred = np.repeat(pred, 3, axis=2)
    cov = np.repeat(cov, 3, axis=2)
    truth = np.repeat(truth, 3, axis=1)
    valid = np.ones((50, 3), bool)
    valid[0, 1] = False
    cov[0, :, 1] = np.nan  # garbage at an invalid instant is ignored
    a = mixture_hdr_level(pred, cov, truth, prob, valid, samples=300, seed=4)
    b = mixture_hdr_level(pred, cov, truth, prob, valid, samples=300, seed=4)
    np.testing.assert_array_equal(a, b)
    assert np.isnan(a[0, 1]) and np.isfinite(np.delete(a.ravel(), 1)).all()
    none = mixture_hdr_level(pred, cov, truth, prob, valid,
                             mode_valid=np.zeros((50, 2), bool), samples=10)
    assert np.isnan(none).all()
    with pytest.raises(ValueError, match="samples"):
        mixture_hdr_level(pred, cov, truth, prob, valid, samples=0)


@settings(max_examples=25, deadline=None)
@given(theta=st.floats(-np.pi, np.pi), shift=st.tuples(st.floats(-100, 100),
                                                      st.floats(-100, 100)),
       w=st.floats(0.05, 0.95), seed=st.integers(0, 1000))
def test_mixture_hdr_level_is_invariant_to_rigid_motion(theta, shift, w, seed):
    pred, cov, truth, _ = _bimodal(20, seed)
    prob = np.tile([w, 1 - w], (20, 1))
    rot = _rotation(theta)
    u = mixture_hdr_level(pred, cov, truth, prob, samples=200)
    u_rot = mixture_hdr_level(pred @ rot.T + shift, rot @ cov @ rot.T, truth @ rot.T + shift,
                              prob, samples=200)
    # the draws z are not rotated: only the Monte Carlo noise may differ; 200 draws -> 0.035
    # per component standard error at worst, 5 of them
    assert np.abs(u - u_rot).max() < 0.18
    # swapping the order of the modes changes nothing (the same draws per component)
    u_swap = mixture_hdr_level(pred[:, ::-1], cov[:, ::-1], truth, prob[:, ::-1], samples=200)
    np.testing.assert_allclose(u_swap, u, atol=1e-12)


def test_coverage_counts_finite_levels_only():
    assert coverage(np.array([0.1, 0.5, 0.9, np.nan]), 0.68) == pytest.approx(2 / 3)
    assert np.isnan(coverage(np.array([np.nan]), 0.5))
    with pytest.raises(ValueError, match="level"):
        coverage(np.array([0.1]), 1.5)
