"""The compiled metric kernels equal their numpy references (glk_env.metrics.kernels).

- `mixture_nll_per_step(backend="numba")` vs `backend="numpy"` (gaussian_nll + logsumexp);
- `score_rows(backend="numba")` (the online scorer's row scores in one call) vs the numpy
  composition of the metrics functions, on hypothesis scenes: singular, indefinite and
  strongly anisotropic covariances, deterministic (zero) covariances, invalid and zero-weight
  modes, coordinates offset by 1e6 m, both averaging choices and horizons without a point.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from glk_env.metrics.online_scores import score_rows
from glk_env.metrics.probabilistic import mixture_nll_per_step

TOL = 1e-9  # relative to the magnitude (NLL of a zero covariance reaches ~1e6 nats)


def _scene(seed: int, r: int, m: int, p: int, offset: float, kind: str):
    """Random rows: pred [R, M, P, 2], cov [R, M, P, 2, 2], truth [R, P, 2], prob, valid."""
    rng = np.random.default_rng(seed)
    truth = offset + rng.normal(0.0, 20.0, (r, p, 2))
    pred = truth[:, None] + rng.normal(0.0, 3.0, (r, m, p, 2))
    a = rng.normal(0.0, 2.0, (r, m, p, 2, 2))
    cov = a @ np.swapaxes(a, -1, -2)
    if kind == "zero":  # deterministic models
        cov[:] = 0.0
    elif kind == "singular":  # rank one: a line, as a lane-keeping lateral variance of 0
        v = rng.normal(size=(r, m, p, 2, 1))
        cov = v @ np.swapaxes(v, -1, -2)
    elif kind == "indefinite":  # slightly negative eigenvalue, asymmetric entries
        cov[..., 0, 1] += rng.normal(0.0, 1.0, (r, m, p))
        cov[..., 1, 1] -= 0.05
    elif kind == "anisotropic":  # 1e4 m^2 along, 1e-4 m^2 across
        phi = rng.uniform(0, np.pi, (r, m, p))
        u = np.stack([np.cos(phi), np.sin(phi)], -1)[..., None]
        vv = np.stack([-np.sin(phi), np.cos(phi)], -1)[..., None]
        cov = 1e4 * u @ np.swapaxes(u, -1, -2) + 1e-4 * vv @ np.swapaxes(vv, -1, -2)
    valid = rng.random((r, m)) > 0.3
    valid[:, 0] = True
    prob = np.where(rng.random((r, m)) > 0.2, rng.random((r, m)), 0.0)  # some zero weights
    pred[~valid] = np.nan  # invalid modes may hold anything
    cov[~valid] = np.nan
    return pred, cov, truth, prob, valid


_KINDS = st.sampled_from(["random", "zero", "singular", "indefinite", "anisotropic"])


def _close(a: np.ndarray, b: np.ndarray) -> None:
    np.testing.assert_allclose(a, b, rtol=TOL, atol=TOL, equal_nan=True)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31), r=st.integers(1, 7), m=st.integers(1, 4),
       p=st.integers(1, 9), offset=st.sampled_from([0.0, 1e6]), kind=_KINDS)
def test_mixture_nll_kernel_equals_reference(seed, r, m, p, offset, kind):
    pred, cov, truth, prob, valid = _scene(seed, r, m, p, offset, kind)
    instants = np.random.default_rng(seed + 1).random((r, p)) > 0.2
    args = (pred, cov, truth, prob, instants, valid)
    fast = mixture_nll_per_step(*args, backend="numba")
    ref = mixture_nll_per_step(*args, backend="numpy")
    assert np.array_equal(np.isnan(fast), np.isnan(ref))
    _close(fast, ref)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31), r=st.integers(1, 7), m=st.integers(1, 4),
       p=st.integers(1, 9), offset=st.sampled_from([0.0, 1e6]), kind=_KINDS,
       points=st.sampled_from(["steps", "horizons"]), gap=st.booleans())
def test_score_rows_kernel_equals_reference(seed, r, m, p, offset, kind, points, gap):
    pred, cov, truth, prob, valid = _scene(seed, r, m, p, offset, kind)
    rng = np.random.default_rng(seed + 2)
    taus = np.cumsum(rng.choice([0.1, 0.25, 0.5, 1.0], p)) + (0.7 if gap else 0.0)
    horizons = np.array([0.25, 0.5, 1.0, 2.0, 3.0, 4.5])  # some before the first point
    kw = dict(taus=taus, horizons_s=horizons, points=points, floor_m2=1e-2, threshold_m=2.0)
    fast = score_rows(pred, cov, truth, prob, valid, **kw, backend="numba")
    ref = score_rows(pred, cov, truth, prob, valid, **kw, backend="numpy")
    for key in ("ade", "fde", "nll", "miss", "horizon_errors"):
        got, want = getattr(fast, key), getattr(ref, key)
        assert got.shape == want.shape, key
        assert np.array_equal(np.isnan(got), np.isnan(want)), key
        _close(got, want)
    assert np.all(np.isfinite(fast.nll)) and np.all(np.isfinite(fast.ade))


def test_score_rows_names_a_non_finite_valid_mode():
    pred, cov, truth, prob, valid = _scene(0, 3, 2, 4, 0.0, "random")
    valid[1, 1] = True
    pred[1, 1, 2, 0] = np.nan
    kw = dict(taus=np.arange(1, 5) * 0.5, horizons_s=np.array([2.0]), points="steps",
              floor_m2=1e-2, threshold_m=2.0)
    for backend in ("numba", "numpy"):
        with pytest.raises(ValueError, match=r"pred\[1, 1, 2\]"):
            score_rows(pred, cov, truth, prob, valid, **kw, backend=backend)


def test_score_rows_closed_form_two_modes():
    """Two modes, the truth on mode 1: minADE = minFDE = 0 from mode 1, the per-horizon
    error of mode 1, and the mixture NLL in closed form."""
    truth = np.array([[[1.0, 0.0], [2.0, 0.0]]])  # [1, 2, 2]
    pred = np.stack([truth[0] + [0.0, 3.0], truth[0]])[None]  # [1, 2, 2, 2]
    cov = np.zeros((1, 2, 2, 2, 2))
    prob = np.array([[0.25, 0.75]])
    valid = np.ones((1, 2), bool)
    s = score_rows(pred, cov, truth, prob, valid, taus=np.array([1.0, 2.0]),
                   horizons_s=np.array([1.0, 2.0]), points="steps", floor_m2=0.5,
                   threshold_m=2.0)
    assert s.ade[0] == 0.0 and s.fde[0] == 0.0 and s.miss[0] == 0.0
    np.testing.assert_array_equal(s.horizon_errors, [[0.0, 0.0]])
    # N(x | mu, 0.5 I) = exp(-|d|^2) / pi: mode 0 has |d| = 3, mode 1 |d| = 0
    nll = -np.log(0.25 * np.exp(-9.0) / np.pi + 0.75 / np.pi)
    assert s.nll[0] == pytest.approx(nll, rel=1e-14)
