"""`SceneSource`: a third simulator plugged in with a minimal adapter (the example of
docs/scene_source.md, run here), `resolve_source`'s choices and errors, and the replay env
and highway-env as sources."""

from __future__ import annotations

import contextlib
import io
import re
import warnings
from pathlib import Path

import gymnasium as gym
import highway_env  # noqa: F401  (registers the envs)
import numpy as np
import pytest

from glk_env.scene import Scene
from glk_env.wrappers import PredictionWrapper
from glk_env.wrappers.highway import HighwaySource
from glk_env.wrappers.source import ObservationLayout, ObservedRows, SceneSource, resolve_source

DOC = Path(__file__).resolve().parents[1] / "docs" / "scene_source.md"


@pytest.fixture(scope="module")
def doc_example() -> dict:
    """The namespace of the docs page's Python block, after running it."""
    (block,) = re.findall(r"^```python\n(.*?)^```", DOC.read_text(), flags=re.M | re.S)
    namespace: dict = {"__name__": "__main__"}
    out = io.StringIO()
    with contextlib.redirect_stdout(out), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        exec(compile(block, str(DOC), "exec"), namespace)
    namespace["printed"] = out.getvalue().strip()
    return namespace


def test_doc_example_runs_and_passes_the_checkers(doc_example):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    assert doc_example["printed"] == "(3, 2, 3)"
    wrapped = doc_example["wrapped"]
    assert isinstance(wrapped.source, doc_example["ToySource"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sb3_check_env(PredictionWrapper(doc_example["ToyRoad"](), horizons_s=(1.0,),
                                        source=doc_example["ToySource"](doc_example["env"])),
                      warn=False)


def test_toy_simulator_features_are_the_closed_form_and_scores_are_exact(doc_example):
    env = doc_example["ToyRoad"]()
    w = PredictionWrapper(env, source=doc_example["ToySource"](env), predictor="cv",
                          score=("cv",), horizons_s=(1.0, 2.0), dict_obs=True)
    obs, _ = w.reset(seed=3)
    truncated, steps = False, 0
    while not truncated:
        base, feats = obs["observation"], obs["predictions"]
        rows = env.nearest(3)
        ego = env.positions()[0]
        for h_k, h in enumerate((1.0, 2.0)):
            # constant speed: the car of row k is at x0 + v (t + h), relative to the ego now
            want = env.positions()[rows] + h * env.v[rows] - ego
            np.testing.assert_allclose(feats[:, h_k, 1:3], want, rtol=1e-5, atol=1e-4)
        np.testing.assert_array_equal(feats[:, :, 0], 1.0)
        # the rows pair with the observation's: its relative position, plus 1 s of travel
        np.testing.assert_allclose(feats[1:, 0, 1:3], base[1:, 1:] + env.v[rows[1:]],
                                   rtol=1e-5, atol=1e-4)
        np.testing.assert_allclose(feats[0, :, 1:3], [env.v[0], 2.0 * env.v[0]], rtol=1e-5)
        obs, _, _, truncated, info = w.step(0)
        steps += 1
    assert steps == 10
    summary = info["prediction_episode"]["cv"]
    # the cars do move at constant velocity: the constant-velocity model is exact
    assert summary["complete"] > 0 and summary["ade"] == pytest.approx(0.0, abs=1e-9)


class _Minimal(SceneSource):
    """Only the two required methods: the defaults give the rest."""

    def glk_scene(self) -> Scene:
        return Scene.create(np.array([[0.0, 0.0], [40.0, 0.0]]), np.array([[10.0, 0.0]] * 2),
                            ids=np.array([7, 8]))

    def glk_observed(self, count: int, observation=None) -> ObservedRows:
        ids = np.full(count, -1)
        ids[:2] = [7, 8]
        return ObservedRows(ids)


class _Box(gym.Env):
    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Discrete(1)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2, np.float32), {}

    def step(self, action):
        return np.zeros(2, np.float32), 0.0, False, False, {}

    def render(self):
        return np.full((4, 6, 3), 9, np.uint8)


def test_defaults_of_a_minimal_source():
    source = _Minimal()
    assert source.glk_layout() == ObservationLayout()
    assert source.glk_pixel_map() is None
    assert source.glk_hidden_ids(source.glk_scene()).size == 0
    w = PredictionWrapper(_Box(), source=source, predictor="cv", score=(), horizons_s=(1.0,),
                          vehicles=3)
    obs, _ = w.reset(seed=0)
    feats = obs[2:].reshape(3, 1, 3)
    # relative to the first row's car, normalised to +-200 m: (10 m, 0) and (50 m, 0)
    np.testing.assert_allclose(feats[:2, 0, 1:], [[10.0 / 200.0, 0.0], [50.0 / 200.0, 0.0]],
                               rtol=1e-6)
    np.testing.assert_array_equal(feats[2], 0.0)
    # no pixel map: the env's frame comes back as it is
    np.testing.assert_array_equal(w.render(), np.full((4, 6, 3), 9, np.uint8))


def test_an_env_that_is_a_source_is_used_as_it_is():
    class _Sim(_Box, _Minimal):
        pass

    env = _Sim()
    assert resolve_source(env) is env
    assert PredictionWrapper(env, predictor="cv", score=(), horizons_s=(1.0,)).source is env


def test_resolve_source_errors():
    class _NotASource:
        def glk_scene(self):
            return None

    with pytest.raises(ValueError, match="source must have the SceneSource methods"):
        resolve_source(_Box(), source=_NotASource())
    with pytest.raises(ValueError, match=r"either source= .* or adapter="):
        resolve_source(_Box(), source=_Minimal(), adapter=object())
    with pytest.raises(ValueError, match=r"_Box is neither a highway-env env nor a SceneSource"):
        PredictionWrapper(_Box(), predictor="cv", score=())


def test_the_shipped_envs_are_sources():
    import glk_env.envs  # noqa: F401  (registers the replay env)
    from glk_env.envs import REPLAY_ENV_ID

    replay = gym.make(REPLAY_ENV_ID, config={"duration": 2.0})
    assert isinstance(replay.unwrapped, SceneSource)
    assert resolve_source(replay) is replay.unwrapped
    layout = replay.unwrapped.glk_layout()
    assert layout.rows == 5 and layout.duration_s == 2.0 and layout.step_s == pytest.approx(0.1)
    highway = gym.make("highway-fast-v0")
    source = resolve_source(highway)
    assert isinstance(source, HighwaySource) and isinstance(source, SceneSource)
    layout = source.glk_layout()
    assert layout.rows == 5 and layout.step_s == 1.0 and layout.relative
    assert layout.options["vehicles_count"] == 5
