"""glk-bench at scale: tasks, shards, the per-task cache, failures, folders, and the fact that
serial, a process pool and Ray give the same results.json (apart from timing fields)."""

from __future__ import annotations

import itertools
import json
import math
import pickle
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import AV2_MAP, AV2_SCENARIO
from hypothesis import given, settings
from hypothesis import strategies as st

from glk_env.bench import Protocol, evaluate_recording
from glk_env.bench.cache import TaskCache
from glk_env.bench.merge import merge_shards, pooled_record
from glk_env.bench.runner import SerialBackend, run_bench
from glk_env.bench.tasks import BenchTask, plan_tasks, run_task, shard_windows
from glk_env.data.io import recording_files
from glk_env.data.recording import Recording
from glk_env.geometry import LaneMap
from glk_env.predictors.base import Prediction, Predictor, time_grid
from glk_env.scene import Scene

TIMING = ("predict_s", "observe_s")
MODELS = "cv,glk-cv,ls-idm"  # ls-idm is stateful: the shards must replay its observations


def _without_timing(doc: Any) -> Any:
    if isinstance(doc, dict):
        return {k: _without_timing(v) for k, v in doc.items() if k not in TIMING}
    if isinstance(doc, list):
        return [_without_timing(v) for v in doc]
    return doc


def _results(out: Path) -> dict[str, Any]:
    return json.loads((out / "results.json").read_text())


@pytest.fixture(scope="module")
def synth_dir(tmp_path_factory) -> Path:
    """Three short synthetic recordings written by `glk-synth --count 3` (10 fps, 10 s)."""
    from glk_env.cli.synth import main

    out = tmp_path_factory.mktemp("synth")
    assert main(["--out", str(out), "--count", "3", "--duration", "10", "--fps", "10"]) == 0
    return out


def _bench(synth_dir: Path, out: Path, *extra: str) -> int:
    from glk_env.cli.bench import main

    return main(["--recording", str(synth_dir), "--fps", "10", "--models", MODELS,
                 "--duration", "4", "--out", str(out), "--quiet", "--no-plots", *extra])


# ------------------------------------------------------------------ glk-synth and inputs

def test_glk_synth_count_writes_one_recording_per_seed(synth_dir):
    names = sorted(p.name for p in synth_dir.iterdir())
    assert names == [f"intersection_s00{i}.{ext}" for i in range(3)
                     for ext in ("csv", "lanes.json")]
    texts = {(synth_dir / f"intersection_s00{i}.csv").read_text() for i in range(3)}
    assert len(texts) == 3  # different seeds, different traffic


def test_glk_synth_refuses_a_count_below_one(tmp_path, capsys):
    from glk_env.cli.synth import main

    with pytest.raises(SystemExit) as exc:
        main(["--out", str(tmp_path), "--count", "0"])
    assert exc.value.code == 2 and "--count must be >= 1, got 0" in capsys.readouterr().err


def test_recording_files_expands_folders_one_level_down(tmp_path):
    for sub in ("b", "a"):
        (tmp_path / sub).mkdir()
        (tmp_path / sub / f"scenario_{sub}.parquet").write_bytes(b"")
        (tmp_path / sub / f"log_map_archive_{sub}.json").write_text("{}")
    (tmp_path / "top.csv.gz").write_bytes(b"")
    (tmp_path / "top.lanes.json").write_text("{}")
    (tmp_path / "a" / "deeper").mkdir()
    (tmp_path / "a" / "deeper" / "x.csv").write_text("")
    got = [p.relative_to(tmp_path).as_posix() for p in recording_files(tmp_path)]
    assert got == ["a/scenario_a.parquet", "b/scenario_b.parquet", "top.csv.gz"]
    assert recording_files(tmp_path / "top.csv.gz") == [tmp_path / "top.csv.gz"]
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match=r"empty: no recording file"):
        recording_files(tmp_path / "empty")
    with pytest.raises(FileNotFoundError, match="nope: recording file not found"):
        recording_files(tmp_path / "nope")


# ------------------------------------------------------------------ tasks and shards

@pytest.mark.parametrize(("duration", "shard", "count"),
                         [(100.0, None, 1), (100.0, 100.0, 1), (100.0, 30.0, 4), (4.0, 2.0, 2)])
