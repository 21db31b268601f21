"""The IDM particle filter: resampling, recovery of known parameters, bookkeeping, determinism."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from glk_env.predictors.idm import IDMParams, idm_acceleration
from glk_env.predictors.particle_filter import (
    IDMParticleFilter,
    IDMPrior,
    _derived,
    _idm_kernel,
    systematic_resample,
)

LENGTH = 4.5
TRUE = IDMParams(v0=18.0, s0=2.0, s1=1.0, T=1.2, a_max=1.5, b=2.5)


def platoon(
    params: IDMParams = TRUE, followers: int = 3, duration: float = 20.0, dt: float = 0.1
) -> tuple[np.ndarray, np.ndarray]:
    """Our own IDM simulation: a leader whose speed oscillates (8..20 m/s) and IDM followers.

    Returns positions and speeds `[steps, followers + 1]` (m, m/s), Euler steps of dt.
    """
    steps = round(duration / dt) + 1
    x = np.zeros((steps, followers + 1))
    v = np.zeros_like(x)
    v[0] = 12.0
    x[0] = -25.0 * np.arange(followers + 1)
    for k in range(steps - 1):
        target = 14.0 + 6.0 * np.sin(2 * np.pi * k * dt / 15.0)
        a = np.empty(followers + 1)
        a[0] = target - v[k, 0]
        gap = x[k, :-1] - x[k, 1:] - LENGTH
        a[1:] = idm_acceleration(v[k, 1:], gap, v[k, :-1], params)
        v[k + 1] = np.maximum(v[k] + a * dt, 0.0)
        x[k + 1] = x[k] + v[k + 1] * dt
    return x, v


def feed(pf: IDMParticleFilter, x: np.ndarray, v: np.ndarray, dt: float = 0.1,
         ids: np.ndarray | None = None, t0: float = 0.0) -> None:
    n = x.shape[1]
    ids = np.arange(n) if ids is None else ids
    has = np.arange(n) > 0
    for k in range(x.shape[0]):
        gap = np.r_[np.inf, x[k, :-1] - x[k, 1:] - LENGTH]
        lead_v = np.r_[np.nan, v[k, :-1]]
        pf.update(ids, t0 + k * dt, v[k], gap, lead_v, has)


# ------------------------------------------------------------------------- resampling


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=2, max_size=40), st.integers(0, 2**32 - 1))
def test_systematic_resample_counts(raw: list[float], seed: int) -> None:
    w = np.asarray(raw) + 1e-12
    w = np.stack([w / w.sum(), np.full(w.size, 1.0 / w.size)])
    idx = systematic_resample(w, np.random.default_rng(seed))
    p = w.shape[1]
    assert idx.shape == (2, p)
    assert idx.min() >= 0 and idx.max() < p
    for row in range(2):
        counts = np.bincount(idx[row], minlength=p)
        # systematic resampling: every count is floor or ceil of P w_j (up to round-off)
        assert np.all(counts >= np.floor(p * w[row] - 1e-9) - 1)
        assert np.all(counts <= np.ceil(p * w[row] + 1e-9) + 1)
        assert np.all(np.diff(idx[row]) >= 0)
    np.testing.assert_array_equal(idx[1], np.arange(p))  # uniform weights: each kept once


def test_kernel_clips_the_desired_gap_like_idm_acceleration() -> None:
    rng = np.random.default_rng(2)
    prior = IDMPrior()
    theta = rng.uniform(prior.low, prior.high, (50, 6)).T[:, :, None]  # [6, 50, 1]
    v = rng.uniform(5, 15, (50, 1))
    vl = v + rng.uniform(5, 15, (50, 1))  # faster leaders: s* often < 0 as printed
    gap = rng.uniform(5, 40, (50, 1))
    fast = _idm_kernel(_derived(theta), v, gap, vl, 9.0, clip_desired_gap=True)
    ref = idm_acceleration(v, gap, vl, IDMParams(*theta), clip_desired_gap=True)
    np.testing.assert_allclose(fast, ref, rtol=1e-12, atol=1e-12)
    printed = _idm_kernel(_derived(theta), v, gap, vl, 9.0)
    assert np.any(printed < fast - 1e-3)  # the option does bite on this input


def test_kernel_equals_idm_acceleration() -> None:
    rng = np.random.default_rng(1)
    prior = IDMPrior()
    theta = np.asarray(prior.low)[:, None, None] + (
        np.asarray(prior.high) - np.asarray(prior.low)
    )[:, None, None] * rng.random((6, 5, 9))
    v = rng.uniform(0, 25, (5, 1))
    gap = rng.uniform(0.1, 60, (5, 1))
    vl = rng.uniform(0, 25, (5, 1))
    fast = _idm_kernel(_derived(theta), v, gap, vl, 9.0)
    ref = idm_acceleration(v, gap, vl, IDMParams(*theta))
    np.testing.assert_allclose(fast, ref, atol=1e-12)


# ------------------------------------------------------------------------- recovery


@pytest.mark.parametrize("seed", [0, 7])  # 7: the worst of seeds 0..7 for the best particle
def test_recovers_known_parameters_after_20s(seed: int) -> None:
    x, v = platoon()
    pf = IDMParticleFilter(500, seed=seed)
    feed(pf, x, v)
    best, count = pf.estimate(np.arange(4))
    mean, _ = pf.estimate(np.arange(4), "mean")
    assert count[0] == 0  # the platoon head never has a leader
    assert np.all(count[1:] == 200)  # 20 s at 10 Hz
    # Stated tolerances after 20 s at 10 Hz: T within 0.2 s and v0 within 2.5 m/s (weighted
    # mean); the best particle's acceleration on the observed states within 65 % RMS of the
    # acceleration's own spread and under 40 % of the prior mean's error.
    assert np.all(np.abs(mean[1:, 3] - TRUE.T) < 0.2)
    assert np.all(np.abs(mean[1:, 0] - TRUE.v0) < 2.5)
    for i in (1, 2, 3):
        gap = x[:, i - 1] - x[:, i] - LENGTH
        a_true = idm_acceleration(v[:, i], gap, v[:, i - 1], TRUE)
        a_best = idm_acceleration(v[:, i], gap, v[:, i - 1], IDMParams.from_array(best[i]))
        a_prior = idm_acceleration(
            v[:, i], gap, v[:, i - 1], IDMParams.from_array(pf.prior.mean)
        )
        rms = np.sqrt(np.mean((a_best - a_true) ** 2))
        assert rms < 0.65 * np.std(a_true)
        assert rms < 0.4 * np.sqrt(np.mean((a_prior - a_true) ** 2))


# ------------------------------------------------------------------------- bookkeeping


def test_same_seed_same_numbers_and_reset() -> None:
    x, v = platoon(duration=3.0)
    a, b, c = (IDMParticleFilter(50, seed=s) for s in (7, 7, 8))
    for pf in (a, b, c):
        feed(pf, x, v)
    ta, wa = a.particles(np.arange(4))
    tb, wb = b.particles(np.arange(4))
    tc, _ = c.particles(np.arange(4))
    np.testing.assert_array_equal(ta, tb)
    np.testing.assert_array_equal(wa, wb)
    assert not np.array_equal(ta, tc)
    a.reset()
    assert a.num_vehicles == 0
    feed(a, x, v)
    np.testing.assert_array_equal(a.particles(np.arange(4))[0], tb)


def test_new_and_departed_agents() -> None:
    pf = IDMParticleFilter(20, forget_after_s=1.0)
    ones = np.ones(2)
    pf.update([5, 9], 0.0, ones, 10 * ones, ones, [True, True])
    assert sorted(pf.ids.tolist()) == [5, 9]
    pf.update([9, 3], 0.5, ones, 10 * ones, ones, [True, True])  # 3 is new
    assert sorted(pf.ids.tolist()) == [3, 5, 9]
    _, count = pf.estimate([9, 3, 5])
    np.testing.assert_array_equal(count, [1, 0, 0])
    pf.update([9], 1.45, ones[:1], 10 * ones[:1], ones[:1], [True])  # 5 unseen 1.45 s
    assert sorted(pf.ids.tolist()) == [3, 9]
    theta, count = pf.estimate([5, 9])
    np.testing.assert_allclose(theta[0], pf.prior.mean)  # untracked: prior mean
    assert count.tolist() == [0, 2]
    pf.update([5], 1.7, ones[:1], 10 * ones[:1], ones[:1], [True])  # back: fresh row
    assert pf.estimate([5])[1].tolist() == [0]
    with pytest.raises(KeyError, match="42"):
        pf.particles([42])


def test_growth_keeps_rows_apart() -> None:
    pf = IDMParticleFilter(8, seed=3)
    pf.update(np.arange(3), 0.0, np.ones(3), np.ones(3), np.ones(3), np.ones(3, bool))
    before = pf.particles(np.arange(3))[0]
    pf.update(np.arange(40), 0.05, np.ones(40), np.ones(40), np.ones(40), np.ones(40, bool))
    np.testing.assert_array_equal(pf.particles(np.arange(3))[0], before)
    assert pf.num_vehicles == 40


def test_only_informative_and_spaced_updates_count() -> None:
    pf = IDMParticleFilter(30, update_interval_s=0.1)
    for k in range(31):  # 1 s at 30 fps: the first vehicle never has a leader
        t = k / 30.0
        pf.update([1, 2], t, [10.0, 10.0], [np.nan, 20.0], [np.nan, 10.0], [False, True])
    _, count = pf.estimate([1, 2])
    assert count[0] == 0
    assert count[1] == 10  # one update per 0.1 s
    _, w = pf.particles([1])
    np.testing.assert_allclose(w, 1.0 / 30, rtol=1e-5)  # float32 weights
    pf.update([2], 0.5, [10.0], [20.0], [10.0], [True])  # going back in time: skipped
    assert pf.estimate([2])[1][0] == 10


def test_degenerate_observations_stay_finite() -> None:
    pf = IDMParticleFilter(40, seed=0)
    for k in range(30):
        pf.update(
            [1, 2, 3], 0.1 * k, [0.0, 0.0, 30.0], [-2.0, 1e-9, 0.5], [0.0, 5.0, 0.0],
            [True, True, True],
        )
    theta, w = pf.particles([1, 2, 3])
    assert np.all(np.isfinite(theta)) and np.all(np.isfinite(w))
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    lo, hi = np.asarray(pf.prior.low), np.asarray(pf.prior.high)
    assert np.all(theta >= lo) and np.all(theta <= hi)


def test_bad_parameters_are_named() -> None:
    with pytest.raises(ValueError, match="num_particles"):
        IDMParticleFilter(0)
    with pytest.raises(ValueError, match="speed_sigma"):
        IDMParticleFilter(10, speed_sigma=0.0)
    with pytest.raises(ValueError, match="T"):
        IDMParticleFilter(10, prior=IDMPrior(low=(5, 1, 0, 3, 0.5, 1), high=(25, 4, 3, 2, 3, 4)))
    pf = IDMParticleFilter(10)
    with pytest.raises(ValueError, match="time"):
        pf.update([1], np.nan, [1.0], [1.0], [1.0], [True])
    with pytest.raises(ValueError, match="method"):
        pf.estimate([1], "median")


def test_row_order_of_the_observations_does_not_matter() -> None:
    """Permuting the vehicles of every observation gives the same particles, resampling and all.

    The replay env lists the ego first and a recording lists agents by id; both must feed the
    filter the same numbers (the bench/replay consistency rests on it). Ten free-road cars
    beside the platoon make the informative rows a minority, the filter's gathered path.
    """
    x, v = platoon(duration=8.0)
    free = 10
    n = x.shape[1] + free
    ids = np.r_[np.arange(x.shape[1]) + 100, np.arange(free)]
    has = np.r_[np.arange(x.shape[1]) > 0, np.zeros(free, bool)]
    a, b = IDMParticleFilter(200, seed=3), IDMParticleFilter(200, seed=3)
    rng = np.random.default_rng(0)
    for k in range(x.shape[0]):
        gap = np.r_[np.inf, x[k, :-1] - x[k, 1:] - LENGTH, np.full(free, np.inf)]
        lead_v = np.r_[np.nan, v[k, :-1], np.full(free, np.nan)]
        speed = np.r_[v[k], np.full(free, 10.0)]
        a.update(ids, k * 0.1, speed, gap, lead_v, has)
        o = rng.permutation(n)
        b.update(ids[o], k * 0.1, speed[o], gap[o], lead_v[o], has[o])
    ta, wa = a.particles(ids)
    tb, wb = b.particles(ids)
    np.testing.assert_array_equal(ta, tb)
    np.testing.assert_array_equal(wa, wb)


# ------------------------------------------------------------- compiled == reference


def _filter_state(pf: IDMParticleFilter) -> tuple[np.ndarray, ...]:
    n = pf.num_vehicles
    return (pf._theta[:, :n], pf._k[:, :n], pf._w[:n], pf._best[:n], pf._count[:n],
            pf._ids[:n])


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    particles=st.sampled_from([1, 7, 64, 129, 300]),
    followers=st.integers(1, 6),
    free=st.integers(0, 12),
    jitter=st.sampled_from([0.0, 0.02]),
    interval=st.sampled_from([0.0, 0.1, 0.25]),
    clip=st.booleans(),
)
def test_numba_update_equals_the_numpy_reference(
    seed: int, particles: int, followers: int, free: int, jitter: float, interval: float,
    clip: bool,
) -> None:
    """The compiled update gives the reference's particles, weights, estimates and random
    stream bit for bit: block and gathered paths (free cars make informative rows a minority
    or not), resampling with and without jitter, odd particle counts (numpy's pairwise sum),
    vehicles appearing and leaving, noisy speeds."""
    rng = np.random.default_rng(seed)
    params = IDMParams(v0=rng.uniform(10, 25), s0=rng.uniform(1, 3), s1=rng.uniform(0, 2),
                       T=rng.uniform(0.6, 1.8), a_max=rng.uniform(0.8, 2.5), b=rng.uniform(1, 3))
    x, v = platoon(params, followers=followers, duration=4.0)
    n = x.shape[1] + free
    ids = np.r_[np.arange(x.shape[1]) + 50, rng.permutation(free)]
    has = np.r_[np.arange(x.shape[1]) > 0, np.zeros(free, bool)]
    kw = {"seed": seed % 1000, "jitter": jitter, "update_interval_s": interval,
          "clip_desired_gap": clip}
    fast = IDMParticleFilter(particles, backend="numba", **kw)
    ref = IDMParticleFilter(particles, backend="numpy", **kw)
    for k in range(x.shape[0]):
        gap = np.r_[np.inf, x[k, :-1] - x[k, 1:] - LENGTH, np.full(free, np.inf)]
        lead_v = np.r_[np.nan, v[k, :-1], np.full(free, np.nan)]
        speed = np.r_[v[k] + rng.normal(0, 0.1, v.shape[1]), rng.uniform(0, 15, free)]
        keep = rng.random(n) < (0.97 if k < 30 else 0.6)  # cars leave and come back
        for pf in (fast, ref):
            pf.update(ids[keep], k * 0.1, speed[keep], gap[keep], lead_v[keep], has[keep])
    for got, want in zip(_filter_state(fast), _filter_state(ref), strict=True):
        np.testing.assert_array_equal(got, want)
    assert fast._rng.random() == ref._rng.random()  # the same draws were taken
    assert np.max(ref._count[: ref.num_vehicles]) > 0  # the stream did update the weights


def test_numba_update_resamples_like_the_reference() -> None:
    """A sharp likelihood (tiny speed noise) resamples almost every update: still identical."""
    x, v = platoon(followers=4, duration=5.0)
    kw = {"speed_sigma": 0.01, "accel_sigma": 0.0, "jitter": 0.0}
    fast = IDMParticleFilter(100, backend="numba", **kw)
    ref = IDMParticleFilter(100, backend="numpy", **kw)
    feed(fast, x, v)
    feed(ref, x, v)
    for got, want in zip(_filter_state(fast), _filter_state(ref), strict=True):
        np.testing.assert_array_equal(got, want)
    # without jitter, resampled rows hold copies: fewer distinct particles than P
    assert len(np.unique(ref._theta[0, 1])) < 100


def test_backend_is_checked() -> None:
    with pytest.raises(ValueError, match="backend"):
        IDMParticleFilter(10, backend="cuda")


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 5000), st.integers(0, 2**32 - 1))
def test_pairwise_sum_is_numpys(n: int, seed: int) -> None:
    from glk_env.predictors.pf_kernels import _pairwise_sum

    a = (np.random.default_rng(seed).random(n + 3).astype(np.float32) ** 3)
    assert _pairwise_sum(a, 3, n) == a[3:].sum()  # bit for bit, any length and offset
