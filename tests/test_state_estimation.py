"""Causal state estimates (issue 15.1): closed forms, plain-loop references, and the check that
no frame after the issue time can change a prediction."""

from __future__ import annotations

import itertools

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from glk_env.data.citysim import FEET_TO_M
from glk_env.data.io import load_recording
from glk_env.data.state_estimation import (
    _endpoint_coeffs,
    causal_median,
    causal_poly_velocity,
    prefix_order,
    savgol_velocity,
)
from glk_env.data.synthetic import default_recording_paths
from glk_env.predictors.base import make

DT = 1.0 / 30.0


def _reference_velocity(xy, starts, dt, window, order):
    """Plain loop: np.polyfit over the samples seen so far (at most `window`) in the run."""
    out = np.zeros_like(xy)
    bounds = [*starts.tolist(), xy.shape[0]]
    for a, b in itertools.pairwise(bounds):
        for i in range(a, b):
            lo = max(a, i - window + 1)
            n = i - lo + 1
            if n < 2:
                continue
            q = order if n >= window else prefix_order(n, order)
            t = (np.arange(lo, i + 1) - i) * dt  # newest sample at t = 0
            for c in range(2):
                coef = np.polyfit(t, xy[lo : i + 1, c], min(q, n - 1))
                out[i, c] = coef[-2]  # d/dt at t = 0
    return out


@settings(max_examples=40, deadline=None)
@given(
    lengths=st.lists(st.integers(1, 30), min_size=1, max_size=4),
    window=st.integers(2, 12),
    order=st.integers(1, 2),
    seed=st.integers(0, 1000),
)
def test_causal_fit_matches_the_plain_polyfit_reference(lengths, window, order, seed):
    rng = np.random.default_rng(seed)
    xy = rng.normal(0.0, 5.0, (sum(lengths), 2))
    starts = np.cumsum([0, *lengths[:-1]])
    got = causal_poly_velocity(xy, starts, DT, window, order)
    want = _reference_velocity(xy, starts, DT, window, order)
    np.testing.assert_allclose(got, want, rtol=1e-7, atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 60), q=st.integers(0, 4), dt=st.floats(1e-3, 2.0))
def test_endpoint_weights_equal_scipys_savgol_coeffs(n, q, dt):
    from scipy.signal import savgol_coeffs

    got = _endpoint_coeffs(n, q, dt)
    q = min(q, n - 1)
    want = (np.zeros(n) if q < 1
            else savgol_coeffs(n, q, deriv=1, delta=dt, pos=n - 1, use="dot"))
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 / dt)


def test_reading_a_recording_does_not_import_scipy_signal():
    """scipy.signal (with scipy.stats) is ~0.6 s CPU of every bench worker's start-up."""
    import subprocess
    import sys

    code = ("import sys; from glk_env.bench.tasks import run_task; "
            "from glk_env.data.io import load_recording; "
            "print(sorted(m for m in ('scipy.signal', 'scipy.stats') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]"


@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(3, 40),
    cut=st.integers(0, 39),
    window=st.integers(2, 21),
    seed=st.integers(0, 1000),
)
def test_causal_fit_ignores_later_samples(n, cut, window, seed):
    rng = np.random.default_rng(seed)
    xy = rng.normal(0.0, 1.0, (n, 2))
    other = xy.copy()
    other[cut + 1 :] += rng.normal(0.0, 10.0, other[cut + 1 :].shape)
    starts = np.array([0])
    a = causal_poly_velocity(xy, starts, DT, window, 1)
    b = causal_poly_velocity(other, starts, DT, window, 1)
    np.testing.assert_array_equal(a[: cut + 1], b[: cut + 1])
    if cut + 1 < n:  # the centred filter does look ahead: the same change moves its past
        c = savgol_velocity(xy, starts, DT, 21, 2)
        d = savgol_velocity(other, starts, DT, 21, 2)
        assert not np.array_equal(c[: cut + 1], d[: cut + 1])


@given(v=st.floats(-30, 30), a=st.floats(-5, 5), window=st.integers(3, 21))
@settings(max_examples=30, deadline=None)
def test_closed_forms_line_and_parabola(v, a, window):
    t = np.arange(40) * DT
    line = np.stack([3.0 + v * t, -v * t], axis=1)
    got = causal_poly_velocity(line, np.array([0]), DT, window, 1)
    np.testing.assert_allclose(got[1:], np.tile([v, -v], (39, 1)), atol=1e-6)
    assert np.all(got[0] == 0.0)  # nothing to difference at a run's first sample
    # a line fitted to the last W samples of x = a t^2 / 2 lags by a (W - 1) dt / 2
    par = np.stack([0.5 * a * t**2, np.zeros_like(t)], axis=1)
    got = causal_poly_velocity(par, np.array([0]), DT, window, 1)
    want = a * (t - (window - 1) * DT / 2)
    np.testing.assert_allclose(got[window - 1 :, 0], want[window - 1 :], atol=1e-6)
    # order 2 over a full window is exact on a parabola
    got2 = causal_poly_velocity(par, np.array([0]), DT, window, 2)
    if window >= 3:
        np.testing.assert_allclose(got2[window - 1 :, 0], a * t[window - 1 :], atol=1e-6)


