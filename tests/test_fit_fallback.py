"""glk-fit's separate CV fallback variance (`glk_env.bench.fit_fallback`): the fallback rows'
variance is their maximum likelihood (recovered from rows drawn with a known one), the lane
parameters see the lane rows only, and parameter files carry `sigma_fallback2` both ways."""

from __future__ import annotations

import json

import numpy as np
import pytest

from glk_env.bench import Protocol
from glk_env.bench.fit import FALLBACKS, StackedInstants, fit_model, fit_recording, stacked_nll
from glk_env.bench.fit_fallback import (
    MIN_FALLBACK_ROWS,
    fallback_rows,
    fit_fallback_variance,
    fit_separate,
    select_rows,
    takes_fallback,
)
from glk_env.bench.fit_gain_scale import stacked_prediction
from glk_env.cli import fit as fit_cli
from glk_env.data.io import load_recording
from glk_env.data.synthetic import default_recording_paths
from glk_env.geometry import LaneMap
from glk_env.predictors import make
from glk_env.predictors.cv import CV_MODEL_SIGMA_CV2
from glk_env.predictors.glk import GLK_CV_SIGMA_CV2, GLK_CV_SIGMA_LS2, GLK_SIGMA_FALLBACK2
from glk_env.predictors.param_file import ParamFile, load_params, parse_params, write_params
from glk_env.scene import Scene

PROTOCOL = Protocol()  # 6 s horizon, scored every 0.5 s, predicted at 0.1 s
MAP = LaneMap.from_polylines([[[0, 0], [400, 0]], [[0, 3.5], [400, 3.5]]])


def _scene(n_lane: int, n_off: int, seed: int) -> Scene:
    """`n_lane` cars along the lanes, `n_off` far from any lane (the CV fallback)."""
    rng = np.random.default_rng(seed)
    pos = np.r_[np.c_[rng.uniform(0, 100, n_lane), rng.choice([0.0, 3.5], n_lane)],
                np.c_[rng.uniform(-500, 500, n_off), rng.uniform(200, 600, n_off)]]
    psi = np.r_[rng.normal(0, 0.05, n_lane), rng.uniform(-np.pi, np.pi, n_off)]
    speed = rng.uniform(2, 20, n_lane + n_off)
    return Scene.create(pos, speed[:, None] * np.c_[np.cos(psi), np.sin(psi)], heading=psi,
                        lanes=MAP)


def _draw(model, scene: Scene, seed: int) -> np.ndarray:
    """`[R, T, 2]` truths drawn from `model`'s own most probable mode with the bench's
    covariance floor, each score point independently (the bench's NLL is per point)."""
    xy, cov = stacked_prediction(model, StackedInstants(scene, np.zeros(0)), PROTOCOL)[:2]
    chol = np.linalg.cholesky(cov[:, 0] + 0.01 * np.eye(2))
    z = np.random.default_rng(seed).standard_normal(xy[:, 0].shape)
    return xy[:, 0] + np.einsum("rtij,rtj->rti", chol, z)


@pytest.fixture(scope="module")
def known():
    """Lane rows from glk-cv (0.05 / 2.0), fallback rows from CV with variance 0.3."""
    scene = _scene(60, 400, seed=1)
    truth = _draw(make("glk-cv", sigma_cv2=0.05, sigma_ls2=2.0, sigma_fallback2=0.3), scene, 2)
    return StackedInstants(scene, truth)


def test_the_fallback_rows_are_the_agents_without_a_lane(known):
    fb = fallback_rows("glk-cv", known, PROTOCOL)
    np.testing.assert_array_equal(fb, np.r_[np.zeros(60, bool), np.ones(400, bool)])
    pred = make("glk-cv").predict(known.scene, PROTOCOL.horizon_s, PROTOCOL.predict_dt)
    np.testing.assert_array_equal(fb, pred.lane[:, 0] < 0)
    assert takes_fallback("glk-cv") and takes_fallback("glk-cv-mm")
    assert not takes_fallback("ls-cv") and not takes_fallback("cv")


def test_the_fallback_variance_is_recovered_and_is_a_likelihood_optimum(known):
    rows = select_rows(known, fallback_rows("glk-cv", known, PROTOCOL))
    q, nll, evals, ok = fit_fallback_variance("glk-cv", rows, PROTOCOL, start=0.02)
    assert ok and evals == 1
    # 400 x 12 independent 2-D points: the relative standard error of q is ~1.5 %
    assert q == pytest.approx(0.3, rel=0.06)
    # the reported NLL is the model's on those rows, and q e^{+-0.02} scores worse (the
    # covariance is linear in q, so the start level does not matter)
    at = {f: stacked_nll(make("glk-cv", sigma_fallback2=q * f), rows, PROTOCOL)
          for f in (1.0, np.exp(-0.02), np.exp(0.02))}
    assert at[1.0] == pytest.approx(nll, rel=1e-12)
    assert at[np.exp(-0.02)] > nll and at[np.exp(0.02)] > nll
    assert fit_fallback_variance("glk-cv", rows, PROTOCOL, start=5.0)[0] == pytest.approx(
        q, rel=1e-4)
    # the same rows fitted as the cv model (the fallback is that model): the same variance
    assert fit_fallback_variance("cv", rows, PROTOCOL, param="sigma_cv2", start=0.02)[0] == \
        pytest.approx(q, rel=1e-9)
    with pytest.raises(ValueError, match="fallback variance"):
        fit_fallback_variance("glk-cv", rows, PROTOCOL, start=0.0)


