"""glk-bench: protocol on hand-made recordings (exact CV, hand counts), reports, CLI end to end."""

from __future__ import annotations

import gzip
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import AV2_SCENARIO
from hypothesis import given, settings
from hypothesis import strategies as st

from glk_env.bench import (
    BenchResult,
    Protocol,
    drop_first_seconds,
    evaluate_recording,
    is_stateful,
    resolve_models,
)
from glk_env.bench.protocol import show_progress
from glk_env.data.recording import Recording
from glk_env.geometry import LaneMap
from glk_env.predictors.base import Prediction, Predictor, time_grid
from glk_env.scene import Scene

FPS = 10.0


class ExactCV(Predictor):
    """Constant velocity with a growing isotropic covariance (test-only)."""

    name = "test-cv"

    def predict(self, scene: Scene, horizon_s: float, dt: float) -> Prediction:
        times = time_grid(horizon_s, dt)
        n, t = scene.num_agents, times.size
        mean = np.zeros((n, 1, t, 4))
        mean[:, 0, :, :2] = scene.position[:, None] + scene.velocity[:, None] * times[:, None]
        mean[:, 0, :, 2:] = scene.velocity[:, None]
        cov = np.zeros((n, 1, t, 4, 4))
        cov[..., [0, 1, 2, 3], [0, 1, 2, 3]] = times[None, None, :, None]
        return Prediction(scene.ids, times, mean, cov, np.ones((n, 1)), np.ones((n, 1), bool),
                          np.full((n, 1), -1), self.name)


class TwoModes(ExactCV):
    """Mode 0 exact (p = 0.3), mode 1 offset laterally by 5 m (p = 0.7)."""

    name = "test-mm"

    def predict(self, scene: Scene, horizon_s: float, dt: float) -> Prediction:
        p = super().predict(scene, horizon_s, dt)
        mean = np.concatenate([p.mean, p.mean], axis=1)
        mean[:, 1, :, 1] += 5.0
        n = scene.num_agents
        return Prediction(p.ids, p.times, mean, np.concatenate([p.cov, p.cov], axis=1),
                          np.tile([0.3, 0.7], (n, 1)), np.ones((n, 2), bool),
                          np.full((n, 2), -1), self.name)


class Recorder(ExactCV):
    """A stateful predictor that checks it saw the scene it is asked to predict."""

    name = "test-stateful"

    def __init__(self) -> None:
        self.seen: list[float] = []
        self.resets = 0

    def reset(self) -> None:
        self.seen = []
        self.resets += 1

    def observe(self, scene: Scene) -> None:
        assert not self.seen or scene.time > self.seen[-1]
        self.seen.append(scene.time)

    def predict(self, scene: Scene, horizon_s: float, dt: float) -> Prediction:
        assert self.seen and math.isclose(self.seen[-1], scene.time)
        return super().predict(scene, horizon_s, dt)


def _track(agent: int, t0: float, t1: float, kind: str) -> dict[str, np.ndarray]:
    frames = np.arange(round(t0 * FPS), round(t1 * FPS) + 1)
    t = frames / FPS
    if kind == "straight":  # 10 m/s along +x on y = 3.5 * agent
        x, y = 10.0 * t, np.full(t.shape, 3.5 * agent)
        vx, vy = np.full(t.shape, 10.0), np.zeros(t.shape)
    elif kind == "diagonal":
        x, y = 2.0 * t, 2.0 * t + 50.0
        vx, vy = np.full(t.shape, 2.0), np.full(t.shape, 2.0)
    else:  # circle of radius 20 m at 5 m/s, counter-clockwise
        w = 5.0 / 20.0
        x, y = 20.0 * np.cos(w * t) + 200.0, 20.0 * np.sin(w * t)
        vx, vy = -5.0 * np.sin(w * t), 5.0 * np.cos(w * t)
    return {"frame": frames, "agent": np.full(frames.shape, agent), "x": x, "y": y, "vx": vx,
            "vy": vy}


