"""glk-fit: the objective is the bench's NLL, the stacked fast path equals it, the fit improves
it, parameter files validate by key, and glk-bench --params uses and records them."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import FIT_WINDOW as SHORT

from glk_env.bench import Protocol, evaluate_recording
from glk_env.bench.fit import (
    bench_nll,
    fit_instants,
    fit_model,
    fit_recording,
    fitted_params,
    glk_gain_noise,
    stacked_nll,
)
from glk_env.cli import bench as bench_cli
from glk_env.cli import fit as fit_cli
from glk_env.predictors import make
from glk_env.predictors.param_file import (
    PARAMS_FORMAT,
    ParamFile,
    load_params,
    parse_params,
    write_params,
)


@pytest.mark.parametrize("model", ["cv", "cv-turn", "ls-cv", "glk-cv", "glk-cv-mm"])
def test_the_objective_is_the_bench_nll_and_stacking_changes_nothing(fit_synthetic, fit_stacked,
                                                                     model):
    p = make(model, sigma_cv2=0.3) if model != "ls-cv" else make(model, sigma_ls2=0.5)
    bench = evaluate_recording(fit_synthetic, [p], SHORT).record["models"][model]["nll"]
    reference = bench_nll(p, fit_instants(fit_synthetic, SHORT), SHORT)
    np.testing.assert_allclose(reference, bench, rtol=1e-12)
    np.testing.assert_allclose(stacked_nll(p, fit_stacked, SHORT), bench, rtol=1e-9)


def test_gain_and_noise_are_theorem_1_and_invert():
    k, q = glk_gain_noise(0.2, 1.8)
    np.testing.assert_allclose([k, q], [0.1, 0.18])
    # the inverse map: s_cv^2 = Sigma / (1 - K), s_ls^2 = Sigma / K
    np.testing.assert_allclose([q / (1 - k), q / k], [0.2, 1.8])


def test_fit_improves_the_nll_over_a_bad_start(fit_stacked):
    bad = {"sigma_cv2": 50.0, "sigma_ls2": 1e-3}  # K ~ 1 and a huge noise: both wrong
    fit = fit_model("glk-cv", fit_stacked, SHORT, start=bad, max_evals=12)
    assert fit.evaluations <= 12
    assert fit.nll_start == pytest.approx(stacked_nll(make("glk-cv", **bad), fit_stacked, SHORT))
    assert fit.nll < fit.nll_start - 0.5
    # what the fit reports is what the model scores with the reported parameters
    got = stacked_nll(make("glk-cv", **fit.params), fit_stacked, SHORT)
    assert got == pytest.approx(fit.nll, rel=1e-12)
    k, q = glk_gain_noise(fit.params["sigma_cv2"], fit.params["sigma_ls2"])
    assert fit.gain == pytest.approx([float(k)] * 4)
    assert fit.noise == pytest.approx([float(q)] * 4)


def test_pos_vel_components_fit_four_values(fit_stacked):
    fit = fit_model("glk-cv", fit_stacked, SHORT, components="pos-vel", max_evals=10,
                    start={"sigma_cv2": [5.0, 5.0], "sigma_ls2": 0.01})
    cv = fit.params["sigma_cv2"]
    assert isinstance(cv, list) and len(cv) == 4 and cv[0] == cv[1] and cv[2] == cv[3]
    assert fit.nll < fit.nll_start
    assert fit.start["sigma_cv2"] == [5.0, 5.0, 5.0, 5.0]


def test_fit_refuses_what_it_cannot_fit(fit_stacked, fit_synthetic):
    assert fitted_params("cv") == ("sigma_cv2",)
    assert fitted_params("glk-cv") == ("sigma_cv2", "sigma_ls2")
    with pytest.raises(ValueError, match="stateful"):
        fit_model("glk-idm", fit_stacked, SHORT, max_evals=2)
    with pytest.raises(ValueError, match="sigma_ls2"):
        fit_model("cv", fit_stacked, SHORT, start={"sigma_ls2": 1.0})
    with pytest.raises(ValueError, match="max_evals"):
        fit_model("cv", fit_stacked, SHORT, max_evals=0)
    with pytest.raises(ValueError, match="components"):
        fit_model("cv", fit_stacked, SHORT, components="diag")
    with pytest.raises(ValueError, match="nothing to fit"):
        fit_recording(fit_synthetic, ["cv"], Protocol(start_s=1e6))


def _doc(**models):
    return {"format": PARAMS_FORMAT, "models": models}


@pytest.mark.parametrize(
    ("doc", "match"),
    [
        ([1, 2], "JSON object"),
        ({"models": {"cv": {}}}, "'format'"),
        ({**_doc(cv={}), "modles": {}}, r"unknown key\(s\) \['modles'\]"),
        (_doc(), "'models'"),
        (_doc(foo={}), "models.foo: not a registered predictor"),
        (_doc(cv={"sigma_cv2": -1.0}), "models.cv.sigma_cv2"),
        (_doc(cv={"sigma_ls2": 1.0}), "models.cv.sigma_ls2"),
        (_doc(cv={"sigma_cv2": [1.0, 2.0]}), "models.cv.sigma_cv2"),
        (_doc(cv={"sigma_cv2": {"a": 1}}), "models.cv.sigma_cv2 must be"),
        (_doc(cv=3), "models.cv must be an object"),
        ({**_doc(cv={}), "predict_dt": 0}, "'predict_dt'"),
    ],
    ids=["not-object", "no-format", "typo", "empty", "unknown-model", "negative",
         "unknown-param", "bad-shape", "bad-type", "not-dict", "bad-dt"],
)
def test_param_files_are_validated_by_key(doc, match):
    with pytest.raises(ValueError, match=match):
        parse_params(doc, "p.json")


def test_param_file_roundtrip_and_bad_json(tmp_path):
    params = ParamFile(models={"glk-cv": {"sigma_cv2": 0.1, "sigma_ls2": [1.0, 1.0, 2.0, 2.0]}},
                       predict_dt=0.1, fit={"recording": "x"})
    path = write_params(tmp_path / "p.json", params)
    back = load_params(path)
    assert back.predict_dt == 0.1 and back.fit == {"recording": "x"}
    np.testing.assert_array_equal(back.models["glk-cv"]["sigma_ls2"], [1.0, 1.0, 2.0, 2.0])
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ValueError, match=r"bad\.json: not JSON"):
        load_params(tmp_path / "bad.json")


def test_glk_fit_then_glk_bench_params(tmp_path):
    out = tmp_path / "params.json"
    assert fit_cli.main(["--duration", "8", "--interval", "1", "--models", "cv,glk-cv",
                         "--max-evals", "4", "--out", str(out), "--quiet"]) == 0
    params = load_params(out)
    assert set(params.models) == {"cv", "glk-cv"}
    assert params.fit["models"]["glk-cv"]["nll"] <= params.fit["models"]["glk-cv"]["nll_start"]
    assert params.fit["protocol"]["duration_s"] == 8.0
    res_dir = tmp_path / "bench"
    assert bench_cli.main(["--duration", "8", "--interval", "1", "--models", "cv,glk-cv,ls-cv",
                           "--params", str(out), "--no-plots", "--quiet",
                           "--out", str(res_dir)]) == 0
    doc = json.loads((res_dir / "results.json").read_text())
    assert doc["params"]["path"] == str(out)
    assert set(doc["params"]["models"]) == {"cv", "glk-cv"}  # ls-cv kept its defaults
    # the bench scores the fitted glk-cv at the NLL the fit reported
    assert doc["models"]["glk-cv"]["nll"] == pytest.approx(
        params.fit["models"]["glk-cv"]["nll"], rel=1e-9)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--start", "sigma=1"], "NAME=VALUE"),
        (["--start", "sigma_cv2=-1"], "> 0"),
        (["--models", "glk-idm,nope"], "unknown model"),
        (["--max-evals", "0"], "max-evals"),
    ],
    ids=["bad-name", "negative", "unknown", "no-evals"],
)
def test_glk_fit_usage_errors(argv, message, capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        fit_cli.main([*argv, "--out", str(tmp_path / "p.json")])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_glk_bench_refuses_a_bad_params_file(tmp_path, capsys):
    bad = tmp_path / "p.json"
    bad.write_text(json.dumps(_doc(**{"glk-cv": {"sigma_ls2": 0}})))
    with pytest.raises(SystemExit):
        bench_cli.main(["--params", str(bad), "--out", str(tmp_path / "o")])
    assert "models.glk-cv.sigma_ls2" in capsys.readouterr().err


def test_only_the_glk_blends_report_a_gain(fit_stacked):
    assert fit_model("ls-cv", fit_stacked, SHORT, max_evals=2).gain is None  # K = I
    assert fit_model("cv", fit_stacked, SHORT, max_evals=2).gain is None
    assert fit_model("glk-cv-mm", fit_stacked, SHORT, max_evals=2).gain is not None