def test_pos_vel_fallback_recovers_two_values():
    scene = _scene(0, 400, seed=1)
    true = [1.0, 1.0, 0.05, 0.05]  # wide positions, narrow velocities: not one scale
    rows = StackedInstants(scene, _draw(make("glk-cv", sigma_fallback2=true), scene, 2))
    scalar = fit_fallback_variance("glk-cv", rows, PROTOCOL)
    value, nll, evals, _ = fit_fallback_variance("glk-cv", rows, PROTOCOL,
                                                 components="pos-vel", max_evals=40)
    assert isinstance(value, list) and value[0] == value[1] and value[2] == value[3]
    assert evals <= 41 and nll < scalar[1] - 0.1
    np.testing.assert_allclose(value, true, rtol=0.25)


@pytest.mark.parametrize("objective", ["nll", "ade-scale"])
def test_separate_fit_splits_lane_and_fallback_rows(known, objective):
    fit = fit_separate("glk-cv", known, PROTOCOL, objective=objective, max_evals=12)
    assert fit.objective == objective
    assert fit.fallback["fitted_on"] == "fallback rows"
    assert (fit.fallback["rows"], fit.fallback["of"], fit.fallback["lane_rows"]) == (400, 460, 60)
    assert fit.params["sigma_fallback2"] == pytest.approx(0.3, rel=0.06)
    # the lane parameters are the objective's fit on the lane rows alone ...
    lane = select_rows(known, ~fallback_rows("glk-cv", known, PROTOCOL))
    if objective == "nll":
        alone = fit_model("glk-cv", lane, PROTOCOL, max_evals=12)
        assert {k: fit.params[k] for k in ("sigma_cv2", "sigma_ls2")} == alone.params
    # ... so the fallback rows' truths do not move them
    moved = StackedInstants(known.scene, np.where(
        fallback_rows("glk-cv", known, PROTOCOL)[:, None, None], 5.0 * known.truth,
        known.truth))
    other = fit_separate("glk-cv", moved, PROTOCOL, objective=objective, max_evals=12)
    assert other.params["sigma_cv2"] == fit.params["sigma_cv2"]
    assert other.params["sigma_ls2"] == fit.params["sigma_ls2"]
    assert other.params["sigma_fallback2"] != fit.params["sigma_fallback2"]
    # what the fit reports is the bench's NLL on every row, with the reported parameters
    kw = {k: np.asarray(v) for k, v in fit.params.items()}
    assert stacked_nll(make("glk-cv", **kw), known, PROTOCOL) == pytest.approx(fit.nll,
                                                                                rel=1e-12)
    assert fit.nll < fit.nll_start
    assert set(fit.to_json()["fallback"]) == {"fitted_on", "rows", "of", "nll", "converged",
                                              "lane_rows"}


def test_without_fallback_rows_the_variance_comes_from_cv_on_every_row():
    scene = _scene(40, MIN_FALLBACK_ROWS - 1, seed=3)
    stacked = StackedInstants(scene, _draw(make("glk-cv"), scene, 4))
    fit = fit_separate("glk-cv", stacked, PROTOCOL, max_evals=6)
    assert fit.fallback["fitted_on"] == "all rows (cv)"
    assert fit.fallback["rows"] == MIN_FALLBACK_ROWS - 1
    q = fit_fallback_variance("cv", stacked, PROTOCOL, param="sigma_cv2")[0]
    assert fit.params["sigma_fallback2"] == pytest.approx(q, rel=1e-12)


def test_only_lane_rows_or_only_fallback_rows():
    off = _scene(0, 30, seed=5)  # no lane row: the lane parameters stay at the start
    stacked = StackedInstants(off, _draw(make("glk-cv", sigma_fallback2=0.5), off, 6))
    fit = fit_separate("glk-cv", stacked, PROTOCOL, max_evals=6)
    assert fit.fallback["lane_rows"] == 0
    default = make("glk-cv")
    assert fit.params["sigma_cv2"] == default.sigma_cv2[0]
    assert fit.params["sigma_ls2"] == default.sigma_ls2[0]
    assert fit.params["sigma_fallback2"] == pytest.approx(0.5, rel=0.25)
    with pytest.raises(ValueError, match="sigma_fallback2"):
        fit_separate("ls-cv", stacked, PROTOCOL)


@pytest.fixture(scope="module")
def recording():
    csv, lanes = default_recording_paths()
    return load_recording(csv, lanes=lanes)