def test_shard_windows_partition_the_line(duration, shard, count):
    windows = shard_windows(duration, shard)
    assert len(windows) == count
    if count > 1:
        assert windows[0][0] == -math.inf and windows[-1][1] == math.inf
        for (_, b), (a, _) in itertools.pairwise(windows):
            assert a == b
    with pytest.raises(ValueError, match="shard length"):
        shard_windows(duration, 0.0)


def test_tasks_are_plain_records_and_keys_follow_the_inputs(tmp_path):
    csv = tmp_path / "r.csv"
    csv.write_text("frameNum,carId,carCenterXft,carCenterYft\n1,1,2,3\n")
    tasks = plan_tasks([(csv, None), (csv, "from_tracks")], ["cv"], Protocol(duration_s=10),
                       shard_s=4.0)
    assert [(t.input_index, t.shard_index, t.shard_count) for t in tasks] == [
        (0, 0, 3), (0, 1, 3), (0, 2, 3), (1, 0, 3), (1, 1, 3), (1, 2, 3)]
    assert pickle.loads(pickle.dumps(tasks)) == tasks
    assert len({t.key for t in tasks}) == 6
    again = plan_tasks([(csv, None)], ["cv"], Protocol(duration_s=10), shard_s=4.0)
    assert [t.key for t in again] == [t.key for t in tasks[:3]]
    csv.write_text("frameNum,carId,carCenterXft,carCenterYft\n1,1,2,4\n")  # an edited file
    edited = plan_tasks([(csv, None)], ["cv"], Protocol(duration_s=10), shard_s=4.0)
    assert not {t.key for t in edited} & {t.key for t in tasks}
    (tmp_path / "r.lanes.json").write_text("{}")  # the sidecar lanes the loader would read
    with_lanes = plan_tasks([(csv, None)], ["cv"], Protocol(duration_s=10), shard_s=4.0)
    assert not {t.key for t in with_lanes} & {t.key for t in edited}
    assert with_lanes[0].size_bytes == csv.stat().st_size + 2


class CountingCV(Predictor):
    """Stateful test model: CV stretched by the number of scenes it has observed, so any
    change in the observation schedule changes its numbers."""

    name = "test-counting"

    def __init__(self) -> None:
        self.seen = 0

    def reset(self) -> None:
        self.seen = 0

    def observe(self, scene: Scene) -> None:
        self.seen += 1

    def predict(self, scene: Scene, horizon_s: float, dt: float) -> Prediction:
        times = time_grid(horizon_s, dt)
        n = scene.num_agents
        v = scene.velocity * (1.0 + 0.01 * self.seen)
        mean = np.zeros((n, 1, times.size, 4))
        mean[:, 0, :, :2] = scene.position[:, None] + v[:, None] * times[:, None]
        mean[:, 0, :, 2:] = v[:, None]
        cov = np.zeros((n, 1, times.size, 4, 4))
        cov[..., [0, 1, 2, 3], [0, 1, 2, 3]] = times[None, None, :, None] + 0.1
        return Prediction(scene.ids, times, mean, cov, np.ones((n, 1)), np.ones((n, 1), bool),
                          np.full((n, 1), -1), self.name)


def _weaving(fps: float) -> Recording:
    """Three agents on sine paths, appearing at 0, 2.3 and 4.1 s, over 30 s."""
    frames, agents, xs, ys = [], [], [], []
    for agent, (t0, amp) in enumerate(((0.0, 1.0), (2.3, 2.5), (4.1, 0.5))):
        f = np.arange(round(t0 * fps), round(30.0 * fps) + 1)
        t = f / fps
        frames.append(f)
        agents.append(np.full(f.shape, agent))
        xs.append(8.0 * t + 5.0 * agent)
        ys.append(amp * np.sin(0.7 * t) + 3.5 * agent)
    x, y = np.concatenate(xs), np.concatenate(ys)
    frame = np.concatenate(frames)
    order = np.lexsort((np.concatenate(agents), frame))
    lanes = LaneMap.from_polylines([[(-10.0, 3.5 * k), (400.0, 3.5 * k)] for k in range(3)])
    a = np.concatenate(agents)[order]
    vx = np.gradient(x)[order] * fps  # rough velocities are enough: both runs see the same
    vy = np.gradient(y)[order] * fps
    return Recording.from_columns("weaving", fps, frame[order], a, x[order], y[order], vx, vy,
                                  lanes=lanes)


@settings(max_examples=8, deadline=None)
@given(shard_s=st.sampled_from([0.5, 1.0, 1.7, 3.0, 7.25, 40.0]),
       fps=st.sampled_from([10.0, 30.0, 12.5]),
       start_s=st.sampled_from([None, 1.05]))