def _recording(*tracks: dict[str, np.ndarray], types: list[str] | None = None) -> Recording:
    cols = {k: np.concatenate([tr[k] for tr in tracks]) for k in tracks[0]}
    agent_type = None
    if types is not None:
        agent_type = np.concatenate(
            [np.full(tr["frame"].shape, ty) for tr, ty in zip(tracks, types, strict=True)])
    lanes = LaneMap.from_polylines([[(-10.0, 0.0), (400.0, 0.0)], [(-10.0, 3.5), (400.0, 3.5)]])
    return Recording.from_columns("hand", FPS, agent_type=agent_type, lanes=lanes, **cols)


@pytest.fixture(scope="module")
def straight() -> Recording:
    # agent 0 on [0, 20] s, agent 1 on [5, 20] s, agent 2 on [0, 4] s (never a complete future)
    return _recording(_track(0, 0, 20, "straight"), _track(1, 5, 20, "straight"),
                      _track(2, 0, 4, "straight"))


@pytest.mark.parametrize(
    ("ignore_first", "expected"),
    # issue instants 0, 0.5, ..., 14 (t0 + 6 <= 20); agent 1 from 5 s; agent 2 never; the
    # default 0.5 s of history drops t0 = 0 (agent 0) and t0 = 5 (agent 1)
    [(0.0, 29 + 19), (None, 28 + 18), (2.0, 25 + 15), (5.0, 19 + 9)],
    ids=["no-history", "table1", "ignore-2s", "ignore-5s"],
)
def test_exact_cv_scores_zero_and_counts_match_hand_count(straight, ignore_first, expected):
    protocol = Protocol() if ignore_first is None else Protocol(ignore_first_s=ignore_first,
                                                                 min_history_s=0.0)
    ignore_first = protocol.ignore_first_s
    res = evaluate_recording(straight, [ExactCV()], protocol)
    m = res.record["models"]["test-cv"]
    assert m["n_predictions"] == expected == res.agent.size
    assert m["ade"] == pytest.approx(0.0, abs=1e-9)
    assert m["fde"] == pytest.approx(0.0, abs=1e-9)
    assert len(m["ade_per_horizon"]) == 12
    assert np.isfinite(m["nll"])
    assert res.record["n_issue_times"] == 29
    assert res.record["protocol"]["ignore_first_s"] == ignore_first
    first = np.where(res.agent == 1, 5.0, 0.0)
    assert np.all(res.t0 - first >= ignore_first - 1e-9)


@settings(max_examples=25, deadline=None)
@given(
    spans=st.lists(st.tuples(st.integers(0, 150), st.integers(0, 150)), min_size=1, max_size=4),
    ignore_tenths=st.integers(0, 30),
    duration=st.sampled_from([3.0, 7.5, 100.0]),
    history=st.sampled_from([0.0, 0.5, 1.2]),
)
def test_prediction_count_matches_the_closed_form(spans, ignore_tenths, duration, history):
    # agent i lives on [a, b] (tenths of a second); it is scored at t0 = 0.5 k when
    # t0 >= a + ignore, t0 >= a + min history, t0 + 6 <= b, t0 < start + duration;
    # start = first frame of all.
    tracks = [_track(i, min(a, b) / 10, max(a, b) / 10, "straight")
              for i, (a, b) in enumerate(spans)]
    rec = _recording(*tracks)
    ignore = ignore_tenths / 10
    start = rec.start_time
    expected = 0
    for a, b in spans:
        lo, hi = min(a, b) / 10, max(a, b) / 10
        for k in range(400):
            t0 = start + 0.5 * k
            if t0 >= lo - 1e-9 and t0 >= lo + max(ignore, history) - 1e-9 \
                    and t0 + 6 <= hi + 1e-9 and t0 < start + duration - 1e-9:
                expected += 1
    res = evaluate_recording(rec, [ExactCV()], Protocol(
        ignore_first_s=ignore, duration_s=duration, min_history_s=history))
    assert res.record["models"]["test-cv"]["n_predictions"] == expected
    assert np.nanmax(np.abs(res.models["test-cv"].errors), initial=0.0) < 1e-9


