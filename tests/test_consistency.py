"""The replay env + PredictionWrapper give glk-bench's numbers (docs/consistency.md).

One LogReplay episode of the embedded default recording (ego 15, its whole 32.7 s log,
policy_frequency 10) is scored online by `PredictionWrapper` for the paper's five models at a
0.5 s interval and 6 s horizon, and `evaluate_recording` runs on the same window with the same
protocol. Matching settings:

- issue instants: the wrapper issues at the reset and every `score_every = 5` steps (0.5 s);
  the bench starts at `Protocol.start_s` = the episode's first scene and its window ends half
  an interval after the last instant whose 6 s future lies inside the episode;
- scored agents: the bench's complete-future rule (truth at all 12 points) and the scorer's
  (observed at every step up to 6 s) coincide here: the default's tracks have no gaps and the
  episode's agents are all vehicles;
- error points: the scorer's reporting horizons are the 0.5 s grid and `score_points="horizons"`
  averages over them, as the bench's ADE does; FDE is the error at 6 s in both;
- scenes: the same logged rows, lanes and sizes, 1 s of history at 0.1 s
  (`Protocol.history_dt`), the IDM filter fed every 0.1 s from the episode's first scene.

Tolerance: none to speak of. All five models agree prediction by prediction to 1e-9 m. The
replay env lists the ego first in its scenes while `Recording.scene_at` lists agents by id; the
IDM particle filter draws the prior particles of new vehicles in id order, so that row order
does not matter (`test_idm_filter_ignores_row_order`; before that fix the IDM models differed
by about 1 %).
"""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import glk_env  # noqa: F401  (registers the env)
from glk_env.bench.protocol import PAPER_MODELS, BenchResult, Protocol, evaluate_recording
from glk_env.data.io import load_recording
from glk_env.data.recording import Recording
from glk_env.data.synthetic import default_recording_paths
from glk_env.envs import REPLAY_ENV_ID
from glk_env.scene import Scene
from glk_env.wrappers import PredictionWrapper

EGO = 15  # 25.6 s .. 58.33 s in the default recording: a 32.7 s episode
HORIZON_S = 6.0
INTERVAL_S = 0.5
POLICY_FREQUENCY = 10
GRID = tuple(INTERVAL_S * np.arange(1, 13))  # 0.5, 1.0, ..., 6.0 s
STATELESS = ("cv", "ls-cv", "glk-cv")
IDM = ("ls-idm", "glk-idm")
EXACT_M = 1e-9


def _protocol(t_first: float, t_last: float) -> Protocol:
    """The bench protocol covering the episode whose scenes run from t_first to t_last (s)."""
    last_issue = t_last - HORIZON_S  # the last instant whose future lies inside the episode
    return Protocol(horizon_s=HORIZON_S, interval_s=INTERVAL_S, step_s=INTERVAL_S,
                    start_s=t_first, duration_s=last_issue - t_first + 0.5 * INTERVAL_S,
                    observe_dt=1.0 / POLICY_FREQUENCY, history_s=1.0,
                    history_dt=1.0 / POLICY_FREQUENCY, min_history_s=0.0)


@pytest.fixture(scope="module")
def recording() -> Recording:
    csv, lanes = default_recording_paths()
    return load_recording(csv, lanes=lanes)


@pytest.fixture(scope="module")
def episode():
    """(summary, per-model prediction_errors, first and last scene time) of one episode."""
    env = gym.make(REPLAY_ENV_ID, config={"ego": EGO, "start": "first", "duration": 40.0,
                                          "policy_frequency": POLICY_FREQUENCY,
                                          "history_s": 1.0})
    wrapper = PredictionWrapper(
        env, predictor="cv", horizons_s=(HORIZON_S,), score=PAPER_MODELS, dt=0.1,
        score_horizon_s=HORIZON_S, score_every=round(INTERVAL_S * POLICY_FREQUENCY),
        score_horizons_s=GRID, score_points="horizons",
    )
    wrapper.reset(seed=0)
    assert wrapper.last_scene is not None
    t_first = wrapper.last_scene.time
    done, info = False, {}
    while not done:
        _, _, terminated, truncated, info = wrapper.step(0)
        done = terminated or truncated
    assert truncated and not terminated  # the end of the ego's log
    t_last = wrapper.last_scene.time
    assert wrapper.scorer is not None
    errors = {m: wrapper.scorer.prediction_errors(m) for m in PAPER_MODELS}
    env.close()
    return info["prediction_episode"], errors, t_first, t_last


@pytest.fixture(scope="module")
def bench(recording: Recording, episode) -> BenchResult:
    _, _, t_first, t_last = episode
    return evaluate_recording(recording, PAPER_MODELS, _protocol(t_first, t_last))