def test_merged_shards_equal_the_whole_run_exactly(shard_s, fps, start_s):
    rec = _weaving(fps)
    proto = Protocol(duration_s=12.0, start_s=start_s)
    whole = evaluate_recording(rec, [CountingCV(), "cv"], proto)
    parts = [evaluate_recording(rec, [CountingCV(), "cv"], proto, shard=w)
             for w in shard_windows(proto.duration_s, shard_s)]
    merged = merge_shards(parts)
    np.testing.assert_array_equal(merged.agent, whole.agent)
    np.testing.assert_array_equal(merged.t0, whole.t0)
    for name, m in whole.models.items():
        for f in ("errors", "ade", "fde", "nll", "min_fde"):
            np.testing.assert_array_equal(getattr(merged.models[name], f), getattr(m, f))
    assert _without_timing(merged.record) == _without_timing(whole.record)
    assert whole.record["n_predictions"] > 0


def test_a_shard_replays_the_stateful_models_observations():
    rec = _weaving(10.0)
    proto = Protocol(duration_s=12.0)
    whole, first, last = CountingCV(), CountingCV(), CountingCV()
    evaluate_recording(rec, [whole], proto)
    windows = shard_windows(proto.duration_s, 4.0)
    evaluate_recording(rec, [first], proto, shard=windows[0])
    evaluate_recording(rec, [last], proto, shard=windows[-1])
    # every 0.1 s scene from the window start to the shard's last instant (11.5 s)
    assert last.seen == whole.seen == 116
    assert first.seen == 36  # 0 .. 3.5 s


def test_a_bad_shard_is_refused():
    with pytest.raises(ValueError, match=r"shard must be \(a, b\) s with a < b"):
        evaluate_recording(_weaving(10.0), ["cv"], Protocol(duration_s=2.0), shard=(2.0, 1.0))


def test_pooled_record_weighs_every_prediction_the_same(synth_dir):
    tasks = plan_tasks([(p, None) for p in recording_files(synth_dir)], ["cv"],
                       Protocol(duration_s=4.0), fps=10.0)
    run = run_bench(tasks, SerialBackend())
    n = [r.record["models"]["cv"]["n_predictions"] for r in run.results]
    ade = [r.record["models"]["cv"]["ade"] for r in run.results]
    pooled = pooled_record(run.results)
    assert pooled["n_recordings"] == 3 and pooled["n_predictions"] == sum(n) > 0
    assert pooled["models"]["cv"]["ade"] == pytest.approx(np.dot(n, ade) / sum(n), rel=1e-12)


def test_run_task_reads_the_recording_once_and_equals_evaluate_path(synth_dir, monkeypatch):
    import glk_env.data.io as io
    from glk_env.bench import evaluate_path

    path = recording_files(synth_dir)[0]
    task = plan_tasks([(path, None)], MODELS.split(","), Protocol(duration_s=4.0), fps=10.0)[0]
    calls = []
    real = io.load_recording
    monkeypatch.setattr(io, "load_recording", lambda *a, **k: calls.append(a) or real(*a, **k))
    outcome = run_task(task)
    assert outcome.ok and len(calls) == 1
    assert outcome.started <= outcome.finished
    want = evaluate_path(path, MODELS.split(","), Protocol(duration_s=4.0), fps=10.0)
    got = {k: v for k, v in outcome.result.record.items() if k not in ("params", "lanes_path")}
    assert _without_timing(got) == _without_timing(want.record)


def test_timeline_closed_form():
    """Two workers: one starts at 1 s and is busy 1..4, 4..9; the other 2..5; wall 10 s."""
    from glk_env.bench.runner import BenchRun

    run = BenchRun([], [], 3, 3, 0, "processes", 2, 0.0, 10.0,
                   spans=[(7, 1.0, 4.0), (8, 2.0, 5.0), (7, 4.0, 9.0)])
    t = run.timeline()
    assert t["per_worker"]["7"] == {"tasks": 2, "first_start_s": 1.0, "busy_s": 8.0,
                                    "last_end_s": 9.0}
    assert t["first_start_s"] == 2.0  # the later worker's first start
    assert t["utilisation"] == pytest.approx(11.0 / 20.0)
    assert t["tail_s"] == pytest.approx(5.0)  # worker 8 idles from 5 s to the end
    assert BenchRun([], [], 0, 0, 0, "serial", 1, 0.0, 0.0).timeline()["utilisation"] is None