def test_duration_and_interval_limit_issue_instants(straight):
    # window [0, 3) with interval 1 s: t0 = 0, 1, 2 for agent 0 only
    res = evaluate_recording(straight, [ExactCV()], Protocol(duration_s=3.0, interval_s=1.0,
                                                             min_history_s=0.0))
    assert sorted(res.t0.tolist()) == [0.0, 1.0, 2.0] and set(res.agent.tolist()) == {0}
    # agent 0 on a frame grid: errors at 0.5 s steps with predict_dt 0.25 still exact
    res = evaluate_recording(straight, [ExactCV()], Protocol(duration_s=3.0, predict_dt=0.25))
    assert res.models["test-cv"].errors.shape == (5, 12)  # t0 = 0.5 .. 2.5 (0.5 s history)


def test_agent_types_filter(straight):
    rec = _recording(_track(0, 0, 20, "straight"), _track(1, 0, 20, "diagonal"),
                     types=["vehicle", "pedestrian"])
    res = evaluate_recording(rec, [ExactCV()], Protocol(duration_s=5.0))
    assert set(res.agent.tolist()) == {0}
    res = evaluate_recording(rec, [ExactCV()], Protocol(duration_s=5.0, agent_types=None))
    assert set(res.agent.tolist()) == {0, 1}


def test_circle_cv_has_growing_error_and_fde_above_ade():
    rec = _recording(_track(0, 0, 30, "circle"))
    res = evaluate_recording(rec, [ExactCV()], Protocol())
    m = res.record["models"]["test-cv"]
    # CV along the tangent of a circle of radius R at speed v: chord error grows with time;
    # at t = 6 s the CV point is at distance sqrt(R^2 + (v t)^2) - R from ... the circle's point
    w, r, v, t = 0.25, 20.0, 5.0, 6.0
    truth = r * np.array([np.cos(w * t), np.sin(w * t)])
    cv = np.array([r, v * t])  # from angle 0
    assert m["fde"] == pytest.approx(np.linalg.norm(cv - truth), rel=1e-6)
    assert m["fde"] > m["ade"] > 0
    assert np.all(np.diff(m["ade_per_horizon"]) > 0)


def test_multimodal_fields(straight):
    res = evaluate_recording(straight, [TwoModes()], Protocol(duration_s=5.0))
    m = res.record["models"]["test-mm"]
    assert m["num_modes"] == 2
    assert m["ade"] == pytest.approx(5.0)  # most probable mode is the offset one
    assert m["min_ade"] == pytest.approx(0.0, abs=1e-9)
    assert m["min_fde"] == pytest.approx(0.0, abs=1e-9)
    assert m["weighted_ade"] == pytest.approx(0.7 * 5.0)
    assert m["miss_rate"] == 0.0
    assert np.isfinite(m["nll"])


def test_stateful_models_observe_every_frame_in_order(straight):
    rec_model = Recorder()
    assert is_stateful(rec_model) and not is_stateful(ExactCV())
    res = evaluate_recording(straight, [rec_model, ExactCV()], Protocol(duration_s=3.0))
    assert rec_model.resets == 1
    # every 0.1 s frame from 0 to the last issue instant 2.5 s
    np.testing.assert_allclose(rec_model.seen, np.arange(26) / FPS)
    a, b = res.models["test-stateful"], res.models["test-cv"]
    np.testing.assert_allclose(a.ade, b.ade)


def test_start_s_moves_the_window_and_the_stateful_reset(straight):
    rec_model = Recorder()
    res = evaluate_recording(straight, [rec_model, ExactCV()],
                             Protocol(start_s=1.0, duration_s=2.0, interval_s=1.0))
    # window [1, 3): t0 = 1, 2 (agent 0 only: agent 2 leaves at 4 s, agent 1 comes at 5 s)
    assert sorted(res.t0.tolist()) == [1.0, 2.0] and set(res.agent.tolist()) == {0}
    assert res.record["protocol"]["start_s"] == 1.0
    assert rec_model.resets == 1
    np.testing.assert_allclose(rec_model.seen, 1.0 + np.arange(11) / FPS)  # 1.0 .. 2.0 s


