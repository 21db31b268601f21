"""Metrics: closed forms on hand-computable trajectories, masks, hypothesis properties, plots."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from glk_env.metrics import (
    COV_FLOOR_M2,
    ade,
    best_mode,
    displacement_errors,
    fde,
    gaussian_nll,
    is_miss,
    masked_mean,
    min_ade,
    min_fde,
    miss_rate,
    mixture_nll,
    mixture_nll_per_step,
    weighted_ade,
    weighted_fde,
)
from glk_env.metrics.plots import (
    MODEL_STYLES,
    model_style,
    paired_error_density,
    paired_order,
    paired_sorted_error_curve,
    rolling_quantiles,
    sorted_error_curve,
    sorted_errors,
)

T = 12
TIMES = 0.5 * np.arange(1, T + 1)


def _truth(kind: str) -> np.ndarray:
    """`[1, T, 2]` hand-made ground truths."""
    if kind == "stationary":
        xy = np.zeros((T, 2)) + np.array([3.0, -2.0])
    elif kind == "straight":
        xy = np.stack([10.0 * TIMES, np.zeros(T)], axis=1)
    else:  # diagonal at 45 degrees, 2 m/s
        xy = np.stack([np.sqrt(2.0) * TIMES, np.sqrt(2.0) * TIMES], axis=1)
    return xy[None]


@pytest.mark.parametrize("kind", ["stationary", "straight", "diagonal"],
                         ids=["stationary", "straight", "diagonal"])
@pytest.mark.parametrize("offset", [(0.0, 0.0), (3.0, 4.0), (0.0, -1.5)],
                         ids=["exact", "offset-5m", "lateral-1.5m"])
def test_constant_offset_gives_ade_equal_fde_equal_offset(kind, offset):
    truth = _truth(kind)
    pred = (truth + np.asarray(offset))[:, None]
    dist = float(np.hypot(*offset))
    np.testing.assert_allclose(ade(pred, truth), [[dist]], atol=1e-12)
    np.testing.assert_allclose(fde(pred, truth), [[dist]], atol=1e-12)
    np.testing.assert_allclose(displacement_errors(pred, truth), np.full((1, 1, T), dist),
                               atol=1e-12)


def test_linearly_growing_error_closed_form():
    # truth moves at 10 m/s, prediction stays put: e_t = 10 t, ADE = 10 mean(t), FDE = 10 * 6
    truth = _truth("straight")
    pred = np.zeros((1, 1, T, 2))
    np.testing.assert_allclose(ade(pred, truth), [[10.0 * TIMES.mean()]])
    np.testing.assert_allclose(fde(pred, truth), [[60.0]])


def test_diagonal_prediction_of_straight_truth():
    # prediction along 45 deg at the same speed: e_t = 2 v t sin(22.5 deg)
    truth = _truth("straight")
    v = 10.0
    pred = np.stack([v * TIMES / np.sqrt(2), v * TIMES / np.sqrt(2)], axis=1)[None, None]
    expected = 2 * v * TIMES * np.sin(np.pi / 8)
    np.testing.assert_allclose(displacement_errors(pred, truth)[0, 0], expected)
    np.testing.assert_allclose(fde(pred, truth), [[expected[-1]]])


def test_masks_drop_invalid_instants_and_garbage_truth():
    truth = _truth("straight").copy()
    pred = np.zeros((1, 1, T, 2))
    valid = np.ones((1, T), bool)
    valid[0, 6:] = False
    truth[0, 6:] = np.nan  # must not leak
    np.testing.assert_allclose(ade(pred, truth, valid), [[10.0 * TIMES[:6].mean()]])
    np.testing.assert_allclose(fde(pred, truth, valid), [[10.0 * TIMES[5]]])
    assert np.all(np.isfinite(displacement_errors(pred, truth, valid)))


def test_all_masked_and_empty_are_nan_not_crash():
    truth = _truth("straight")
    pred = np.zeros((1, 2, T, 2))
    valid = np.zeros((1, T), bool)
    assert np.isnan(ade(pred, truth, valid)).all()
    assert np.isnan(fde(pred, truth, valid)).all()
    assert np.isnan(min_ade(pred, truth, valid)).all()
    empty_pred, empty_truth = np.zeros((0, 3, T, 2)), np.zeros((0, T, 2))
    assert ade(empty_pred, empty_truth).shape == (0, 3)
    assert min_fde(empty_pred, empty_truth).shape == (0,)
    assert np.isnan(miss_rate(empty_pred, empty_truth))
    assert masked_mean(np.zeros(0)) == (pytest.approx(np.nan, nan_ok=True), 0)
    assert masked_mean(np.array([np.nan, 1.0, 3.0])) == (2.0, 2)


def test_min_over_modes_picks_the_right_mode_and_skips_invalid_ones():
    truth = _truth("straight")
    offsets = np.array([5.0, 1.0, 0.0, 3.0])  # lateral offset per mode
    pred = np.repeat(truth[:, None], 4, axis=1).copy()
    pred[..., 1] += offsets[None, :, None]
    mode_valid = np.array([[True, True, False, True]])  # the exact mode is padding
    np.testing.assert_allclose(min_ade(pred, truth, None, mode_valid), [1.0])
    np.testing.assert_allclose(min_fde(pred, truth, None, mode_valid), [1.0])
    assert best_mode(ade(pred, truth), mode_valid).tolist() == [1]
    assert best_mode(np.zeros((2, 0))).tolist() == [-1, -1]
    prob = np.array([[0.5, 0.25, 0.0, 0.25]])
    np.testing.assert_allclose(weighted_ade(pred, truth, prob, None, mode_valid),
                               [0.5 * 5 + 0.25 * 1 + 0.25 * 3])
    np.testing.assert_allclose(weighted_fde(pred, truth, prob, None, mode_valid), [3.5])


@pytest.mark.parametrize(("offset", "threshold", "miss"),
                         [(1.0, 2.0, 0.0), (2.5, 2.0, 1.0), (2.5, 3.0, 0.0)],
                         ids=["hit", "miss", "hit-wider"])
def test_miss_rate_threshold(offset, threshold, miss):
    truth = _truth("diagonal")
    pred = (truth + np.array([offset, 0.0]))[:, None]
    assert miss_rate(pred, truth, threshold_m=threshold) == miss
    assert is_miss(pred, truth, threshold_m=threshold).tolist() == [miss]
    with pytest.raises(ValueError, match="threshold_m"):
        miss_rate(pred, truth, threshold_m=-1.0)


def test_shape_errors_are_clear():
    with pytest.raises(ValueError, match="pred must have shape"):
        ade(np.zeros((2, 3, 2)), np.zeros((2, 3, 2)))
    with pytest.raises(ValueError, match="truth must have shape"):
        ade(np.zeros((2, 1, 3, 2)), np.zeros((2, 4, 2)))
    with pytest.raises(ValueError, match="valid must have shape"):
        fde(np.zeros((2, 1, 3, 2)), np.zeros((2, 3, 2)), np.ones((3, 3), bool))


def _nan_mode_case():
    pred = np.zeros((3, 2, 4, 2))
    pred[1, 1, 2] = np.nan  # agent 1, mode 1, instant 2
    return pred, np.ones((3, 4, 2)), np.tile(np.eye(2), (3, 2, 4, 1, 1)), np.full((3, 2), 0.5)


@pytest.mark.parametrize(
    "metric",
    [lambda p, t, c, w: ade(p, t), lambda p, t, c, w: min_ade(p, t),
     lambda p, t, c, w: min_fde(p, t), lambda p, t, c, w: weighted_ade(p, t, w),
     lambda p, t, c, w: weighted_fde(p, t, w), lambda p, t, c, w: miss_rate(p, t),
     lambda p, t, c, w: mixture_nll(p, c, t, w), lambda p, t, c, w: displacement_errors(p, t)],
    ids=["ade", "min_ade", "min_fde", "weighted_ade", "weighted_fde", "miss_rate",
         "mixture_nll", "displacement_errors"],
)
def test_non_finite_prediction_of_a_valid_mode_is_named(metric):
    pred, truth, cov, w = _nan_mode_case()
    with pytest.raises(ValueError, match=r"pred\[1, 1, 2\] = \[nan, nan\] is not finite"):
        metric(pred, truth, cov, w)


def test_non_finite_entries_where_masked_out_are_fine_and_bad_truth_or_cov_is_named():
    pred, truth, cov, w = _nan_mode_case()
    mode_valid = np.ones((3, 2), bool)
    mode_valid[1, 1] = False  # the NaN mode is padding
    want = min_ade(pred[:, :1], truth)
    np.testing.assert_allclose(min_ade(pred, truth, mode_valid=mode_valid), want)
    assert np.isfinite(mixture_nll(pred, cov, truth, w, mode_valid=mode_valid)).all()
    valid = np.ones((3, 4), bool)
    valid[1, 2] = False  # ... or the instant is not observed
    assert np.isfinite(min_fde(pred, truth, valid)).all()
    truth[0, 3] = np.nan
    with pytest.raises(ValueError, match=r"truth\[0, 3\] = \[nan, nan\] is not finite"):
        ade(pred[:, :1], truth)
    truth[0, 3] = 1.0
    cov[2, 0, 1, 0, 0] = np.inf
    with pytest.raises(ValueError, match=r"cov\[2, 0, 1\] .* is not finite in a valid mode"):
        mixture_nll(pred, cov, truth, w, mode_valid=mode_valid)


# ----------------------------------------------------------------------- NLL


@pytest.mark.parametrize("dist", [0.0, 1.0, 2.5], ids=["at-mean", "1-sigma", "2.5-sigma"])
@pytest.mark.parametrize("direction", [(1.0, 0.0), (0.6, 0.8)], ids=["x", "oblique"])
def test_unit_gaussian_nll_closed_form(dist, direction):
    truth = np.asarray(direction) * dist
    # unit covariance minus the floor so that S' = I exactly
    cov = np.eye(2) * (1.0 - COV_FLOOR_M2)
    got = gaussian_nll(np.zeros(2), cov, truth)
    assert got == pytest.approx(0.5 * dist**2 + np.log(2 * np.pi))


def test_anisotropic_and_correlated_gaussian_matches_direct_formula():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(5, 2, 2))
    cov = a @ np.swapaxes(a, -1, -2) + 0.1 * np.eye(2)
    mean, truth = rng.normal(size=(5, 2)), rng.normal(size=(5, 2))
    s = cov + COV_FLOOR_M2 * np.eye(2)
    d = truth - mean
    direct = 0.5 * np.einsum("ni,nij,nj->n", d, np.linalg.inv(s), d) + 0.5 * np.log(
        np.linalg.det(s)) + np.log(2 * np.pi)
    np.testing.assert_allclose(gaussian_nll(mean, cov, truth), direct, rtol=1e-10)


def test_singular_covariance_is_floored_and_finite():
    nll = gaussian_nll(np.zeros(2), np.zeros((2, 2)), np.array([0.0, 0.0]))
    assert nll == pytest.approx(0.5 * 2 * np.log(COV_FLOOR_M2) + np.log(2 * np.pi))
    nll = gaussian_nll(np.zeros(2), np.diag([4.0, 0.0]), np.array([1.0, 0.01]))
    assert np.isfinite(nll)
    assert np.isnan(gaussian_nll(np.zeros(2), np.full((2, 2), np.nan), np.zeros(2)))


def test_mixture_nll_reduces_to_gaussian_and_log_sum_exp():
    truth = np.zeros((1, 3, 2))
    truth[0, :, 0] = 1.0  # one metre from the origin
    cov = np.broadcast_to(np.eye(2) * (1.0 - COV_FLOOR_M2), (1, 2, 3, 2, 2))
    pred = np.zeros((1, 2, 3, 2))
    pred[0, 1, :, 0] = 1.0  # mode 1 is exact, mode 0 one metre away
    single = mixture_nll(pred[:, :1], cov[:, :1], truth)
    assert single[0] == pytest.approx(0.5 + np.log(2 * np.pi))
    p = np.array([[0.3, 0.7]])
    expected = -np.log(0.3 * np.exp(-0.5) + 0.7) + np.log(2 * np.pi)
    assert mixture_nll(pred, cov, truth, p)[0] == pytest.approx(expected)
    # an invalid mode is dropped and the weights renormalised
    got = mixture_nll(pred, cov, truth, p, mode_valid=np.array([[False, True]]))
    assert got[0] == pytest.approx(np.log(2 * np.pi))
    # no valid instant / no valid mode: NaN, no warning-crash
    assert np.isnan(mixture_nll(pred, cov, truth, p, valid=np.zeros((1, 3), bool)))[0]
    assert np.isnan(mixture_nll(pred, cov, truth, p, mode_valid=np.zeros((1, 2), bool)))[0]
    steps = mixture_nll_per_step(pred, cov, truth, p, valid=np.array([[True, False, True]]))
    assert np.isnan(steps[0, 1]) and np.isfinite(steps[0, [0, 2]]).all()


def test_mixture_nll_far_away_stays_finite():
    # exp(-nll) underflows to 0 for both modes: log-sum-exp keeps it finite
    truth = np.full((1, 2, 2), 1e4)
    pred = np.zeros((1, 2, 2, 2))
    cov = np.zeros((1, 2, 2, 2, 2))
    out = mixture_nll(pred, cov, truth, np.array([[0.5, 0.5]]))
    squared = 2 * 1e4**2  # m^2 from the origin
    closed = squared / (2 * COV_FLOOR_M2) + np.log(2 * np.pi * COV_FLOOR_M2)
    assert np.isfinite(out).all() and out[0] == pytest.approx(closed, rel=1e-9)


# ------------------------------------------------------------------ properties

coords = st.floats(-1e3, 1e3, allow_nan=False)


@st.composite
def batches(draw):
    n, m, t = draw(st.integers(1, 4)), draw(st.integers(1, 4)), draw(st.integers(1, 6))
    pred = draw(arrays(np.float64, (n, m, t, 2), elements=coords))
    truth = draw(arrays(np.float64, (n, t, 2), elements=coords))
    valid = draw(arrays(np.bool_, (n, t)))
    mode_valid = draw(arrays(np.bool_, (n, m)))
    return pred, truth, valid, mode_valid


@settings(max_examples=60, deadline=None)
@given(batches())
def test_ade_bounded_by_max_error_and_min_bounded_by_every_mode(batch):
    pred, truth, valid, mode_valid = batch
    err = displacement_errors(pred, truth, valid)
    a, f = ade(pred, truth, valid), fde(pred, truth, valid)
    has = valid.any(axis=1)
    assert np.isfinite(a[has]).all() and np.isnan(a[~has]).all()
    assert np.all(a[has] <= err.max(axis=2)[has] + 1e-9)
    assert np.all(a[has] >= 0) and np.all(f[has] <= err.max(axis=2)[has] + 1e-9)
    ma, mf = min_ade(pred, truth, valid, mode_valid), min_fde(pred, truth, valid, mode_valid)
    ok = has & mode_valid.any(axis=1)
    assert np.isfinite(ma[ok]).all() and np.isnan(ma[~ok]).all()
    big = np.where(mode_valid, a, np.inf)
    assert np.all(ma[ok, None] <= big[ok] + 1e-9)
    assert np.all(mf[ok, None] <= np.where(mode_valid, f, np.inf)[ok] + 1e-9)


@settings(max_examples=60, deadline=None)
@given(batches(), st.floats(0.0, 1e3))
def test_nll_finite_for_any_psd_covariance(batch, scale):
    pred, truth, valid, mode_valid = batch
    rng = np.random.default_rng(1)
    a = rng.normal(size=(*pred.shape[:3], 2, 2)) * scale
    cov = a @ np.swapaxes(a, -1, -2)  # PSD, possibly (near) singular when scale is 0
    prob = rng.random(pred.shape[:2])
    steps = mixture_nll_per_step(pred, cov, truth, prob, valid, mode_valid)
    defined = valid & mode_valid.any(axis=1)[:, None]
    assert np.isfinite(steps[defined]).all() and np.isnan(steps[~defined]).all()


# ----------------------------------------------------------------------- plots


def test_sorted_helpers():
    assert sorted_errors(np.array([3.0, np.nan, 1.0, 2.0])).tolist() == [1.0, 2.0, 3.0]
    assert paired_order(np.array([3.0, np.nan, 1.0, 1.0])).tolist() == [2, 3, 0]


def test_plots_write_nonempty_png(tmp_path):
    rng = np.random.default_rng(0)
    errs = {"cv": rng.random(50) * 5, "ls-cv": rng.random(50), "glk-cv": rng.random(50)}
    errs["cv"][3] = np.nan
    p1 = sorted_error_curve(errs, tmp_path / "a" / "sorted.png", title="ADE")
    p2 = paired_sorted_error_curve(errs, "ls-cv", tmp_path / "paired.png", x="rank")
    p3 = sorted_error_curve({}, tmp_path / "empty.png")
    for p in (p1, p2, p3):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 1000
    with pytest.raises(ValueError, match="reference model"):
        paired_sorted_error_curve(errs, "nope", tmp_path / "x.png")
    with pytest.raises(ValueError, match="same length"):
        paired_sorted_error_curve({"a": np.zeros(2), "b": np.zeros(3)}, "a", tmp_path / "x.png")
    with pytest.raises(ValueError, match="x must be"):
        sorted_error_curve(errs, tmp_path / "x.png", x="bogus")


def test_every_registered_model_has_its_own_style_and_others_a_stable_one():
    from glk_env.predictors import available

    shipped = {m for m in available() if not m.startswith("_")}  # tests register "_test-*"
    assert shipped <= set(MODEL_STYLES)
    colours = [c for c, _ in MODEL_STYLES.values()]
    assert len(set(colours)) == len(colours)  # one colour per model
    for name, (colour, style) in MODEL_STYLES.items():
        assert model_style(name) == {"color": colour, "linestyle": style}
    a, b = model_style("my-model"), model_style("my-model")
    assert a == b and a["color"] not in colours and a["linestyle"] in ("-", "--", ":", "-.")


def _captured(monkeypatch) -> list:
    """Figures the plot functions build, in order (instead of writing them)."""
    import glk_env.metrics.plots as plots

    figures: list = []

    def keep(fig, path):
        figures.append(fig)
        return path

    monkeypatch.setattr(plots, "_save", keep)
    return figures


def test_a_model_has_one_colour_in_the_sorted_and_paired_plots(monkeypatch):
    figures = _captured(monkeypatch)
    rng = np.random.default_rng(1)
    for n in (50, 2000):  # dots, then rolling bands
        errs = {m: rng.gamma(2.0, 1.0, n) for m in ("glk-cv", "cv", "ls-cv", "ls-idm")}
        sorted_error_curve(errs, "s.png")
        paired_sorted_error_curve(errs, "ls-cv", "p.png")
    for fig in figures:
        for line in fig.axes[0].get_lines():
            name = line.get_label().split(" ")[0]
            assert line.get_color() == model_style(name)["color"], line.get_label()
        labels = [ln.get_label() for ln in fig.axes[0].get_lines()]
        assert len(labels) == 4
    sorted_fig = figures[0].axes[0]
    assert sorted_fig.get_xlabel().startswith("fraction of predictions")
    assert sorted_fig.get_ylabel() == "error (m)"
    # above DOTS_UP_TO predictions the other models are median lines with a band, not dots
    big = figures[3].axes[0]
    assert all(ln.get_marker() in ("None", None, "") for ln in big.get_lines())
    assert len(big.collections) == 3  # the three 25-75 % bands


def test_paired_density_counts_the_wins_and_marks_the_diagonal(monkeypatch):
    figures = _captured(monkeypatch)
    ref = np.arange(1.0, 1001.0) / 100.0  # 0.01 .. 10 m
    better = ref * 0.5
    better[:250] = ref[:250] * 2.0  # worse on the first quarter
    errs = {"ls-cv": ref, "glk-cv": better, "cv": ref.copy()}
    paired_error_density(errs, "ls-cv", "d.png", label="ADE")
    fig = figures[0]
    panels = [ax for ax in fig.axes if ax.get_title() in ("glk-cv", "cv")]
    assert [ax.get_title() for ax in panels] == ["glk-cv", "cv"]
    glk, cv = panels
    assert glk.get_xlabel() == "ls-cv ADE (m)" and glk.get_ylabel() == "glk-cv ADE (m)"
    assert glk.get_title() and glk.title.get_color() == model_style("glk-cv")["color"]
    assert "lower on 75 %" in glk.texts[0].get_text()
    assert "higher on 25 %" in glk.texts[0].get_text()
    assert "lower on 0 %,\nhigher on 0 %" in cv.texts[0].get_text()  # identical: all ties
    (diag,) = glk.get_lines()
    x, y = diag.get_data()
    np.testing.assert_array_equal(x, y)
    assert glk.get_xscale() == "log"
    # one colour scale for all panels (a single colour bar)
    assert glk.collections[0].get_clim() == cv.collections[0].get_clim()
    with pytest.raises(ValueError, match="quantile"):
        paired_error_density(errs, "ls-cv", "d.png", quantile=0.2)
    with pytest.raises(ValueError, match="reference model"):
        paired_error_density(errs, "nope", "d.png")


def test_paired_density_writes_a_png_with_nan_and_zero_errors(tmp_path):
    errs = {"a": np.array([0.0, 1.0, np.nan, 2.0]), "b": np.array([1.0, 0.0, 3.0, np.nan])}
    path = paired_error_density(errs, "a", tmp_path / "d.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    path = paired_error_density({"a": np.zeros(0), "b": np.zeros(0)}, "a", tmp_path / "e.png",
                                log=False)
    assert path.stat().st_size > 1000


def _rolling_reference(values, window, q):
    """Readable reference: np.nanquantile over each centred window."""
    k = values.size
    out = np.full(k, np.nan)
    for i in range(k):
        lo = i - window // 2
        part = values[max(lo, 0) : max(lo + window, 0)]
        part = part[np.isfinite(part)]
        if part.size:
            out[i] = np.quantile(part, q)
    return out


@settings(max_examples=60, deadline=None)
@given(
    arrays(np.float64, st.integers(1, 60),
           elements=st.one_of(st.floats(0.0, 50.0), st.just(np.nan))),
    st.integers(1, 12),
)
def test_rolling_quantiles_equal_the_window_by_window_reference(values, window):
    got = rolling_quantiles(values, window, (0.25, 0.5, 0.75))
    for row, q in zip(got, (0.25, 0.5, 0.75), strict=True):
        np.testing.assert_allclose(row, _rolling_reference(values, window, q), rtol=1e-12,
                                   atol=1e-12)
    with pytest.raises(ValueError, match="window"):
        rolling_quantiles(values, 0, (0.5,))