def _keyed(t0: np.ndarray, ids: np.ndarray, *values: np.ndarray) -> list[np.ndarray]:
    """Arrays reordered by (issue instant rounded to 1 ms, agent id)."""
    order = np.lexsort((ids, np.rint(t0 * 1000.0)))
    return [np.rint(t0 * 1000.0)[order].astype(np.int64), ids[order],
            *(v[order] for v in values)]


def test_episode_covers_the_whole_ego_log(recording: Recording, episode):
    _, _, t_first, t_last = episode
    assert t_first == pytest.approx(recording.first_time(np.array([EGO]))[0])
    assert t_last == pytest.approx(recording.last_time(np.array([EGO]))[0], abs=0.1)
    assert t_last - t_first > 30.0


def test_same_predictions_are_scored(bench: BenchResult, episode):
    """Same issue instants, same agents, same count, for every model."""
    summary, errors, _, _ = episode
    assert bench.record["n_predictions"] > 300
    key_bench = _keyed(bench.t0, bench.agent)
    for m in PAPER_MODELS:
        assert summary[m]["complete"] == bench.record["models"][m]["n_predictions"]
        key_online = _keyed(errors[m]["t_issue"], errors[m]["ids"])
        np.testing.assert_array_equal(key_online[0], key_bench[0])
        np.testing.assert_array_equal(key_online[1], key_bench[1])
        assert bench.record["models"][m]["num_modes"] == 1  # minADE mode == most probable


@pytest.mark.parametrize("model", STATELESS + IDM)
def test_models_agree_exactly(bench: BenchResult, episode, model: str):
    summary, errors, _, _ = episode
    b = bench.record["models"][model]
    assert summary[model]["ade"] == pytest.approx(b["ade"], abs=EXACT_M)
    assert summary[model]["fde"] == pytest.approx(b["fde"], abs=EXACT_M)
    # same covariance floor (glk_env.metrics.COV_FLOOR_M2) on both paths
    assert summary[model]["nll"] == pytest.approx(b["nll"], rel=1e-9)
    np.testing.assert_allclose(summary[model]["horizon_errors"], b["ade_per_horizon"],
                               atol=EXACT_M)
    e = errors[model]
    _, _, ade_o, fde_o, hz_o = _keyed(e["t_issue"], e["ids"], e["ade"], e["fde"],
                                      e["horizon_errors"])
    me = bench.models[model]
    _, _, ade_b, fde_b, hz_b = _keyed(bench.t0, bench.agent, me.ade, me.fde, me.errors)
    np.testing.assert_allclose(ade_o, ade_b, atol=EXACT_M)
    np.testing.assert_allclose(fde_o, fde_b, atol=EXACT_M)
    np.testing.assert_allclose(hz_o, hz_b, atol=EXACT_M)


def _ego_first(scene: Scene) -> Scene:
    """The scene with the episode's ego moved to row 0 (the replay env's row order)."""
    k = np.flatnonzero(scene.ids == EGO)
    if k.size == 0:
        return scene
    order = np.concatenate([k, np.flatnonzero(scene.ids != EGO)])
    h = scene.history
    if h is not None:
        h = dataclasses.replace(h, position=h.position[order], velocity=h.velocity[order],
                                heading=h.heading[order], valid=h.valid[order])
    return dataclasses.replace(
        scene, ids=scene.ids[order], position=scene.position[order],
        velocity=scene.velocity[order], heading=scene.heading[order], size=scene.size[order],
        valid=scene.valid[order], history=h)


def test_idm_filter_ignores_row_order(recording: Recording, episode):
    """The bench with its scenes in the replay env's row order (ego first) gives the same."""
    summary, errors, t_first, t_last = episode
    scene_at = Recording.scene_at
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(Recording, "scene_at",
                   lambda self, t, **kw: _ego_first(scene_at(self, t, **kw)))
        reordered = evaluate_recording(recording, IDM, _protocol(t_first, t_last))
    for m in IDM:
        assert summary[m]["ade"] == pytest.approx(reordered.record["models"][m]["ade"],
                                                  abs=EXACT_M)
        assert summary[m]["fde"] == pytest.approx(reordered.record["models"][m]["fde"],
                                                  abs=EXACT_M)
        e = errors[m]
        _, _, ade_o = _keyed(e["t_issue"], e["ids"], e["ade"])
        _, _, ade_b = _keyed(reordered.t0, reordered.agent, reordered.models[m].ade)
        np.testing.assert_allclose(ade_o, ade_b, atol=EXACT_M)
