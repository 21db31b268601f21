"""Smoke test of experiments/calibration_cross.py (a short window, two evaluations per fit)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from test_experiments import _script

from glk_env.predictors.param_file import load_params


def test_calibration_cross_smoke(tmp_path: Path):
    module = _script("calibration_cross")
    out = tmp_path / "res"
    assert module.main(["--duration", "4", "--max-evals", "2", "--components", "scalar",
                        "--out", str(out)]) == 0
    doc = json.loads((out / "calibration_cross.json").read_text())
    sets = {r["set"] for r in doc["rows"]}
    assert sets == {"hand-set", "defaults"} | {
        f"fit-{rec}-scalar-{obj}{shared}" for rec in ("synthetic", "av2")
        for obj in ("nll", "ade-scale") for shared in ("", "-shared")}
    for row in doc["rows"]:
        fitted_on = None if row["set"] in ("defaults", "hand-set") else row["set"].split("-")[1]
        assert row["held_out"] == (fitted_on is not None and fitted_on != row["scored_on"])
        glk, ls = row["scores"]["glk-cv"], row["scores"]["ls-cv"]
        assert row["verdict"]["glk_ade_le_ls_ade"] == (glk["ade"] <= ls["ade"])
        assert row["verdict"]["glk_minus_ls_ade"] == pytest.approx(glk["ade"] - ls["ade"])
        assert row["verdict"]["coverage_95_3s_in_90_98"] == (0.9 <= glk["mode_95_3s"] <= 0.98)
        assert "mixture_95_3s" in row["scores"]["glk-cv-mm"]
        fb = row["fallback"]
        assert 0.0 <= fb["fallback_share"] <= 1.0
        if fb["fallback_share"] == 0.0:  # every row on a lane: the lane rows are all rows
            assert fb["fallback_95_3s"] is None
            assert fb["lane_95_3s"] == pytest.approx(glk["mode_95_3s"], abs=1e-12)
    params = load_params(out / "params_fit-av2-scalar-nll.json")
    assert params.models["glk-cv-mm"] == params.models["glk-cv"]
    assert params.fit["objective"] == "nll" and params.fit["fallback"] == "separate"
    assert params.models["glk-cv"]["sigma_fallback2"] > 0
    assert params.fit["models"]["glk-cv"]["fallback"]["fitted_on"] in (
        "fallback rows", "all rows (cv)")
    shared = load_params(out / "params_fit-av2-scalar-nll-shared.json")
    assert "sigma_fallback2" not in shared.models["glk-cv"]
    assert shared.fit["fallback"] == "shared"
    assert params.fit["models"]["glk-cv"]["nll"] <= params.fit["models"]["glk-cv"]["nll_start"]
    split = load_params(out / "params_fit-av2-scalar-ade-scale.json")
    assert split.fit["objective"] == "ade-scale"
    assert split.fit["models"]["glk-cv"]["scale"] > 0
    md = (out / "calibration_cross.md").read_text()
    assert "| fit-av2-scalar-nll | synthetic | yes |" in md
    assert "| fit-av2-scalar-ade-scale | synthetic | yes |" in md


def test_calibration_cross_refuses_bad_arguments(tmp_path, capsys):
    module = _script("calibration_cross")
    with pytest.raises(SystemExit) as exc:
        module.main(["--duration", "0", "--out", str(tmp_path / "out")])
    assert exc.value.code == 2 and "--duration must be > 0 s" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
