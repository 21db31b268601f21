"""glk-bench calibration: coverage of the mode's ellipses and of the mixture's HDR."""

from __future__ import annotations

import numpy as np
import pytest
from test_bench import ExactCV, TwoModes, _recording, _track

from glk_env.bench import Protocol, drop_first_seconds, evaluate_recording
from glk_env.bench.report import results_markdown
from glk_env.metrics.calibration import coverage, ellipse_level, mixture_hdr_level
from glk_env.predictors.base import Prediction
from glk_env.scene import Scene


class NoisyCV(ExactCV):
    """CV whose mean is off by a draw of N(0, I) per (agent, issue time, step), cov I: the
    truth (exact CV) is then a draw from the predicted Gaussian (calibrated by construction)."""

    name = "test-noisy"

    def predict(self, scene: Scene, horizon_s: float, dt: float) -> Prediction:
        p = super().predict(scene, horizon_s, dt)
        rng = np.random.default_rng(round(scene.time * 10))
        mean = p.mean.copy()
        mean[..., :2] += rng.standard_normal(mean[..., :2].shape)
        cov = np.zeros_like(p.cov)
        cov[..., [0, 1, 2, 3], [0, 1, 2, 3]] = 1.0
        return Prediction(p.ids, p.times, mean, cov, p.prob, p.valid, p.lane, self.name)


@pytest.fixture(scope="module")
def many() -> object:
    tracks = [_track(i, 0, 60, "straight") for i in range(12)]
    return _recording(*tracks)


def test_a_calibrated_model_covers_68_and_95_percent(many):
    res = evaluate_recording(many, [NoisyCV()], Protocol())
    cov = res.record["models"]["test-noisy"]["coverage"]
    assert cov["horizons_s"] == [1.0, 3.0, 6.0]
    assert "mixture_68" not in cov  # unimodal: the mode's ellipse only
    n = res.agent.size  # 12 agents x 109 instants
    for p in (0.68, 0.95):
        values = cov[f"mode_{100 * p:g}"]
        assert len(values) == 3
        # binomial standard error sqrt(p (1 - p) / n), 5 of them (the floor is negligible)
        assert np.all(np.abs(np.asarray(values) - p) < 5 * np.sqrt(p * (1 - p) / n))


def test_levels_are_the_metric_on_the_bench_predictions(many):
    proto = Protocol(duration_s=3.0)
    res = evaluate_recording(many, [ExactCV(), TwoModes()], proto)
    scene = many.scene_at(1.0, history_s=proto.history_s)
    pred = TwoModes().predict(scene, proto.horizon_s, proto.predict_dt)
    h = np.array([9, 29, 59])  # 1, 3 and 6 s at 0.1 s steps
    truth, _ = many.positions_at(scene.ids, 1.0 + np.array([1.0, 3.0, 6.0]))
    rows = np.flatnonzero(np.isclose(res.t0, 1.0))
    order = np.argsort(res.agent[rows])
    # most probable mode = mode 1 (p = 0.7)
    want = ellipse_level(pred.xy[:, 1, h], pred.position_cov[:, 1, h], truth)
    np.testing.assert_allclose(res.models["test-mm"].mode_level[rows][order], want, rtol=1e-12)
    want_mix = mixture_hdr_level(pred.xy[:, :, h], pred.position_cov[:, :, h], truth, pred.prob,
                                 samples=proto.hdr_samples, seed=proto.hdr_seed)
    np.testing.assert_allclose(res.models["test-mm"].mixture_level[rows][order], want_mix,
                               rtol=1e-12)
    summary = res.record["models"]["test-mm"]["coverage"]
    for kind in ("mode", "mixture"):
        levels = getattr(res.models["test-mm"], f"{kind}_level")
        assert summary[f"{kind}_95"] == [coverage(levels[:, j], 0.95) for j in range(3)]
    # the exact CV mode is always inside; the 5 m-off mode with its small covariance is not
    assert res.record["models"]["test-cv"]["coverage"]["mode_68"] == [1.0, 1.0, 1.0]
    assert summary["mode_95"][0] == 0.0
    # the mixture holds the exact mode: at 6 s (variance 6 m^2) the truth is well inside
    assert summary["mixture_95"][2] == 1.0
    md = results_markdown([res])
    assert "| test-mm | mixture |" in md and "95 % @ 3 s" in md


def test_coverage_options_and_their_checks(many):
    proto = Protocol(horizon_s=3.0, duration_s=2.0, coverage_horizons_s=(0.5, 3.0, 6.0),
                     coverage_levels=(0.5,))
    res = evaluate_recording(many, [ExactCV()], proto)
    cov = res.record["models"]["test-cv"]["coverage"]
    assert cov["horizons_s"] == [0.5, 3.0]  # 6 s is beyond the horizon
    assert set(cov) == {"horizons_s", "mode_50"}
    assert res.record["protocol"]["coverage_levels"] == [0.5]
    assert res.models["test-cv"].mode_level.shape == (res.agent.size, 2)
    for kwargs, match in (({"coverage_horizons_s": (1.2,)}, "coverage_horizons_s"),
                          ({"coverage_levels": (1.0,)}, "coverage_levels"),
                          ({"hdr_samples": 0}, "hdr_samples")):
        with pytest.raises(ValueError, match=match):
            Protocol(**kwargs).validate()


def test_drop_first_seconds_keeps_the_levels_aligned():
    rec = _recording(_track(0, 0, 20, "circle"), _track(1, 3, 20, "straight"))
    full = evaluate_recording(rec, [NoisyCV(), TwoModes()], Protocol())
    direct = evaluate_recording(rec, [NoisyCV(), TwoModes()], Protocol(ignore_first_s=2.0))
    view = drop_first_seconds(full, rec, 2.0)
    for name in direct.models:
        np.testing.assert_array_equal(view.models[name].mixture_level,
                                      direct.models[name].mixture_level)
        assert view.record["models"][name]["coverage"] == \
            direct.record["models"][name]["coverage"]