def test_history_dt_sets_the_scene_history_spacing(straight):
    class History(ExactCV):
        name = "test-history"

        def __init__(self) -> None:
            self.shapes: list[tuple[float, int]] = []

        def predict(self, scene: Scene, horizon_s: float, dt: float) -> Prediction:
            assert scene.history is not None
            self.shapes.append((scene.history.dt, scene.history.position.shape[1]))
            return super().predict(scene, horizon_s, dt)

    model = History()
    evaluate_recording(straight, [model], Protocol(duration_s=1.0, history_dt=0.5))
    assert model.shapes and all(dt == 0.5 and h == 3 for dt, h in model.shapes)
    model.shapes.clear()
    evaluate_recording(straight, [model], Protocol(duration_s=1.0))
    assert all(dt == pytest.approx(1.0 / FPS) and h == 11 for dt, h in model.shapes)
    with pytest.raises(ValueError, match="history_dt"):
        Protocol(history_dt=0.0).validate()
    with pytest.raises(ValueError, match="start_s"):
        Protocol(start_s=float("nan")).validate()


class _Stream:
    def __init__(self, tty: bool) -> None:
        self.tty = tty

    def isatty(self) -> bool:
        return self.tty


def test_progress_bar_only_on_a_terminal(straight, capsys, monkeypatch):
    monkeypatch.delitem(sys.modules, "ipykernel", raising=False)
    assert show_progress(True, _Stream(True))
    assert not show_progress(True, _Stream(False))
    assert not show_progress(False, _Stream(True))
    assert not show_progress(True, object())  # no isatty at all: a log sink
    # capsys's stderr is no terminal: a requested bar writes nothing (no flood of updates)
    evaluate_recording(straight, [ExactCV()], Protocol(duration_s=3.0), progress=True)
    assert capsys.readouterr().err == ""


def test_empty_and_too_short_recordings_give_count_zero():
    short = _recording(_track(0, 0, 3, "straight"))
    with pytest.warns(UserWarning, match=r"spans 3 s, less than the 6 s horizon"):
        res = evaluate_recording(short, [ExactCV()], Protocol())
    m = res.record["models"]["test-cv"]
    assert m["n_predictions"] == 0 and math.isnan(m["ade"]) and math.isnan(m["nll"])
    assert res.models["test-cv"].errors.shape == (0, 12)


def test_score_points_between_frames_warn(straight):
    # 0.25 s at 10 fps is 2.5 frames: the truth is taken at the nearest frame
    with pytest.warns(UserWarning, match=r"step_s=0.25 s is 2.5 frames at 10 fps"):
        evaluate_recording(straight, [ExactCV()],
                           Protocol(step_s=0.25, horizon_s=1.0, predict_dt=0.05))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"predict_dt": 0.3}, "predict_dt"), ({"horizon_s": 6.2}, "multiple of step_s"),
     ({"interval_s": 0.0}, "interval_s"), ({"ignore_first_s": -1.0}, "ignore_first_s")],
    ids=["dt-not-dividing", "horizon", "interval", "ignore"],
)
def test_bad_protocol_is_refused(straight, kwargs, match):
    with pytest.raises(ValueError, match=match):
        evaluate_recording(straight, [ExactCV()], Protocol(**kwargs))


def test_resolve_models_defaults_and_errors():
    resolved, skipped = resolve_models(None)
    names = [n for n, _ in resolved]
    assert set(names) | set(skipped) == {"cv", "ls-cv", "glk-cv", "ls-idm", "glk-idm"}
    with pytest.raises(ValueError, match="unknown predictor"):
        resolve_models(["no-such-model"])
    with pytest.raises(ValueError, match="duplicated"):
        resolve_models([ExactCV(), ExactCV()])


def test_npz_roundtrip(straight, tmp_path):
    res = evaluate_recording(straight, [ExactCV()], Protocol(duration_s=2.0))
    assert isinstance(res, BenchResult)
    path = res.save_npz(tmp_path / "r.npz")
    with np.load(path) as z:
        assert z["test-cv/errors"].shape == res.models["test-cv"].errors.shape
        np.testing.assert_array_equal(z["agent"], res.agent)


def test_record_is_json_ready(straight):
    from glk_env.bench.report import results_json

    res = evaluate_recording(straight, [ExactCV()], Protocol(duration_s=2.0))
    doc = json.loads(json.dumps(results_json([res]), allow_nan=False))
    assert doc["recording"] == "hand" and "test-cv" in doc["models"]
    assert len(doc["recordings"]) == 1


