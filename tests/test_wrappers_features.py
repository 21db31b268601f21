"""The pure feature builder (`glk_env.wrappers.features`) without any env: shapes, empty slots,
closed forms of constant-velocity tracks, the most probable mode, normalisation and its
inverse, slots from observed ids, and the Box bounds."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from glk_env.predictors.base import Prediction, time_grid
from glk_env.scene import Scene
from glk_env.wrappers.features import (
    Normalisation,
    Slots,
    feature_bounds,
    normalisation_of,
    prediction_features,
    rows_of_ids,
    slots_of,
)
from glk_env.wrappers.source import ObservationLayout, ObservedRows

UNNORMALISED = Normalisation(normalize=np.array([False, False]))


def _cv_prediction(pos: np.ndarray, vel: np.ndarray, t: np.ndarray, modes: int = 1,
                   best: np.ndarray | None = None) -> Prediction:
    """Constant velocity: mode m of agent i moves at `vel[i] * (m + 1)`; variance
    `(m + 1) t` in x and `2 (m + 1) t` in y. `best[i]` is the most probable mode."""
    n = pos.shape[0]
    scale = np.arange(1, modes + 1, dtype=float)  # [M]
    mean = np.zeros((n, modes, t.size, 4))
    mean[..., :2] = pos[:, None, None, :] + (scale[None, :, None, None] * t[None, None, :, None]
                                             * vel[:, None, None, :])
    mean[..., 2:] = scale[None, :, None, None] * vel[:, None, None, :]
    cov = np.zeros((n, modes, t.size, 4, 4))
    cov[..., 0, 0] = scale[None, :, None] * t[None, None, :]
    cov[..., 1, 1] = 2.0 * scale[None, :, None] * t[None, None, :]
    prob = np.full((n, modes), 0.5 / max(modes - 1, 1)) if modes > 1 else np.ones((n, 1))
    if best is not None and modes > 1:
        prob[:] = 0.5 / (modes - 1)
        prob[np.arange(n), best] = 0.5 + 1e-3
        prob /= prob.sum(axis=1, keepdims=True)
    return Prediction(np.arange(n), t, mean, cov, prob, np.ones((n, modes), bool),
                      np.full((n, modes), -1))


finite = st.floats(-300.0, 300.0, allow_nan=False, allow_infinity=False)


@st.composite
def _cases(draw):
    n = draw(st.integers(0, 6))
    k = draw(st.integers(1, 7))
    pos = np.array(draw(st.lists(st.tuples(finite, finite), min_size=n, max_size=n)),
                   dtype=float).reshape(n, 2)
    vel = np.array(draw(st.lists(st.tuples(st.floats(-30, 30), st.floats(-30, 30)),
                                 min_size=n, max_size=n)), dtype=float).reshape(n, 2)
    rows = np.array(draw(st.lists(st.integers(-1, n - 1), min_size=k, max_size=k)))
    static = np.array(draw(st.lists(st.booleans(), min_size=k, max_size=k))) & (rows < 0)
    static_xy = np.where(static[:, None], np.array(
        draw(st.lists(st.tuples(finite, finite), min_size=k, max_size=k))).reshape(k, 2), 0.0)
    origin = np.array(draw(st.tuples(finite, finite)))
    horizons = np.array(sorted(set(draw(st.lists(st.sampled_from([0.05, 0.1, 0.25, 0.5, 1.0,
                                                                    1.5, 3.0]),
                                                 min_size=1, max_size=4)))))
    return pos, vel, Slots(rows, static, static_xy, origin), horizons


@settings(max_examples=60, deadline=None)
@given(_cases(), st.booleans())
def test_shapes_presence_and_empty_slots_are_zero(case, include_std):
    pos, vel, slots, horizons = case
    pred = _cv_prediction(pos, vel, time_grid(3.0, 0.1))
    feats = prediction_features(pred, slots, horizons, pos, Normalisation(), include_std)
    k, h = slots.rows.size, horizons.size
    assert feats.shape == (k, h, 5 if include_std else 3) and feats.dtype == np.float32
    present = (slots.rows >= 0) | slots.static
    np.testing.assert_array_equal(feats[~present], 0.0)
    np.testing.assert_array_equal(feats[present, :, 0], 1.0)
    low, high = feature_bounds(k, h, include_std, np.array([True, True]), True)
    assert np.all(feats >= low) and np.all(feats <= high)


@settings(max_examples=60, deadline=None)
@given(_cases())
def test_unnormalised_features_are_the_closed_form_cv_track(case):
    # x(h) = x0 + v h, relative to the origin; interpolation is exact on a straight track,
    # also before the first grid time (from the position at issue) and between grid times
    pos, vel, slots, horizons = case
    pred = _cv_prediction(pos, vel, time_grid(3.0, 0.1))
    feats = prediction_features(pred, slots, horizons, pos, UNNORMALISED, include_std=True)
    veh = slots.rows >= 0
    r = slots.rows[veh]
    want = pos[r][:, None, :] + horizons[None, :, None] * vel[r][:, None, :] - slots.origin
    np.testing.assert_allclose(feats[veh, :, 1:3], want, rtol=1e-5, atol=1e-3)
    # std: sqrt of the variance, linear in t: sqrt(h) in x, sqrt(2 h) in y
    np.testing.assert_allclose(feats[veh, :, 3], np.broadcast_to(np.sqrt(horizons), (r.size,
                               horizons.size)), rtol=1e-5)
    np.testing.assert_allclose(feats[veh, :, 4], np.broadcast_to(np.sqrt(2 * horizons),
                               (r.size, horizons.size)), rtol=1e-5)
    # a static object stays where it is, with zero std
    st_ = slots.static
    np.testing.assert_allclose(feats[st_, :, 1:3],
                               np.broadcast_to((slots.static_xy[st_] - slots.origin)[:, None],
                                               (st_.sum(), horizons.size, 2)), atol=1e-3)
    np.testing.assert_array_equal(feats[st_, :, 3:5], 0.0)


def test_absolute_positions_ignore_the_origin():
    pos, vel = np.array([[10.0, 2.0]]), np.array([[5.0, 0.0]])
    slots = Slots(np.array([0]), np.array([False]), np.zeros((1, 2)), np.array([100.0, 50.0]))
    norm = Normalisation(relative=False, normalize=np.array([False, False]))
    feats = prediction_features(_cv_prediction(pos, vel, time_grid(2.0, 0.5)), slots,
                                np.array([2.0]), pos, norm, include_std=False)
    np.testing.assert_allclose(feats[0, 0], [1.0, 20.0, 2.0])


def test_the_most_probable_mode_is_used():
    pos, vel = np.zeros((2, 2)), np.array([[1.0, 0.0], [0.0, 2.0]])
    pred = _cv_prediction(pos, vel, time_grid(1.0, 0.5), modes=3, best=np.array([2, 0]))
    slots = Slots(np.array([0, 1]), np.zeros(2, bool), np.zeros((2, 2)), np.zeros(2))
    feats = prediction_features(pred, slots, np.array([1.0]), pos, UNNORMALISED)
    np.testing.assert_allclose(feats[:, 0, 1:3], [[3.0, 0.0], [0.0, 2.0]])  # x3 speed, x1
    np.testing.assert_allclose(feats[:, 0, 3], np.sqrt([3.0, 1.0]), rtol=1e-6)


ranges = st.tuples(st.floats(-500, 500), st.floats(1.0, 1000.0)).map(lambda a: (a[0], a[0] + a[1]))


@settings(max_examples=80, deadline=None)
@given(ranges, ranges, st.lists(st.tuples(finite, finite), min_size=1, max_size=8),
       st.tuples(st.booleans(), st.booleans()))
def test_normalisation_inverse_and_std_scale(rx, ry, points, normalize):
    xy = np.array(points, dtype=float)
    norm = Normalisation(normalize=np.array(normalize), clip=False, xy_range=np.array([rx, ry]))
    v = norm.positions(xy)
    np.testing.assert_allclose(norm.invert_positions(v), xy, rtol=1e-9, atol=1e-7)
    # lmap: lo -> -1, hi -> +1 on the normalised axes; the others pass through
    ends = norm.positions(np.array([[rx[0], ry[0]], [rx[1], ry[1]]]))
    for axis in (0, 1):
        want = [-1.0, 1.0] if normalize[axis] else [(rx, ry)[axis][0], (rx, ry)[axis][1]]
        np.testing.assert_allclose(ends[:, axis], want, atol=1e-9)
    # a std scales like a difference of positions (no offset)
    d = np.abs(xy - xy[::-1])
    np.testing.assert_allclose(norm.scales(d), np.abs(v - v[::-1]), rtol=1e-7, atol=1e-9)
    clipped = Normalisation(normalize=np.array(normalize), clip=True, xy_range=np.array([rx, ry]))
    c = clipped.positions(xy)
    for axis in (0, 1):
        if normalize[axis]:
            assert np.all(np.abs(c[:, axis]) <= 1.0)
            np.testing.assert_allclose(c[:, axis], np.clip(v[:, axis], -1, 1))
        assert np.all(clipped.scales(np.abs(xy))[:, axis] >= 0)


def test_normalisation_of_layouts():
    built = ObservationLayout(relative=False, normalize=(True, False), clip=False)
    later = ObservationLayout(xy_range=((-10.0, 30.0), (-4.0, 4.0)), relative=True)
    norm = normalisation_of(built, later)
    # the flags of the layout the space was built on; the ranges of the later one
    assert not norm.relative and norm.normalize.tolist() == [True, False] and not norm.clip
    np.testing.assert_array_equal(norm.xy_range, [[-10.0, 30.0], [-4.0, 4.0]])
    # no ranges of its own: +-200 m, overridden per axis by the user's
    norm = normalisation_of(built, built, {"y": [-8.0, 8.0]})
    np.testing.assert_array_equal(norm.xy_range, [[-200.0, 200.0], [-8.0, 8.0]])


def test_rows_of_ids_and_slots_of_observed_rows():
    scene = Scene.create(np.array([[0.0, 0.0], [5.0, 1.0], [9.0, -2.0]]), np.zeros((3, 2)),
                         ids=np.array([30, 10, 20]))
    np.testing.assert_array_equal(rows_of_ids(scene.ids, np.array([20, -1, 99, 30])),
                                  [2, -1, -1, 0])
    slots = slots_of(scene, ObservedRows(np.array([10, 99, 20])), count=5)
    np.testing.assert_array_equal(slots.rows, [1, -1, 2, -1, -1])
    np.testing.assert_array_equal(slots.origin, [5.0, 1.0])  # the first row's agent
    assert not slots.static.any()
    static_xy = np.array([[np.nan, np.nan], [7.0, 7.0], [3.0, 3.0], [np.nan, np.nan]])
    slots = slots_of(scene, ObservedRows(np.array([30, -1, 20, -1]), origin=np.array([1.0, 2.0]),
                                         static_xy=static_xy), count=3)
    # a static object only where no agent is; rows beyond `count` are dropped
    np.testing.assert_array_equal(slots.static, [False, True, False])
    np.testing.assert_array_equal(slots.static_xy[1], [7.0, 7.0])
    np.testing.assert_array_equal(slots.origin, [1.0, 2.0])
    empty = slots_of(scene, ObservedRows(np.array([-1, 10])), count=2)
    np.testing.assert_array_equal(empty.origin, [0.0, 0.0])


@pytest.mark.parametrize(("normalize", "clip", "bound"),
                         [((True, True), True, 1.0), ((True, True), False, np.inf),
                          ((False, True), True, None)], ids=["clipped", "unclipped", "mixed"])
def test_feature_bounds(normalize, clip, bound):
    low, high = feature_bounds(2, 3, True, np.array(normalize), clip)
    assert low.shape == (2, 3, 5) and low.dtype == np.float32
    np.testing.assert_array_equal(low[..., 0], 0.0)
    np.testing.assert_array_equal(high[..., 0], 1.0)
    np.testing.assert_array_equal(low[..., 3:], 0.0)
    if bound is None:
        assert np.all(np.isinf(high[..., 1])) and np.all(high[..., 2] == 1.0)  # x raw, y normalised
    else:
        assert np.all(high[..., 1:] == bound) and np.all(low[..., 1:3] == -bound)
