"""The split fit: scaling both variances by c keeps every mean and scales every covariance by c
(Theorem 1), the scale has its closed form, and `--objective ade-scale` fits the gain by ADE and
the scale by maximum likelihood."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import FIT_WINDOW as SHORT
from hypothesis import given, settings
from hypothesis import strategies as st

from glk_env.bench import evaluate_recording
from glk_env.bench.fit import (
    OBJECTIVES,
    fit_model,
    fit_recording,
    stacked_nll,
)
from glk_env.bench.fit_gain_scale import (
    GAIN_BOUNDS,
    _ade,
    _nll,
    closed_form_scale,
    fit_gain_scale,
    has_gain,
    ml_scale,
    scaled_variances,
    stacked_prediction,
)
from glk_env.cli import fit as fit_cli
from glk_env.geometry import LaneMap
from glk_env.predictors import make
from glk_env.predictors.param_file import load_params
from glk_env.scene import Scene


def _arc(radius: float, n: int) -> np.ndarray:
    a = np.linspace(0.0, np.pi, n)
    return np.c_[radius * np.cos(a), radius * np.sin(a)]


# a curved lane with a fork (two successors), a straight pair, and no lane near some agents
MAP = LaneMap.from_polylines(
    [_arc(30.0, 40), [[-30, 0], [-30, -40]], [[-30, 0], [-60, 0]], [[-60, 40], [60, 40]],
     [[60, 43.5], [-60, 43.5]]],
    successors=[[1, 2], [], [], [], []],
)


def _scene(seed: int, n: int) -> Scene:
    rng = np.random.default_rng(seed)
    a = rng.uniform(0.0, np.pi, n)
    on_arc = rng.random(n) < 0.6
    pos = np.where(on_arc[:, None], np.c_[30 * np.cos(a), 30 * np.sin(a)],
                   rng.uniform(-60, 60, (n, 2)))
    pos += rng.normal(0, 1.0, (n, 2))
    psi = np.where(on_arc, a + np.pi / 2, rng.uniform(-np.pi, np.pi, n)) + rng.normal(0, 0.3, n)
    speed = np.where(rng.random(n) < 0.15, 0.0, rng.uniform(0, 25, n))
    return Scene.create(pos, speed[:, None] * np.c_[np.cos(psi), np.sin(psi)], heading=psi,
                        lanes=MAP)


MODELS = [("glk-cv", {}), ("glk-cv", {"remark1": True}), ("glk-cv-mm", {}), ("ls-cv", {}),
          ("ls-cv-mm", {}), ("cv", {})]


def _predict(name, extra, params, scene):
    kw = {k: v for k, v in params.items() if k in ("sigma_cv2",) or name != "cv"}
    return make(name, **extra, **kw).predict(scene, 3.0, 0.1)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 8), model=st.sampled_from(MODELS),
       cv2=st.floats(1e-3, 10.0), ratio=st.floats(1e-2, 1e2), power=st.integers(-12, 12),
       c=st.floats(1e-3, 1e3), pos_vel=st.booleans())
def test_scaling_both_variances_keeps_the_mean_and_scales_the_covariance(
    seed, n, model, cv2, ratio, power, c, pos_vel
):
    name, extra = model
    scene = _scene(seed, n)
    cv = np.array([cv2, cv2, 2 * cv2, 2 * cv2]) if pos_vel else cv2
    base = {"sigma_cv2": cv, "sigma_ls2": np.asarray(cv) * ratio}
    ref = _predict(name, extra, base, scene)
    # c a power of 2: every floating-point operation commutes with it, so the identity is exact
    exact = _predict(name, extra, scaled_variances(base, 2.0**power), scene)
    np.testing.assert_array_equal(exact.mean, ref.mean)
    np.testing.assert_array_equal(exact.prob, ref.prob)
    np.testing.assert_array_equal(exact.valid, ref.valid)
    np.testing.assert_array_equal(exact.cov, 2.0**power * ref.cov)
    # any c: the same to rounding (K = c s_cv^2 / (c s_cv^2 + c s_ls^2) moves by an ulp)
    other = _predict(name, extra, scaled_variances(base, c), scene)
    np.testing.assert_allclose(other.mean, ref.mean, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(other.prob, ref.prob)
    np.testing.assert_allclose(other.cov / c, ref.cov, rtol=1e-9, atol=1e-12)


def test_scaled_variances_refuses_a_bad_scale():
    for bad in (0.0, -1.0, float("inf"), float("nan")):
        with pytest.raises(ValueError, match="scale c"):
            scaled_variances({"sigma_cv2": 1.0}, bad)


def _gaussian_sample(true_c: float, rows: int = 3000, steps: int = 3, seed: int = 0):
    """Truths drawn from N(mean, true_c S) with wide S (the 0.01 m^2 floor is negligible)."""
    rng = np.random.default_rng(seed)
    xy = rng.normal(0, 10, (rows, 1, steps, 2))
    a = rng.normal(0, 10, (rows, 1, steps, 2, 2))
    cov = a @ np.swapaxes(a, -1, -2) + 50.0 * np.eye(2)
    z = rng.standard_normal((rows, steps, 2))
    truth = xy[:, 0] + np.sqrt(true_c) * np.einsum("rtij,rtj->rti", np.linalg.cholesky(cov[:, 0]),
                                                   z)
    return (xy, cov, np.ones((rows, 1)), np.ones((rows, 1), bool)), truth


def test_ml_scale_is_the_closed_form_and_recovers_a_known_scale():
    aligned, truth = _gaussian_sample(3.0)
    xy, cov = aligned[0][:, 0], aligned[1][:, 0]
    d = truth - xy
    r2 = np.einsum("rti,rti->rt", d, np.linalg.solve(cov, d[..., None])[..., 0])
    closed = r2.mean() / 2.0  # d/dc [r2 / (2c) + log c] = 0
    assert closed_form_scale(aligned, truth, 1e-12) == pytest.approx(closed, rel=1e-9)
    c, nll, ok = ml_scale(aligned, truth)
    assert ok and c == pytest.approx(closed, rel=1e-3)  # the floor moves it by < 0.1 %
    assert c == pytest.approx(3.0, rel=0.05)  # 9000 points: ~1.5 % standard error
    assert nll == pytest.approx(_nll(aligned, truth, c), rel=1e-12)
    for f in (0.98, 1.02):
        assert _nll(aligned, truth, c * f) > nll


def test_rescaling_a_prediction_equals_predicting_with_scaled_variances(fit_stacked):
    base = {"sigma_cv2": 0.2, "sigma_ls2": 1.8}
    aligned = stacked_prediction(make("glk-cv", **base), fit_stacked, SHORT)
    for c in (0.05, 3.0, 400.0):
        direct = stacked_nll(make("glk-cv", **scaled_variances(base, c)), fit_stacked, SHORT)
        assert _nll(aligned, fit_stacked.truth, c) == pytest.approx(direct, rel=1e-9)


def test_split_fit_takes_the_gain_by_ade_and_the_scale_by_likelihood(fit_synthetic, fit_stacked):
    fit = fit_gain_scale("glk-cv", fit_stacked, SHORT, max_evals=20)
    k = fit.gain[0]
    assert GAIN_BOUNDS[0] <= k <= GAIN_BOUNDS[1] and fit.objective == "ade-scale"
    assert fit.evaluations <= 21
    # the ADE is no worse than at the hand-set K = 0.1 or near the bounds (its grid points)
    for gain in (GAIN_BOUNDS[0], 0.1, GAIN_BOUNDS[1]):
        p = make("glk-cv", sigma_cv2=0.2, sigma_ls2=0.2 * (1 - gain) / gain)
        assert fit.ade <= _ade(stacked_prediction(p, fit_stacked, SHORT), fit_stacked.truth) + 1e-12
    # the reported numbers are what the model scores with the reported parameters, on the
    # bench itself
    bench = evaluate_recording(fit_synthetic, [make("glk-cv", **fit.params)], SHORT)
    scores = bench.record["models"]["glk-cv"]
    assert scores["ade"] == pytest.approx(fit.ade, rel=1e-9)
    assert scores["nll"] == pytest.approx(fit.nll, rel=1e-9)
    # the scale is a likelihood optimum at that gain: c e^{+-0.02} scores worse
    params = {k_: np.asarray(v) for k_, v in fit.params.items()}
    for f in (np.exp(-0.02), np.exp(0.02)):
        scaled = make("glk-cv", **scaled_variances(params, f))
        assert stacked_nll(scaled, fit_stacked, SHORT) > fit.nll
    # Theorem 1 in the fitted values: K = s_cv^2 / (s_cv^2 + s_ls^2)
    assert k == pytest.approx(fit.params["sigma_cv2"] / (fit.params["sigma_cv2"]
                                                        + fit.params["sigma_ls2"]), rel=1e-12)


def test_pos_vel_split_fit_has_two_gains(fit_stacked):
    fit = fit_gain_scale("glk-cv", fit_stacked, SHORT, components="pos-vel", max_evals=12,
                         start={"sigma_cv2": [0.1, 0.4]})
    assert fit.gain[0] == fit.gain[1] and fit.gain[2] == fit.gain[3]
    cv = fit.params["sigma_cv2"]
    assert isinstance(cv, list) and cv[2] / cv[0] == pytest.approx(4.0)  # the start's p : v


def test_models_without_a_gain_take_the_nll_fit(fit_synthetic, fit_stacked):
    assert has_gain("glk-cv") and has_gain("glk-cv-mm")
    assert not has_gain("ls-cv") and not has_gain("cv")
    with pytest.raises(ValueError, match="no GLK gain"):
        fit_gain_scale("ls-cv", fit_stacked, SHORT, max_evals=2)
    with pytest.raises(ValueError, match="stateful"):
        fit_gain_scale("glk-idm", fit_stacked, SHORT, max_evals=2)
    with pytest.raises(ValueError, match="objective"):
        fit_recording(fit_synthetic, ["cv"], SHORT, objective="ade")
    split = fit_recording(fit_synthetic, ["cv"], SHORT, max_evals=4, objective="ade-scale")["cv"]
    joint = fit_model("cv", fit_stacked, SHORT, max_evals=4)
    assert split.objective == "ade-scale" and split.params == joint.params


def test_glk_fit_records_the_objective(tmp_path, capsys):
    out = tmp_path / "p.json"
    assert fit_cli.main(["--duration", "8", "--interval", "1", "--models", "ls-cv,glk-cv",
                         "--max-evals", "6", "--objective", "ade-scale", "--out", str(out)]) == 0
    assert "scale c" in capsys.readouterr().out
    params = load_params(out)
    assert params.fit["objective"] == "ade-scale"
    assert params.fit["objective_text"] == OBJECTIVES["ade-scale"]
    assert params.fit["models"]["glk-cv"]["scale"] > 0
    assert params.fit["models"]["ls-cv"]["objective"] == "ade-scale"
    assert "scale" not in params.fit["models"]["ls-cv"]
    with pytest.raises(SystemExit) as exc:
        fit_cli.main(["--objective", "ade", "--out", str(tmp_path / "q.json")])
    assert exc.value.code == 2 and "--objective" in capsys.readouterr().err
    json.loads(out.read_text())  # plain JSON