# ------------------------------------------------------------------ CLI end to end

FT = 0.3048


def _citysim_csv(path: Path) -> Path:
    """A hand-made CitySim-format CSV at 30 fps: two straight cars and one on a circle."""
    import pandas as pd

    rows = []
    for agent, kind, t1 in ((0, "straight", 20.0), (1, "straight", 20.0), (2, "circle", 20.0)):
        frames = np.arange(0, round(t1 * 30) + 1)
        t = frames / 30.0
        if kind == "straight":
            x, y = 10.0 * t, np.full(t.shape, 3.5 * agent)
        else:
            x, y = 20.0 * np.cos(0.25 * t) + 200.0, 20.0 * np.sin(0.25 * t)
        rows.append(pd.DataFrame({"frameNum": frames, "carId": agent, "carCenterXft": x / FT,
                                  "carCenterYft": y / FT}))
    pd.concat(rows).sort_values(["frameNum", "carId"]).to_csv(path, index=False)
    return path


def _check_doc(doc: dict, models: set[str]) -> None:
    assert set(doc["models"]) == models
    for rec in doc["recordings"]:
        assert set(rec["protocol"]) >= {"horizon_s", "interval_s", "step_s", "duration_s",
                                        "ignore_first_s"}
        for m in rec["models"].values():
            assert m["n_predictions"] > 0
            for key in ("ade", "fde", "nll"):
                assert isinstance(m[key], float) and math.isfinite(m[key])
            assert len(m["ade_per_horizon"]) == round(
                rec["protocol"]["horizon_s"] / rec["protocol"]["step_s"])


def test_cli_on_a_small_csv(tmp_path, capsys):
    from glk_env.cli.bench import main
    from glk_env.data.lanes_json import write_lanes

    csv = _citysim_csv(tmp_path / "hand.csv")
    lanes = write_lanes(
        LaneMap.from_polylines([[(-10.0, 0.0), (400.0, 0.0)], [(-10.0, 3.5), (400.0, 3.5)]]),
        tmp_path / "lanes.json")
    out = tmp_path / "out"
    assert main(["--recording", str(csv), "--lanes", str(lanes), "--duration", "10",
                 "--models", "cv,glk-cv", "--out", str(out), "--npz"]) == 0
    doc = json.loads((out / "results.json").read_text())
    _check_doc(doc, {"cv", "glk-cv"})
    # t0 = 0.5 .. 9.5 s (t0 = 0 lacks the default 0.5 s of history), 3 cars
    assert doc["models"]["cv"]["n_predictions"] == 3 * 19
    assert doc["models"]["cv"]["fde"] > doc["models"]["cv"]["ade"] > 0  # the circle car
    md = (out / "results.md").read_text()
    assert "| cv |" in md and "hand ADE" in md
    for name in ("sorted_ade_hand.png", "sorted_fde_hand.png", "paired_ade_hand.png"):
        assert (out / name).stat().st_size > 1000
    assert (out / "errors_hand.npz").is_file()
    assert "cv" in capsys.readouterr().out