def test_fit_recording_separate_by_default_shared_on_request(recording):
    short = Protocol(duration_s=8.0, interval_s=1.0)
    sep = fit_recording(recording, ["cv", "ls-cv", "glk-cv"], short, max_evals=4)
    shared = fit_recording(recording, ["glk-cv"], short, max_evals=4, fallback="shared")
    assert "sigma_fallback2" in sep["glk-cv"].params and sep["glk-cv"].fallback is not None
    assert "sigma_fallback2" not in sep["ls-cv"].params and sep["ls-cv"].fallback is None
    assert "sigma_fallback2" not in shared["glk-cv"].params
    assert shared["glk-cv"].fallback is None
    with pytest.raises(ValueError, match="fallback must be one of"):
        fit_recording(recording, ["glk-cv"], short, fallback="own")


def test_param_files_carry_the_fallback_variance_and_old_files_keep_their_meaning(tmp_path):
    params = ParamFile(models={"glk-cv": {"sigma_cv2": 0.1, "sigma_ls2": 0.9,
                                          "sigma_fallback2": [0.02, 0.02, 0.3, 0.3]}},
                       predict_dt=0.1)
    back = load_params(write_params(tmp_path / "p.json", params))
    np.testing.assert_array_equal(back.models["glk-cv"]["sigma_fallback2"],
                                  [0.02, 0.02, 0.3, 0.3])
    scene = _scene(5, 5, seed=7)
    a = make("glk-cv", **back.models["glk-cv"]).predict(scene, 3.0, 0.1)
    b = make("glk-cv", **params.models["glk-cv"]).predict(scene, 3.0, 0.1)
    np.testing.assert_array_equal(a.cov, b.cov)
    # a file written before the option: the fallback takes the blend's sigma_cv2, as then
    old = parse_params({"format": "glk-params/1",
                        "models": {"glk-cv": {"sigma_cv2": 0.1, "sigma_ls2": 0.9}}})
    was = make("glk-cv", **old.models["glk-cv"]).predict(scene, 3.0, 0.1)
    same = make("glk-cv", sigma_cv2=0.1, sigma_ls2=0.9, sigma_fallback2=0.1).predict(
        scene, 3.0, 0.1)
    np.testing.assert_array_equal(was.cov, same.cov)
    for bad, match in ((0.0, r"models\.glk-cv\.sigma_fallback2"),
                       ([1.0, 2.0], r"models\.glk-cv\.sigma_fallback2")):
        with pytest.raises(ValueError, match=match):
            parse_params({"format": "glk-params/1",
                          "models": {"glk-cv": {"sigma_fallback2": bad}}}, "p.json")
    with pytest.raises(ValueError, match=r"models\.ls-cv\.sigma_fallback2"):
        parse_params({"format": "glk-params/1", "models": {"ls-cv": {"sigma_fallback2": 1.0}}})


def test_glk_fit_records_the_fallback_choice(tmp_path):
    for choice in FALLBACKS:
        out = tmp_path / f"{choice}.json"
        assert fit_cli.main(["--duration", "8", "--interval", "1", "--models", "glk-cv",
                             "--max-evals", "3", "--fallback", choice, "--out", str(out),
                             "--quiet"]) == 0
        doc = json.loads(out.read_text())
        assert doc["fit"]["fallback"] == choice
        assert ("sigma_fallback2" in doc["models"]["glk-cv"]) == (choice == "separate")
        load_params(out)


def test_registered_defaults_and_the_old_meaning_of_a_given_sigma_cv2():
    assert GLK_SIGMA_FALLBACK2 == CV_MODEL_SIGMA_CV2  # the fallback is the cv model
    for name, lane in (("glk-cv", (GLK_CV_SIGMA_CV2, GLK_CV_SIGMA_LS2)),
                       ("glk-idm", (GLK_CV_SIGMA_CV2, GLK_CV_SIGMA_LS2)),
                       ("glk-cv-mm", (0.2, 1.8)), ("glk-idm-mm", (0.2, 1.8))):
        p = make(name)
        np.testing.assert_array_equal([p.sigma_cv2, p.sigma_ls2], np.repeat([lane], 4, 0).T)
        np.testing.assert_array_equal(p.sigma_fallback2, GLK_SIGMA_FALLBACK2)
        # sigma_cv2 given, sigma_fallback2 not: shared, as every caller had it before
        np.testing.assert_array_equal(make(name, sigma_cv2=0.7).sigma_fallback2, 0.7)
        np.testing.assert_array_equal(
            make(name, sigma_cv2=0.7, sigma_fallback2=0.05).sigma_fallback2, 0.05)
    # K = 0.2 per step and Sigma = 2.8 (Theorem 1), the values docs/models.md states
    k = GLK_CV_SIGMA_CV2 / (GLK_CV_SIGMA_CV2 + GLK_CV_SIGMA_LS2)
    assert k == pytest.approx(0.2) and k * GLK_CV_SIGMA_LS2 == pytest.approx(2.8)
