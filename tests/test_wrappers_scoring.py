"""OnlineScorer on synthetic scenes: exact zeros, a hand-computed turn, incomplete counting."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import ExactCV

from glk_env.metrics.online import OnlineScorer, interpolate_track
from glk_env.predictors.base import Prediction
from glk_env.scene import Scene


class _CV(ExactCV):
    label = "cv"


class _Count(_CV):
    def __init__(self) -> None:
        self.seen = 0

    def observe(self, scene: Scene) -> None:
        self.seen += 1


def _scene(t: float, ids, pos, vel) -> Scene:
    return Scene.create(np.asarray(pos, float), np.asarray(vel, float), ids=np.asarray(ids),
                        time=t)


def test_interpolate_track_linear_between_grid_points():
    times = np.array([0.5, 1.0])
    start = np.array([[0.0, 0.0]])
    values = np.array([[[1.0, 2.0], [3.0, 6.0]]])
    np.testing.assert_allclose(interpolate_track(times, start, values, 0.25), [[0.5, 1.0]])
    np.testing.assert_allclose(interpolate_track(times, start, values, 0.75), [[2.0, 4.0]])
    np.testing.assert_allclose(interpolate_track(times, start, values, 1.0), [[3.0, 6.0]])


def test_ade_is_zero_when_truth_follows_cv():
    scorer = OnlineScorer({"cv": _CV()}, horizon_s=2.0, dt=0.1, horizons_s=(1.0, 2.0))
    vel = np.array([[10.0, 0.0], [3.0, -4.0], [0.0, 0.0]])
    pos0 = np.array([[0.0, 0.0], [5.0, 5.0], [-3.0, 1.0]])
    step = 0.5  # env steps do not fall on every grid point; all fall on the 0.1 s grid
    out = None
    for k in range(9):
        t = k * step
        out = scorer.step(_scene(t, [7, 3, 11], pos0 + t * vel, vel))
    # issued at 0 .. 2.0 s complete (5 issues x 3 agents); later ones pending
    assert out["cv"]["complete"] == 15
    assert out["cv"]["incomplete"] == 0
    assert out["cv"]["ade"] == pytest.approx(0.0, abs=1e-12)
    assert out["cv"]["fde"] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(out["cv"]["horizon_errors"], 0.0, atol=1e-12)
    summary = scorer.summary()
    assert summary["cv"]["miss_rate"] == 0.0
    # NLL of an exact mean: log(2 pi) + 0.5 log det(S), S = (t + 0.01) I, averaged over
    # the evaluation points t = 0.5, 1.0, 1.5, 2.0
    ts = np.array([0.5, 1.0, 1.5, 2.0])
    expected = np.mean(np.log(2 * np.pi) + np.log(ts + 1e-2))
    assert summary["cv"]["nll"] == pytest.approx(expected, rel=1e-9)
    assert summary["cv"]["incomplete"] == 3 * 4  # pending at 2.5 .. 4.0 s


def test_constant_turn_matches_hand_computation():
    # truth: uniform circular motion, radius r, speed v, starting at (0, 0) heading +x
    r, v = 20.0, 10.0
    w = v / r

    def truth(t):
        return np.array([[r * np.sin(w * t), r * (1 - np.cos(w * t))]])

    def vel(t):
        return np.array([[v * np.cos(w * t), v * np.sin(w * t)]])

    scorer = OnlineScorer({"cv": _CV()}, horizon_s=3.0, dt=0.5, horizons_s=(1.0, 3.0),
                          every=100)
    for k in range(4):  # one issue at t=0, truth at 1, 2, 3 s
        scorer.step(_scene(float(k), [0], truth(k), vel(k)))
    out = scorer.summary()["cv"]
    errs = [np.hypot(*(truth(t)[0] - np.array([v * t, 0.0]))) for t in (1.0, 2.0, 3.0)]
    assert out["complete"] == 1
    assert out["ade"] == pytest.approx(np.mean(errs), rel=1e-12)
    assert out["fde"] == pytest.approx(errs[-1], rel=1e-12)
    np.testing.assert_allclose(out["horizon_errors"], [errs[0], errs[2]], rtol=1e-12)
    assert out["miss_rate"] == (1.0 if errs[-1] > 2.0 else 0.0)
    assert errs[-1] > 2.0  # the case is not trivial
    s2 = 3.0 * np.array([1.0, 2.0, 3.0]) / 3.0 + 1e-2  # cov t, interpolated on a 0.5 s grid
    nll = np.mean(np.log(2 * np.pi) + np.log(s2) + 0.5 * np.square(errs) / s2)
    assert out["nll"] == pytest.approx(nll, rel=1e-9)


def test_off_grid_observation_interpolates():
    # grid 1 s, observation at 0.5 s: prediction interpolated between start and t = 1
    scorer = OnlineScorer({"cv": _CV()}, horizon_s=1.0, dt=1.0, every=100)
    scorer.step(_scene(0.0, [0], [[0.0, 0.0]], [[2.0, 0.0]]))
    scorer.step(_scene(0.5, [0], [[1.0, 0.5]], [[2.0, 0.0]]))
    scorer.step(_scene(1.0, [0], [[2.0, 2.0]], [[2.0, 0.0]]))
    out = scorer.summary()["cv"]
    assert out["ade"] == pytest.approx((0.5 + 2.0) / 2)
    assert out["fde"] == pytest.approx(2.0)


def test_vanished_vehicles_are_incomplete():
    scorer = OnlineScorer({"cv": _CV()}, horizon_s=2.0, dt=1.0, every=100)
    vel = [[1.0, 0.0], [1.0, 0.0], [1.0, 0.0]]
    scorer.step(_scene(0.0, [1, 2, 3], [[0, 0], [0, 5], [0, 10]], vel))
    scorer.step(_scene(1.0, [1, 3], [[1, 0], [1, 10]], [[1.0, 0.0]] * 2))  # 2 vanished
    out = scorer.step(_scene(2.0, [3, 1, 9], [[2, 10], [2, 0], [0, 0]], [[1.0, 0.0]] * 3))
    assert out["cv"]["complete"] == 2
    assert out["cv"]["incomplete"] == 1
    assert out["cv"]["ade"] == pytest.approx(0.0)


def test_agent_absent_then_back_is_still_incomplete():
    scorer = OnlineScorer({"cv": _CV()}, horizon_s=2.0, dt=1.0, every=100)
    scorer.step(_scene(0.0, [1], [[0, 0]], [[1.0, 0.0]]))
    scorer.step(Scene.empty(time=1.0))
    out = scorer.step(_scene(2.0, [1], [[2, 0]], [[1.0, 0.0]]))
    assert (out["cv"]["complete"], out["cv"]["incomplete"]) == (0, 1)
    assert out["cv"]["ade"] is None


def test_horizon_passed_between_steps_finalises_on_next_step():
    scorer = OnlineScorer({"cv": _CV()}, horizon_s=1.5, dt=0.5, every=100)
    scorer.step(_scene(0.0, [0], [[0, 0]], [[1.0, 0.0]]))
    scorer.step(_scene(1.0, [0], [[1, 1]], [[1.0, 0.0]]))
    out = scorer.step(_scene(2.0, [0], [[2, 0]], [[1.0, 0.0]]))  # 2.0 > 1.5: not evaluated
    assert out["cv"]["complete"] == 1
    assert out["cv"]["fde"] == pytest.approx(1.0)  # last point at or before the horizon: 1 s


def test_empty_scenes_stay_finite_and_observe_is_fed():
    model = _Count()
    scorer = OnlineScorer({"a": model}, horizon_s=1.0, dt=0.5)
    for k in range(3):
        out = scorer.step(Scene.empty(time=float(k)))
    assert model.seen == 3
    assert out["a"]["complete"] == 0 and out["a"]["pending"] == 0
    assert scorer.summary()["a"]["nll"] is None


def test_multimodal_takes_min_over_modes():
    class _TwoModes(_CV):
        def predict(self, scene, horizon_s, dt):
            p = _CV.predict(self, scene, horizon_s, dt)
            wrong = p.mean.copy()
            wrong[..., 1] += 5.0  # second mode 5 m off laterally
            mean = np.concatenate([wrong, p.mean], axis=1)
            cov = np.concatenate([p.cov, p.cov], axis=1)
            n = scene.num_agents
            return Prediction(p.ids, p.times, mean, cov, np.full((n, 2), 0.5),
                              np.ones((n, 2), bool), np.full((n, 2), -1), "mm")

    scorer = OnlineScorer({"mm": _TwoModes()}, horizon_s=1.0, dt=0.5, every=100)
    scorer.step(_scene(0.0, [0], [[0, 0]], [[1.0, 0.0]]))
    scorer.step(_scene(1.0, [0], [[1, 0]], [[1.0, 0.0]]))
    out = scorer.summary()["mm"]
    assert out["ade"] == pytest.approx(0.0) and out["fde"] == pytest.approx(0.0)
    s2 = 1.0 + 1e-2
    # mixture: 0.5 N(0) + 0.5 N(5 m off)
    dens = 0.5 / (2 * np.pi * s2) * (1 + np.exp(-0.5 * 25.0 / s2))
    assert out["nll"] == pytest.approx(-np.log(dens), rel=1e-9)


@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        ({"horizon_s": 0.0}, "horizon_s"),
        ({"horizon_s": 1.0, "dt": 2.0}, "dt"),
        ({"horizon_s": 1.0, "horizons_s": (0.5, 0.5)}, "horizons_s"),
        ({"horizon_s": 1.0, "horizons_s": (2.0,)}, "horizons_s"),
        ({"horizon_s": 1.0, "every": 0}, "every"),
        ({"horizon_s": 1.0, "miss_threshold_m": -1.0}, "miss_threshold_m"),
    ],
)
def test_bad_arguments_are_named(kwargs, word):
    with pytest.raises(ValueError, match=word):
        OnlineScorer({"cv": _CV()}, **kwargs)


def test_unknown_model_name_lists_available():
    with pytest.raises(ValueError, match="available"):
        OnlineScorer(["no-such-model"], horizon_s=1.0)


def test_points_horizons_and_prediction_errors_on_an_accelerating_car():
    """x = t^2 (a = 2 m/s^2, v0 = 0): CV issued at 0 s stays at 0, error tau^2 at offset tau."""
    hz = (0.5, 1.0)

    def run(points: str) -> OnlineScorer:
        scorer = OnlineScorer({"cv": _CV()}, horizon_s=1.0, dt=0.1, horizons_s=hz, every=100,
                              points=points)
        for k in range(11):
            t = 0.1 * k
            scorer.step(_scene(t, [4], [[t * t, 0.0]], [[2.0 * t, 0.0]]))
        return scorer

    steps, horizons = run("steps"), run("horizons")
    tau = 0.1 * np.arange(1, 11)
    s_steps, s_hz = steps.summary()["cv"], horizons.summary()["cv"]
    assert s_steps["ade"] == pytest.approx(np.mean(tau**2))  # 0.385 over 10 points
    assert s_hz["ade"] == pytest.approx((0.25 + 1.0) / 2)  # over the 2 horizons
    assert s_steps["fde"] == s_hz["fde"] == pytest.approx(1.0)
    np.testing.assert_allclose(s_hz["horizon_errors"], [0.25, 1.0])

    def nll(t: float, d: float) -> float:  # -log N(d; 0, (t + 0.01) I) in 2-D
        s = t + 1e-2
        return d * d / (2 * s) + np.log(2 * np.pi * s)

    assert s_hz["nll"] == pytest.approx((nll(0.5, 0.25) + nll(1.0, 1.0)) / 2)
    assert s_steps["nll"] == pytest.approx(np.mean([nll(t, t * t) for t in tau]))
    per = horizons.prediction_errors("cv")
    assert per["ids"].tolist() == [4] and per["t_issue"].tolist() == [0.0]
    np.testing.assert_allclose(per["ade"], [0.625])
    np.testing.assert_allclose(per["fde"], [1.0])
    np.testing.assert_allclose(per["horizon_errors"], [[0.25, 1.0]])
    np.testing.assert_allclose(per["nll"], [s_hz["nll"]])
    horizons.reset()
    assert horizons.prediction_errors("cv")["ade"].shape == (0,)
    assert horizons.prediction_errors("cv")["horizon_errors"].shape == (0, 2)
    with pytest.raises(ValueError, match="unknown model"):
        horizons.prediction_errors("nope")
    with pytest.raises(ValueError, match="points"):
        OnlineScorer({"cv": _CV()}, horizon_s=1.0, points="every")


def test_old_import_paths_are_the_same_scorer():
    import glk_env.wrappers
    import glk_env.wrappers.scoring

    assert glk_env.wrappers.OnlineScorer is OnlineScorer
    assert glk_env.wrappers.scoring.OnlineScorer is OnlineScorer
    assert glk_env.wrappers.scoring.interpolate_track is interpolate_track