def test_cli_refuses_bad_options(tmp_path):
    from glk_env.cli.bench import main

    with pytest.raises(SystemExit):
        main(["--models", "no-such-model", "--out", str(tmp_path), "--quiet"])
    with pytest.raises(SystemExit):
        main(["--predict-dt", "0.3", "--out", str(tmp_path), "--quiet"])


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (None, "missing.csv: recording file not found"),
        ("frameNum,carId,carCenterXft\n1,1,2\n", "missing required column(s)"),
        ("frameNum,carId,carCenterXft,carCenterYft\n1,1,2,nan\n",
         "column 'carCenterYft' has a missing or non-finite value nan at data row 1 (line 2)"),
    ],
)
def test_cli_reports_bad_files_as_usage_errors(tmp_path, capsys, content, message):
    from glk_env.cli.bench import main

    csv = tmp_path / "missing.csv"
    if content is not None:
        csv.write_text(content)
    with pytest.raises(SystemExit) as exc:
        main(["--recording", str(csv), "--out", str(tmp_path / "out"), "--quiet"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "glk-bench: error: " in err and message in err
    assert "Traceback" not in err


def test_cli_reports_broken_gzip_and_bool_cells(tmp_path, capsys):
    from glk_env.cli.bench import main

    good = "frameNum,carId,carCenterXft,carCenterYft\n" + "".join(
        f"{f},1,{f},0\n" for f in range(40))
    cases = {
        "trunc.csv.gz": (gzip.compress(good.encode())[:30], "cannot read the file (EOFError"),
        "fake.csv.gz": (good.encode(), "cannot read the file (BadGzipFile"),
        "bool.csv": (good.replace(",1,", ",True,", 1).encode(),
                     "column 'carId' has a non-numeric value True at data row 1 (line 2)"),
    }
    for name, (data, message) in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(SystemExit) as exc:
            main(["--recording", str(tmp_path / name), "--out", str(tmp_path / "o"), "--quiet"])
        assert exc.value.code == 2
        err = capsys.readouterr().err
        assert f"{name}: {message}" in err and "Traceback" not in err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--models", "cv,cv"], "--models names ['cv'] more than once"),
        (["--models", ", ,"], "--models ', ,' names no model"),
        (["--lanes", "a.json", "b.json"],
         "one --lanes for all recordings or one per recording (1), got 2"),
        (["--lanes", "nope.json"], "nope.json: lanes file not found"),
    ],
)
def test_cli_refuses_bad_arguments_before_evaluating(tmp_path, capsys, argv, message):
    from glk_env.cli.bench import main

    with pytest.raises(SystemExit) as exc:
        main([*argv, "--out", str(tmp_path / "o"), "--quiet"])
    assert exc.value.code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "o").exists()  # nothing was evaluated or written


def test_cli_unwritable_out_fails_first(tmp_path, capsys):
    from glk_env.cli.bench import main

    blocker = tmp_path / "afile"
    blocker.write_text("")
    with pytest.raises(SystemExit) as exc:
        main(["--out", str(blocker / "sub"), "--quiet", "--models", "cv"])
    assert exc.value.code == 2
    assert "cannot create the output directory" in capsys.readouterr().err


def test_cli_takes_several_paths_per_option_and_derived_lanes(tmp_path):
    from glk_env.cli.bench import main

    av2 = AV2_SCENARIO
    out = tmp_path / "two"
    # a shell glob gives several paths after one --recording
    assert main(["--recording", str(av2), str(av2), "--models", "cv", "--out", str(out),
                 "--quiet", "--no-plots"]) == 0
    record = json.loads((out / "results.json").read_text())
    assert len(record["recordings"]) == 2
    out = tmp_path / "derived"
    assert main(["--lanes", "from_tracks", "--duration", "10", "--models", "cv,ls-cv",
                 "--out", str(out), "--quiet", "--no-plots"]) == 0
    record = json.loads((out / "results.json").read_text())
    assert record["recordings"][0]["lanes_path"] == "from_tracks"


def test_cli_on_av2_two_recordings_shape(tmp_path):
    from glk_env.cli.bench import main

    av2 = AV2_SCENARIO
    out = tmp_path / "av2"
    assert main(["--recording", str(av2), "--recording", str(av2), "--models", "cv,ls-cv",
                 "--out", str(out), "--no-plots", "--quiet", "--ignore-first", "2"]) == 0
    doc = json.loads((out / "results.json").read_text())
    assert len(doc["recordings"]) == 2 and "models" not in doc
    for rec in doc["recordings"]:
        assert rec["protocol"]["ignore_first_s"] == 2.0
        cv = rec["models"]["cv"]
        assert cv["fde"] > cv["ade"] > 0 and math.isfinite(cv["nll"])
    assert "#1 ADE" in (out / "results.md").read_text()


def test_cli_on_the_default_recording(tmp_path):
    from glk_env.cli.bench import main

    out = tmp_path / "default"
    assert main(["--duration", "20", "--models", "cv,glk-cv", "--out", str(out), "--quiet"]) == 0
    doc = json.loads((out / "results.json").read_text())
    _check_doc(doc, {"cv", "glk-cv"})
    assert doc["models"]["cv"]["fde"] > doc["models"]["cv"]["ade"]