def test_a_serial_run_records_one_span_per_task(synth_dir):
    tasks = plan_tasks([(p, None) for p in recording_files(synth_dir)], ["cv"],
                       Protocol(duration_s=2.0), fps=10.0)
    run = run_bench(tasks, SerialBackend())
    assert len(run.spans) == run.ran == len(tasks)
    assert all(0.0 <= a <= b for _, a, b in run.spans)
    doc = run.to_dict()
    assert set(doc["timeline"]["per_worker"]) == {str(next(iter(run.peak_rss_bytes)))}
    assert doc["close_s"] >= 0.0 and doc["timeline"]["per_worker"]


# ------------------------------------------------------------------ cache and failures

def test_the_cache_gives_back_the_same_result(tmp_path, synth_dir):
    task = plan_tasks([(recording_files(synth_dir)[0], None)], MODELS.split(","),
                      Protocol(duration_s=4.0), fps=10.0)[0]
    outcome = run_task(task)
    assert outcome.ok and outcome.peak_rss_bytes > 0
    cache = TaskCache(tmp_path / "tasks")
    assert not cache.has(task)
    cache.save(task, outcome.result)
    back = cache.load(task)
    assert back is not None and back.record == json.loads(json.dumps(outcome.result.record))
    for name, m in outcome.result.models.items():
        np.testing.assert_array_equal(back.models[name].errors, m.errors)
        np.testing.assert_array_equal(back.models[name].nll, m.nll)
        assert back.models[name].predict_s == m.predict_s
    (tmp_path / "tasks" / f"{task.key}.json").write_text("{broken")
    assert cache.load(task) is None  # a damaged entry is computed again


def test_a_failing_recording_is_reported_and_the_rest_is_kept(tmp_path, synth_dir, capsys):
    folder = tmp_path / "in"
    shutil.copytree(synth_dir, folder)
    bad = folder / "intersection_s001.csv"
    good_text = bad.read_text()
    bad.write_text("frameNum,carId,carCenterXft\n1,1,2\n")
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:
        _bench(folder, out, "--workers", "2")
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "glk-bench: error: intersection_s001.csv: ValueError: " in err
    assert "missing required column(s)" in err and "1 of 3 tasks failed" in err
    doc = _results(out)
    assert [r["recording"] for r in doc["recordings"]] == [
        "intersection_s000.csv", "intersection_s002.csv"]
    assert [f["recording"] for f in doc["failed"]] == ["intersection_s001.csv"]
    assert json.loads((out / "run.json").read_text())["ran"] == 3
    # fixed: the rerun computes only the one that failed, and matches a fresh run
    bad.write_text(good_text)
    assert _bench(folder, out) == 0
    run = json.loads((out / "run.json").read_text())
    assert (run["ran"], run["cached"], run["failed"]) == (1, 2, [])
    assert _bench(folder, tmp_path / "fresh") == 0
    assert _without_timing(_results(out)) == _without_timing(_results(tmp_path / "fresh"))
    before = _results(out)
    assert _bench(folder, out) == 0  # nothing left to do
    run = json.loads((out / "run.json").read_text())
    assert (run["ran"], run["cached"]) == (0, 3)
    assert _results(out) == before  # timing fields too: they come from the cache


def test_a_failing_model_exits_1(tmp_path, synth_dir, capsys, monkeypatch):
    from glk_env.predictors import cv

    def broken(self, scene, horizon_s, dt):
        raise RuntimeError("broken on purpose")

    monkeypatch.setattr(cv.ConstantVelocity, "predict", broken)
    with pytest.raises(SystemExit) as exc:
        _bench(synth_dir, tmp_path / "o")
    assert exc.value.code == 1
    err = capsys.readouterr().err
    assert "RuntimeError: broken on purpose" in err and "3 of 3 tasks failed" in err


# ------------------------------------------------------------------ AV2 as users keep it

