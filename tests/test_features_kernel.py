"""The compiled feature builder (`glk_env.wrappers.feature_kernels`) against its numpy
reference (`backend="numpy"`): random multi-mode predictions, empty slots, static objects,
-1 rows, horizons on, near and off the grid and past its end, every normalisation, with and
without the std features; and `slots_of` on random observed ids and static objects. Equal
to the bit (float32 features)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from glk_env.predictors.base import Prediction, time_grid
from glk_env.scene import Scene
from glk_env.wrappers.features import Normalisation, Slots, prediction_features, slots_of
from glk_env.wrappers.source import ObservedRows


@st.composite
def _predictions(draw) -> tuple[Prediction, np.ndarray]:
    """N agents, M modes (random probabilities, some modes invalid), a grid of T steps;
    some variances negative (round-off), returns (prediction, start [N, 2])."""
    n, modes = draw(st.integers(1, 7)), draw(st.integers(1, 3))
    dt = draw(st.sampled_from([0.1, 0.2, 0.25]))
    times = time_grid(draw(st.sampled_from([1.0, 2.0, 3.0])), dt)
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    t = times.size
    mean = rng.normal(0.0, 80.0, (n, modes, t, 4))
    cov = rng.normal(0.0, 1.0, (n, modes, t, 4, 4))
    for d in range(2):  # a quarter of the variances slightly negative (round-off)
        var = rng.uniform(0.0, 30.0, (n, modes, t))
        cov[..., d, d] = np.where(rng.uniform(size=var.shape) < 0.25, -1e-3 * var, var)
    prob = rng.dirichlet(np.ones(modes), n)
    valid = rng.uniform(size=(n, modes)) < 0.8
    pred = Prediction(np.arange(n), times, mean, cov, prob, valid, np.full((n, modes), -1))
    return pred, rng.normal(0.0, 80.0, (n, 2))


@st.composite
def _slots(draw, n: int) -> Slots:
    k = draw(st.integers(1, 6))
    rows = np.array(draw(st.lists(st.integers(-1, n - 1), min_size=k, max_size=k)))
    static = np.array(draw(st.lists(st.booleans(), min_size=k, max_size=k))) & (rows < 0)
    rng = np.random.default_rng(k)
    static_xy = np.where(static[:, None], rng.normal(0.0, 150.0, (k, 2)), 0.0)
    heading = draw(st.floats(-7.0, 7.0) | st.sampled_from([0.0, np.pi / 2, -np.pi, np.pi]))
    return Slots(rows, static, static_xy, rng.normal(0.0, 100.0, 2), heading)


def _horizons(times: np.ndarray) -> st.SearchStrategy:
    """On the grid, within EPS_T of it, between grid times, before the first and past the
    last grid time."""
    near = [float(times[i]) + e for i in (0, times.size // 2, -1) for e in (-4e-7, 0.0, 3e-7)]
    return st.lists(st.floats(0.01, float(times[-1]) + 1.0) | st.sampled_from(near),
                    min_size=1, max_size=5)


@st.composite
def _normalisations(draw) -> Normalisation | None:
    if draw(st.booleans()):
        return None
    lo = draw(st.lists(st.floats(-300.0, 50.0), min_size=2, max_size=2))
    width = draw(st.lists(st.floats(1.0, 400.0), min_size=2, max_size=2))
    relative = draw(st.booleans())
    frame = draw(st.sampled_from(["world", "ego"])) if relative else "world"
    return Normalisation(relative=relative, frame=frame,
                         normalize=np.array(draw(st.lists(st.booleans(), min_size=2,
                                                          max_size=2))),
                         clip=draw(st.booleans()),
                         xy_range=np.array([[lo[0], lo[0] + width[0]],
                                            [lo[1], lo[1] + width[1]]]))


@settings(max_examples=200, deadline=None)
@given(st.data(), st.booleans())
def test_kernel_features_equal_the_numpy_reference(data, include_std: bool) -> None:
    pred, start = data.draw(_predictions())
    slots = data.draw(_slots(pred.num_agents))
    horizons = np.array(data.draw(_horizons(pred.times)))
    norm = data.draw(_normalisations())
    if norm is None and data.draw(st.booleans()):  # the ego frame in metres, unnormalised
        norm = Normalisation(normalize=np.array([False, False]), frame="ego")
    got = prediction_features(pred, slots, horizons, start, norm, include_std)
    ref = prediction_features(pred, slots, horizons, start, norm, include_std, backend="numpy")
    assert got.dtype == ref.dtype == np.float32 and got.shape == ref.shape
    np.testing.assert_array_equal(got, ref)
    assert np.all(got[(slots.rows < 0) & ~slots.static] == 0.0)  # empty slots are zeros


def test_a_row_that_is_also_static_follows_the_reference() -> None:
    """Inconsistent slots (a row and a static position): the static position wins, as in the
    reference, and the std stays the row's."""
    times = time_grid(1.0, 0.1)
    mean = np.zeros((1, 1, times.size, 4))
    mean[0, 0, :, 0] = 10.0 * times
    cov = np.zeros((1, 1, times.size, 4, 4))
    cov[0, 0, :, 0, 0] = cov[0, 0, :, 1, 1] = times
    pred = Prediction(np.arange(1), times, mean, cov, np.ones((1, 1)), np.ones((1, 1), bool),
                      np.full((1, 1), -1))
    slots = Slots(np.array([0]), np.array([True]), np.array([[3.0, 4.0]]), np.zeros(2))
    got = prediction_features(pred, slots, np.array([0.5]), np.zeros((1, 2)))
    ref = prediction_features(pred, slots, np.array([0.5]), np.zeros((1, 2)), backend="numpy")
    np.testing.assert_array_equal(got, ref)
    np.testing.assert_allclose(got[0, 0], [1.0, 3.0, 4.0, np.sqrt(0.5), np.sqrt(0.5)],
                               rtol=1e-6)