def test_recording_lookups_the_bench_relies_on():
    # regression: a recording whose first frame is not 0 used to look up the wrong frame, and
    # the default agent_type was truncated to "v" (so no "vehicle" was ever scored)
    rec = _recording(_track(0, 0.7, 9.0, "straight"))
    xy, found = rec.positions_at(np.array([0]), np.array([1.0, 2.0]))
    assert found.all() and xy[0, :, 0].tolist() == [10.0, 20.0]
    assert set(rec.agent_type.tolist()) == {"vehicle"}


def test_drop_first_seconds_equals_a_direct_run():
    rec = _recording(_track(0, 0, 20, "circle"), _track(1, 3, 20, "straight"))
    full = evaluate_recording(rec, [ExactCV(), TwoModes()], Protocol())
    direct = evaluate_recording(rec, [ExactCV(), TwoModes()], Protocol(ignore_first_s=2.0))
    view = drop_first_seconds(full, rec, 2.0)
    np.testing.assert_array_equal(view.agent, direct.agent)
    np.testing.assert_array_equal(view.t0, direct.t0)
    for name, m in direct.record["models"].items():
        got = view.record["models"][name]
        for key in ("ade", "fde", "nll", "n_predictions", "ade_per_horizon"):
            np.testing.assert_allclose(got[key], m[key])
    assert view.record["protocol"] == direct.record["protocol"]
    with pytest.raises(ValueError, match="ignore_first_s"):
        drop_first_seconds(direct, rec, 1.0)


def test_evaluate_path_is_a_self_contained_task(tmp_path):
    from glk_env.bench import evaluate_path
    from glk_env.data.lanes_json import write_lanes

    csv = _citysim_csv(tmp_path / "task.csv")
    lanes = write_lanes(LaneMap.from_polylines([[(-10.0, 0.0), (400.0, 0.0)]]),
                        tmp_path / "lanes.json")
    res = evaluate_path(csv, ["cv"], Protocol(duration_s=2.0), lanes=lanes)
    assert res.record["path"] == str(csv)
    assert res.record["models"]["cv"]["n_predictions"] == 3 * 3  # t0 = 0.5, 1, 1.5


def test_paper_tables_script_smoke(tmp_path):
    import importlib.util

    script = Path(__file__).resolve().parents[1] / "experiments" / "paper_tables.py"
    spec = importlib.util.spec_from_file_location("paper_tables", script)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--duration", "3", "--models", "cv", "--out", str(tmp_path),
                     "--no-plots"]) == 0
    text = (tmp_path / "paper_tables.md").read_text()
    assert "## Table 1" in text and "## Table 2" in text and "| cv |" in text
    t1 = json.loads((tmp_path / "table1" / "results.json").read_text())
    t2 = json.loads((tmp_path / "table2" / "results.json").read_text())
    for a, b in zip(t1["recordings"], t2["recordings"], strict=True):
        assert b["models"]["cv"]["n_predictions"] <= a["models"]["cv"]["n_predictions"]
        assert b["protocol"]["ignore_first_s"] == 2.0


# ------------------------------------------------ frame rate, lanes and state (18.1, 18.2, 15.1)
def _subsampled(src: Path, dst: Path, every: int) -> Path:
    """`src` (30 fps) at 30 / every fps: every `every`-th frame, renumbered."""
    import pandas as pd

    df = pd.read_csv(src)
    df = df[df.frameNum % every == 0].copy()
    df["frameNum"] //= every
    df.to_csv(dst, index=False)
    return dst