def test_av2_one_folder_per_scenario_gives_pooled_and_per_scenario_tables(tmp_path):
    from glk_env.cli.bench import main

    root = tmp_path / "val"
    for sid in ("0a1e6f0a-1817-4a98-b02e-db8c9327d151", "copy-of-it"):
        (root / sid).mkdir(parents=True)
        shutil.copy(AV2_SCENARIO, root / sid / f"scenario_{sid}.parquet")
        shutil.copy(AV2_MAP, root / sid / f"log_map_archive_{sid}.json")
    out = tmp_path / "out"
    assert main(["--recording", str(root), "--models", "cv,ls-cv", "--out", str(out),
                 "--quiet"]) == 0
    doc = _results(out)
    assert [Path(r["path"]).parent.name for r in doc["recordings"]] == [
        "0a1e6f0a-1817-4a98-b02e-db8c9327d151", "copy-of-it"]
    one = doc["recordings"][0]["models"]["ls-cv"]
    pooled = doc["pooled"]["models"]["ls-cv"]
    assert pooled["n_predictions"] == 2 * one["n_predictions"] > 0
    assert pooled["ade"] == pytest.approx(one["ade"], rel=1e-12)
    rows = (out / "per_recording.csv").read_text().splitlines()
    assert rows[0].startswith("recording,path,model,n_predictions,ade,fde")
    assert len(rows) == 1 + 2 * 2
    md = (out / "results.md").read_text()
    assert "## Pooled over 2 recordings" in md and "## Per recording" in md
    assert (out / "sorted_ade_pooled.png").stat().st_size > 1000


# ------------------------------------------------------------------ same results whatever the split

@pytest.fixture(scope="module")
def ray_local():
    """One local Ray instance with 2 CPUs for the module (glk-bench --ray uses it as is)."""
    import ray  # the dev extra installs it: CI runs this test

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def test_serial_processes_and_ray_give_identical_results(tmp_path, synth_dir, ray_local):
    assert _bench(synth_dir, tmp_path / "serial") == 0
    assert _bench(synth_dir, tmp_path / "workers", "--workers", "2", "--shard", "1.5") == 0
    assert _bench(synth_dir, tmp_path / "ray", "--ray", "--shard", "2") == 0
    serial = _results(tmp_path / "serial")
    assert len(serial["recordings"]) == 3 and "pooled" in serial
    assert all(r["models"]["ls-idm"]["n_predictions"] > 0 for r in serial["recordings"])
    for other in ("workers", "ray"):
        assert _without_timing(_results(tmp_path / other)) == _without_timing(serial), other
    runs = {k: json.loads((tmp_path / k / "run.json").read_text())
            for k in ("serial", "workers", "ray")}
    assert (runs["serial"]["backend"], runs["serial"]["tasks"]) == ("serial", 3)
    assert (runs["workers"]["backend"], runs["workers"]["tasks"]) == ("processes", 9)
    assert (runs["ray"]["backend"], runs["ray"]["tasks"], runs["ray"]["workers"]) == (
        "ray", 6, 2)
    assert ray_local.is_initialized()  # the instance glk-bench found was left running


def test_ray_runs_the_same_task_function(ray_local, synth_dir):
    from glk_env.bench.runner import RayBackend

    task = BenchTask(str(recording_files(synth_dir)[0]), None, ("cv",),
                     Protocol(duration_s=4.0), fps=10.0)
    backend = RayBackend()
    backend.start()
    (outcome,) = list(backend.imap([task]))
    backend.close()
    local = run_task(task)
    assert outcome.ok and outcome.pid != local.pid
    assert local.result.record["n_predictions"] > 0
    assert _without_timing(outcome.result.record) == _without_timing(local.result.record)


def test_a_backend_that_cannot_start_is_an_error_unless_all_is_cached(tmp_path, synth_dir):
    class NoCluster(SerialBackend):
        name = "nowhere"

        def start(self) -> None:
            raise ConnectionError("no cluster at that address")

    tasks = plan_tasks([(recording_files(synth_dir)[0], None)], ["cv"],
                       Protocol(duration_s=2.0), fps=10.0)
    cache = TaskCache(tmp_path / "tasks")
    with pytest.raises(RuntimeError, match=r"cannot start the nowhere backend "
                       r"\(ConnectionError: no cluster at that address\)"):
        run_bench(tasks, NoCluster(), cache)
    run_bench(tasks, SerialBackend(), cache)
    again = run_bench(tasks, NoCluster(), cache)  # all cached: no backend is needed
    assert (again.ran, again.cached, len(again.results)) == (0, 1, 1)


def test_cli_refuses_ray_when_it_is_not_installed(tmp_path, capsys, monkeypatch):
    import importlib.util

    from glk_env.cli.bench import main

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "ray" else real(name, *a))
    with pytest.raises(SystemExit) as exc:
        main(["--ray", "--out", str(tmp_path / "o"), "--quiet"])
    assert exc.value.code == 2
    assert "--ray needs Ray: pip install 'glk-env[ray]'" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
