"""Smoke tests of the experiment scripts (short runs; the full runs live in experiments/)."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def _script(name: str) -> ModuleType:
    path = REPO / "experiments" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"_experiment_{name}", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def online_scoring() -> ModuleType:
    pytest.importorskip("highway_env")
    return _script("online_scoring")


def test_online_scoring_smoke(online_scoring: ModuleType, tmp_path: Path):
    """One 8 s highway-fast-v0 episode, two models: tables, JSON and plots are written and the
    pooled per-prediction numbers agree with the scorer's own summary."""
    models = ["cv", "glk-cv"]
    run = online_scoring.run_episodes("highway-fast-v0", 1, seed=3, ego="idm", models=models,
                                      max_steps=80)
    (episode,) = run["episodes"]
    assert episode["steps"] == 80
    table = online_scoring.pooled(run, models)
    for m in models:
        summary = episode["summary"][m]
        row = table[m]
        # issues at 0, 0.5, .., 2.0 s can reach 6 s within 8 s: some complete, later pending
        assert row["n"] == summary["complete"] > 0 and row["incomplete"] > 0
        assert row["ade"] == pytest.approx(summary["ade"])
        assert row["fde"] == pytest.approx(summary["fde"])
        assert row["nll"] == pytest.approx(summary["nll"])
        assert row["miss_rate"] == pytest.approx(summary["miss_rate"])
        assert row["ade"] > 0 and row["fde"] > 0
        assert np.all(np.isfinite(run["errors"][m]["ade"]))

    out = tmp_path / "res"
    rc = online_scoring.main(["--env", "highway-fast-v0", "--episodes", "1", "--models",
                              *models, "--max-steps", "70", "--out", str(out)])
    assert rc == 0
    md = (out / "online_scoring.md").read_text()
    assert "## highway-fast-v0" in md and "| glk-cv |" in md and "| cv |" in md
    doc = json.loads((out / "online_scoring.json").read_text())
    assert doc["envs"]["highway-fast-v0"]["table"]["cv"]["n"] > 0
    for key in ("ade", "fde"):
        png = out / f"online_scoring_highway_fast_v0_{key}.png"
        assert png.is_file() and png.stat().st_size > 1000


@pytest.mark.parametrize(
    ("script", "argv", "message"),
    [
        ("paper_tables", ["--av2", "nope.parquet"], "--av2 nope.parquet: file not found"),
        ("paper_tables", ["--models", "foo"], "--models: unknown ['foo']"),
        ("glk_sensitivity", ["--duration", "0"], "--duration must be > 0 s, got 0.0"),
        ("online_scoring", ["--env", "foo-v0"], "--env: unknown env id(s) ['foo-v0']"),
        ("online_scoring", ["--models", "foo"], "--models: unknown ['foo']"),
        ("idm_options", ["--models", "glk-cv"], "--models must name IDM models"),
        ("idm_options", ["--duration", "0"], "--duration must be > 0 s, got 0.0"),
        ("route_cues", ["--duration", "0"], "--duration must be > 0 s, got 0.0"),
    ],
)
def test_scripts_refuse_bad_arguments_by_name(script, argv, message, tmp_path, capsys):
    module = _script(script)
    with pytest.raises(SystemExit) as exc:
        module.main([*argv, "--out", str(tmp_path / "out")])
    assert exc.value.code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_learned_ood_smoke(tmp_path: Path):
    """One control epoch, 3 s scored, CV beside: both tables and the control model written."""
    pytest.importorskip("torch")
    script = _script("learned_ood")
    out = tmp_path / "ood"
    assert script.main(["--epochs", "1", "--duration", "3", "--baselines", "cv",
                        "--out", str(out)]) == 0
    doc = json.loads((out / "learned_ood.json").read_text())
    assert set(doc["av2"]["models"]) == {"learned-synth", "cv"}
    assert set(doc["control"]["models"]) == {"learned-timesplit", "learned-synth", "cv"}
    assert doc["control"]["protocol"]["start_s"] == pytest.approx(doc["info"]["t_split"])
    for part in ("av2", "control"):
        assert doc[part]["protocol"]["history_s"] == 3.5
        assert all(m["n_predictions"] > 0 for m in doc[part]["models"].values())
        assert (out / part / "results.md").is_file()
    assert (out / "control" / "timesplit.pt").is_file()
    assert "| learned-synth |" in (out / "learned_ood.md").read_text()


def test_idm_options_builds_every_option_set() -> None:
    """Each IDM model runs once per option set, with the options set explicitly (so a change of
    defaults cannot silently turn two rows into one), next to the CV references."""
    module = _script("idm_options")
    instances, label = module._instances(["glk-idm"])
    by_name = {p.name or type(p).__name__: p for p in instances}
    assert len(by_name) == len(instances) == len(module.REFERENCES) + len(module.OPTION_SETS)
    for opt, params in module.OPTION_SETS.items():
        p = by_name[f"glk-idm | {opt}"]
        assert label[p.name] == ("glk-idm", opt)
        assert p.min_observations == params["min_observations"]
        assert p.clip_desired_gap == params["clip_desired_gap"]
        assert p.filter.clip_desired_gap == params["clip_desired_gap"]


def test_route_cues_builds_every_option_set(tmp_path: Path) -> None:
    """Every model once per route option (set explicitly), ls-cv-mm once per cue set too; a
    1 s run writes the table with both recordings' columns."""
    module = _script("route_cues")
    instances, label = module._instances()
    assert len(instances) == len(module.MODELS) * len(module.OPTION_SETS) + len(module.CUE_SETS)
    for p in instances:
        model, opt = label[p.name]
        if opt in module.OPTION_SETS:
            assert p.route_model == module.OPTION_SETS[opt]["route_model"]
        else:
            assert model == "ls-cv-mm" and p.route_cues == module.CUE_SETS[opt]["route_cues"]
    assert module.main(["--duration", "1", "--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "route_cues.json").read_text())
    assert "synthetic" in doc and len(doc["synthetic"]) == len(instances)
    assert "| ls-cv-mm | equal (before) |" in (tmp_path / "route_cues.md").read_text()