def test_cli_fps_per_recording_is_used_and_reported(tmp_path, capsys):
    from glk_env.cli.bench import main
    from glk_env.data.synthetic import default_recording_paths

    csv, lanes = default_recording_paths()
    ten = _subsampled(csv, tmp_path / "ten.csv", 3)
    out = tmp_path / "fps"
    assert main(["--recording", str(ten), str(csv), "--lanes", str(lanes), "--fps", "10", "30",
                 "--duration", "10", "--models", "cv", "--out", str(out), "--no-plots"]) == 0
    doc = json.loads((out / "results.json").read_text())
    assert [r["fps"] for r in doc["recordings"]] == [10.0, 30.0]
    assert [r["provenance"]["fps_source"] for r in doc["recordings"]] == ["given", "given"]
    text = capsys.readouterr().out
    assert "frame rate 10 fps (given; the file's speed column says 10)" in text
    assert "frame rate 30 fps (given; the file's speed column says 30)" in text
    assert "frame rate 10 fps (given" in (out / "results.md").read_text()
    # without --fps the 10 fps file is read at 10 fps (its speed column says so), and the
    # 1 s of predictions per 0.5 s interval come out as at 30 fps (same traffic)
    out2 = tmp_path / "inferred"
    assert main(["--recording", str(ten), "--lanes", str(lanes), "--duration", "10",
                 "--models", "cv", "--out", str(out2), "--quiet", "--no-plots"]) == 0
    inferred = json.loads((out2 / "results.json").read_text())
    assert inferred["fps"] == 10.0
    assert inferred["provenance"]["fps_source"] == "speed column"
    assert inferred["n_predictions"] == doc["recordings"][0]["n_predictions"]


def test_cli_refuses_a_wrong_number_of_fps(tmp_path, capsys):
    from glk_env.cli.bench import main

    with pytest.raises(SystemExit) as exc:
        main(["--recording", str(AV2_SCENARIO), str(AV2_SCENARIO), "--fps", "10", "10", "10",
              "--out", str(tmp_path), "--quiet"])
    assert exc.value.code == 2
    assert "give one --fps for all recordings or one per recording (2), got 3" in \
        capsys.readouterr().err


def test_cli_says_where_the_lanes_came_from(tmp_path, capsys):
    from glk_env.cli.bench import main
    from glk_env.data.synthetic import default_recording_paths

    csv, _ = default_recording_paths()
    out = tmp_path / "scored"
    with pytest.warns(UserWarning, match="lanes derived from the very tracks being scored"):
        assert main(["--lanes", "from_tracks", "--duration", "10", "--models", "cv",
                     "--out", str(out), "--no-plots"]) == 0
    assert "WARNING: lanes derived from the scored tracks" in capsys.readouterr().out
    assert "WARNING: lanes derived from the scored tracks" in (out / "results.md").read_text()
    # lanes of another recording: no warning, the source named
    other = _subsampled(csv, tmp_path / "other.csv", 1)
    out = tmp_path / "other"
    assert main(["--lanes-from", str(other), "--duration", "10", "--models", "cv",
                 "--out", str(out), "--no-plots", "--quiet"]) == 0
    doc = json.loads((out / "results.json").read_text())
    assert doc["provenance"]["lanes_source"] == f"derived from the tracks of {other.name}"
    assert "WARNING" not in (out / "results.md").read_text()


def test_cli_time_split_scores_only_after_the_split(tmp_path):
    from glk_env.cli.bench import main

    out = tmp_path / "split"
    assert main(["--lanes-split", "0.5", "--models", "cv", "--out", str(out), "--no-plots",
                 "--quiet"]) == 0
    doc = json.loads((out / "results.json").read_text())
    split = doc["provenance"]["lanes_split_s"]
    assert doc["protocol"]["start_s"] == split > 0
    assert doc["n_predictions"] > 0
    assert "time split 0.5" in doc["provenance"]["lanes_source"]
    assert "scored from" in (out / "results.md").read_text()
    with pytest.raises(SystemExit):
        main(["--lanes-split", "0.5", "--lanes", "from_tracks", "--out", str(out), "--quiet"])


def test_results_record_the_estimator_and_min_history(tmp_path):
    from glk_env.cli.bench import main

    out = tmp_path / "est"
    assert main(["--estimator", "centred", "--min-history", "1.5", "--duration", "10",
                 "--models", "cv", "--out", str(out), "--no-plots", "--quiet"]) == 0
    proto = json.loads((out / "results.json").read_text())["protocol"]
    assert proto["state_estimator"] == "centred" and proto["min_history_s"] == 1.5
    assert main(["--duration", "10", "--models", "cv", "--out", str(out), "--no-plots",
                 "--quiet"]) == 0
    proto = json.loads((out / "results.json").read_text())["protocol"]
    assert proto["state_estimator"] == "causal" and proto["min_history_s"] == 0.5