@settings(max_examples=150, deadline=None)
@given(st.data())
def test_kernel_slots_equal_the_numpy_reference(data) -> None:
    n = data.draw(st.integers(0, 8))
    scene_ids = np.array(data.draw(st.lists(st.integers(-3, 30), min_size=n, max_size=n,
                                            unique=True)), dtype=np.int64)
    rng = np.random.default_rng(n)
    scene = Scene.create(rng.normal(size=(n, 2)), rng.normal(size=(n, 2)), ids=scene_ids)
    count = data.draw(st.integers(1, 7))
    ids = np.array(data.draw(st.lists(st.sampled_from([-1, 99, *scene_ids.tolist()]),
                                      min_size=0, max_size=9)), dtype=np.int64)
    static_xy = None
    if data.draw(st.booleans()):
        g = data.draw(st.integers(0, 9))
        static_xy = rng.normal(0.0, 50.0, (g, 2))
        static_xy[rng.uniform(size=g) < 0.5, 0] = np.nan
    origin = rng.normal(size=2) if data.draw(st.booleans()) else None
    heading = float(rng.normal()) if data.draw(st.booleans()) else None
    observed = ObservedRows(ids, static_xy=static_xy, origin=origin, heading=heading)
    got = slots_of(scene, observed, count)
    ref = slots_of(scene, observed, count, backend="numpy")
    assert got.heading == ref.heading
    for name in ("rows", "static", "static_xy", "origin"):
        a, b = getattr(got, name), getattr(ref, name)
        assert a.dtype == b.dtype and a.shape == b.shape, name
        np.testing.assert_array_equal(a, b, err_msg=name)


@pytest.mark.parametrize("call", [
    lambda: slots_of(Scene.empty(), ObservedRows(np.array([1])), 1, backend="c"),
    lambda: prediction_features(None, Slots.empty(1), np.array([1.0]), np.zeros((0, 2)),  # type: ignore[arg-type]
                                backend="c"),
])
def test_unknown_backend_is_a_value_error(call) -> None:
    with pytest.raises(ValueError, match="backend"):
        call()


@pytest.mark.parametrize("clip", [False, True])
def test_a_degenerate_range_divides_as_numpy_does(clip: bool) -> None:
    """hi == lo (outside the contract, hi > lo): inf / NaN as in the reference, no exception."""
    times = time_grid(1.0, 0.5)
    mean = np.ones((1, 1, times.size, 4))
    cov = np.zeros((1, 1, times.size, 4, 4))
    pred = Prediction(np.arange(1), times, mean, cov, np.ones((1, 1)), np.ones((1, 1), bool),
                      np.full((1, 1), -1))
    norm = Normalisation(relative=False, clip=clip, xy_range=np.array([[1.0, 1.0], [0.0, 4.0]]))
    slots = Slots(np.array([0]), np.array([False]), np.zeros((1, 2)), np.zeros(2))
    got = prediction_features(pred, slots, np.array([1.0]), np.zeros((1, 2)), norm)
    with np.errstate(divide="ignore", invalid="ignore"):
        ref = prediction_features(pred, slots, np.array([1.0]), np.zeros((1, 2)), norm,
                                  backend="numpy")
    np.testing.assert_array_equal(got, ref)  # NaN where both are NaN
    assert np.isnan(got[0, 0, 1]) and got[0, 0, 2] == np.float32(-0.5)