@settings(max_examples=40, deadline=None)
@given(
    values=st.lists(st.one_of(st.floats(-10, 10), st.just(float("nan"))), min_size=1,
                    max_size=30),
    starts=st.lists(st.booleans(), min_size=30, max_size=30),
)
def test_running_median_matches_the_reference(values, starts):
    x = np.array(values)
    track_start = np.array(starts[: x.shape[0]])
    track_start[0] = True
    got = causal_median(x, track_start)
    first = np.flatnonzero(track_start)
    want = np.empty_like(x)
    for i in range(x.shape[0]):
        a = first[first <= i].max()
        seen = x[a : i + 1]
        seen = seen[np.isfinite(seen)]
        want[i] = np.median(seen) if seen.size else np.nan
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    np.testing.assert_allclose(got[np.isfinite(want)], want[np.isfinite(want)])


# ---------------------------------------------------------------- the whole pipeline
MODELS = ("cv", "cv-turn", "ls-cv", "glk-cv", "ls-cv-mm", "glk-cv-mm", "ls-idm", "glk-idm",
          "glk-idm-mm")
T0 = 6.0
_FIXED = ("frameNum", "carId", "laneId")


@pytest.fixture(scope="module")
def shipped_rows():
    """The first 14 s of the shipped recording as a DataFrame, and its lanes file."""
    csv, lanes = default_recording_paths()
    df = pd.read_csv(csv)
    return df[df.frameNum < 14 * 30].reset_index(drop=True), lanes


def _perturbed(df: pd.DataFrame, after_frame: int, seed: int) -> pd.DataFrame:
    """Every numeric value of every row after `after_frame` moved (frame and car ids kept)."""
    out = df.copy()
    later = out.frameNum > after_frame
    rng = np.random.default_rng(seed)
    for c in out.columns:
        if c in _FIXED:
            continue
        out.loc[later, c] = out.loc[later, c] + rng.normal(0.0, 2.0 / FEET_TO_M, later.sum())
    return out


def _predictions(csv, lanes, estimator: str) -> dict[str, tuple]:
    """Each model's prediction at T0, stateful models fed every 0.1 s scene up to T0."""
    rec = load_recording(csv, fps=30.0, lanes=lanes, estimator=estimator)
    out = {}
    for name in MODELS:
        model = make(name)
        model.reset()
        for t in np.arange(0.0, T0 + 1e-9, 0.1):
            model.observe(rec.scene_at(float(t)))
        scene = rec.scene_at(T0)
        pred = model.predict(scene, 6.0, 0.1)
        out[name] = (pred.ids, pred.xy, pred.position_cov, pred.prob, pred.valid)
    return out


def test_no_future_frame_changes_a_prediction(shipped_rows, tmp_path):
    df, lanes = shipped_rows
    f0 = round(T0 * 30)
    base = tmp_path / "base.csv"
    moved = tmp_path / "moved.csv"
    df.to_csv(base, index=False)
    _perturbed(df, f0, seed=1).to_csv(moved, index=False)
    a = _predictions(base, lanes, "causal")
    b = _predictions(moved, lanes, "causal")
    for name in MODELS:
        for x, y in zip(a[name], b[name], strict=True):
            np.testing.assert_array_equal(x, y, err_msg=f"{name}: a future frame leaked")
    # the test can fail: the old centred filter lets the same change through
    c = _predictions(base, lanes, "centred")["cv"]
    d = _predictions(moved, lanes, "centred")["cv"]
    assert not np.array_equal(c[1], d[1])


def test_who_is_predicted_depends_on_the_past_only(shipped_rows, tmp_path):
    from glk_env.bench.protocol import frame_step, has_history

    df, _ = shipped_rows
    f0 = round(T0 * 30)
    cut = df[df.frameNum <= f0]
    full = tmp_path / "full.csv"
    past = tmp_path / "past.csv"
    df.to_csv(full, index=False)
    cut.to_csv(past, index=False)
    a = load_recording(full, fps=30.0, lanes=shipped_rows[1])
    b = load_recording(past, fps=30.0, lanes=shipped_rows[1])
    ids = a.scene_at(T0).ids
    np.testing.assert_array_equal(ids, b.scene_at(T0).ids)
    assert ids.size > 5
    for seconds in (0.5, 2.0, 8.0):
        np.testing.assert_array_equal(has_history(a, ids, f0, seconds, frame_step(a)),
                                      has_history(b, ids, f0, seconds, frame_step(b)))
    # and the filter filters: a long history excludes the cars that entered recently
    assert has_history(a, ids, f0, 8.0, 1).sum() < ids.size
    # the truncated file's state at T0 is the full file's (nothing after T0 was used)
    sa, sb = a.scene_at(T0), b.scene_at(T0)
    for field in ("position", "velocity", "heading", "size"):
        np.testing.assert_array_equal(getattr(sa, field), getattr(sb, field))
