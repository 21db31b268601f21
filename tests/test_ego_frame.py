"""The "ego" frame of the replay env's Kinematics observation and of the prediction features.

Closed form: a scene (and its predictions) turned about the ego by any angle gives the same
ego-frame observation and features; the ego row is (0, 0, speed along, across its heading).
The default ("world") is highway-env's semantics, unchanged; the env with the option passes
gymnasium's and SB3's env checkers, wrapped or not.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from glk_env.envs.observation import KinematicsObservation
from glk_env.envs.replay import CitySimReplayEnv
from glk_env.predictors.base import Prediction, time_grid
from glk_env.scene import Scene, wrap_angle
from glk_env.wrappers.features import Normalisation, prediction_features, slots_of
from glk_env.wrappers.prediction import PredictionWrapper
from glk_env.wrappers.source import ObservedRows
from tests.test_envs_replay import straight_recording

FEATS = ["presence", "x", "y", "vx", "vy", "heading", "cos_h", "sin_h"]


def _obs(frame: str, **extra) -> KinematicsObservation:
    config = {"vehicles_count": 6, "features": FEATS, "normalize": False, "see_behind": True,
              "frame": frame, **extra}
    return KinematicsObservation(config, lambda: np.random.default_rng(0))


def _turn(xy: np.ndarray, about: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    d = xy - about
    return about + np.stack([c * d[..., 0] - s * d[..., 1], s * d[..., 0] + c * d[..., 1]], -1)


def _vturn(v: np.ndarray, angle: float) -> np.ndarray:
    return _turn(v, np.zeros(2), angle)


@st.composite
def _scenes(draw) -> Scene:
    """2-6 agents within 80 m of the ego (agent 0), distinct distances (the row order)."""
    n = draw(st.integers(2, 6))
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    pos = rng.uniform(-80.0, 80.0, (n, 2)) + rng.uniform(-500.0, 500.0, 2)
    dist = np.sort(np.hypot(*(pos[1:] - pos[0]).T))
    assume(np.all(np.diff(dist) > 1e-3) and dist[0] > 1e-3)
    vel = rng.normal(0.0, 8.0, (n, 2))
    heading = rng.uniform(-np.pi, np.pi, n)
    return Scene.create(pos, vel, heading=heading)


@settings(max_examples=100, deadline=None)
@given(_scenes(), st.floats(-2 * np.pi, 2 * np.pi))
def test_a_scene_turned_about_the_ego_looks_the_same_in_the_ego_frame(scene: Scene,
                                                                      angle: float) -> None:
    turned = Scene.create(_turn(scene.position, scene.position[0], angle),
                          _vturn(scene.velocity, angle), heading=scene.heading + angle)
    obs, ids = _obs("ego"), []
    a = obs.observe(scene, None)
    ids.append(obs.observed_ids.copy())
    b = obs.observe(turned, None)
    ids.append(obs.observed_ids.copy())
    np.testing.assert_array_equal(ids[0], ids[1])
    cols = [FEATS.index(f) for f in ("presence", "x", "y", "vx", "vy", "cos_h", "sin_h")]
    np.testing.assert_allclose(a[:, cols], b[:, cols], atol=2e-4)
    h = FEATS.index("heading")  # equal up to a turn of 2 pi near +-pi
    np.testing.assert_allclose(wrap_angle(a[:, h] - b[:, h]), 0.0, atol=1e-5)


@settings(max_examples=50, deadline=None)
@given(_scenes())
def test_the_ego_frame_in_closed_form(scene: Scene) -> None:
    """Ego row (1, 0, 0, v along, v across, 0, 1, 0); other rows the world differences
    rotated by minus the ego's heading; turned back, they are the world frame's rows."""
    ego, world = _obs("ego").observe(scene, None), _obs("world").observe(scene, None)
    h0 = scene.heading[0]
    c, s = np.cos(h0), np.sin(h0)
    v0 = scene.velocity[0]
    np.testing.assert_allclose(ego[0], [1, 0, 0, c * v0[0] + s * v0[1], -s * v0[0] + c * v0[1],
                                        0, 1, 0], atol=1e-5)
    present = ego[1:, 0] > 0
    for col in (1, 3):
        back = _vturn(ego[1:, col : col + 2].astype(np.float64), h0)
        np.testing.assert_allclose(back[present], world[1:, col : col + 2][present],
                                   rtol=1e-5, atol=1e-3)
    rows = ego[:, 0] > 0
    rel = wrap_angle(world[rows, 5].astype(np.float64) - h0)
    np.testing.assert_allclose(np.cos(ego[rows, 5]), np.cos(rel), atol=1e-5)


def test_the_default_frame_is_highway_envs() -> None:
    """No `frame` key and `frame: world` give the same rows, world differences unrotated."""
    scene = Scene.create(np.array([[10.0, 5.0], [20.0, 5.0], [10.0, 15.0]]),
                         np.array([[0.0, 3.0], [1.0, 0.0], [0.0, 0.0]]))
    default = KinematicsObservation({"features": FEATS, "normalize": False},
                                    lambda: np.random.default_rng(0))
    a = default.observe(scene, None)
    b = _obs("world", vehicles_count=5, see_behind=False).observe(scene, None)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(a[0, 1:5], [10.0, 5.0, 0.0, 3.0])
    np.testing.assert_allclose(a[1, 1:5], [10.0, 0.0, 1.0, -3.0])  # agent 1, to the right
    np.testing.assert_allclose(a[2, 1:5], [0.0, 10.0, 0.0, -3.0])  # agent 2, ahead
    assert default.frame == "world"
    # the ego heads +y (pi / 2): agent 1 is 10 m to its right, agent 2 10 m ahead
    e = _obs("ego", vehicles_count=5, see_behind=False).observe(scene, None)
    np.testing.assert_allclose(e[0, 1:6], [0.0, 0.0, 3.0, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(e[1, 1:6], [0.0, -10.0, -3.0, -1.0, -np.pi / 2], atol=1e-5)
    np.testing.assert_allclose(e[2, 1:5], [10.0, 0.0, -3.0, 0.0], atol=1e-5)


@pytest.mark.parametrize("config, match", [
    ({"frame": "body"}, "frame"),
    ({"frame": "ego", "absolute": True}, "absolute"),
])
def test_bad_frames_are_value_errors(config, match) -> None:
    with pytest.raises(ValueError, match=match):
        KinematicsObservation.validate_config(config)


def _prediction(scene: Scene, angle: float, about: np.ndarray) -> Prediction:
    """A glk-like prediction of `scene` (straight lines, growing covariance with a cross
    term), turned by `angle` about `about`."""
    times = time_grid(3.0, 0.5)
    n = scene.num_agents
    xy = scene.position[:, None, :] + scene.velocity[:, None, :] * times[None, :, None]
    base = np.array([[2.0, 0.7], [0.7, 0.5]])
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    mean = np.zeros((n, 1, times.size, 4))
    mean[:, 0, :, :2] = _turn(xy, about, angle)
    cov = np.zeros((n, 1, times.size, 4, 4))
    cov[:, 0, :, :2, :2] = times[None, :, None, None] * (rot @ base @ rot.T)
    return Prediction(scene.ids, times, mean, cov, np.ones((n, 1)), np.ones((n, 1), bool),
                      np.full((n, 1), -1))


@settings(max_examples=60, deadline=None)
@given(_scenes(), st.floats(-2 * np.pi, 2 * np.pi), st.sampled_from(["numba", "numpy"]))
def test_prediction_features_turned_about_the_ego_are_the_same(scene: Scene, angle: float,
                                                               backend: str) -> None:
    turned = Scene.create(_turn(scene.position, scene.position[0], angle),
                          _vturn(scene.velocity, angle), heading=scene.heading + angle)
    norm = Normalisation(xy_range=np.array([[-50.0, 50.0], [-50.0, 50.0]]), frame="ego")
    horizons = np.array([0.7, 1.0, 3.0])
    observed = ObservedRows(np.concatenate([scene.ids[:1], scene.ids[1:][::-1]]))
    out = []
    for sc, ang in ((scene, 0.0), (turned, angle)):
        slots = slots_of(sc, observed, scene.num_agents, backend=backend)
        out.append(prediction_features(_prediction(scene, ang, scene.position[0]), slots,
                                       horizons, sc.position, norm, backend=backend))
    np.testing.assert_allclose(out[0], out[1], atol=2e-5)
    # ego frame: the ego's own displacement is along its heading; std is rotation-free
    ego_slot = 0
    h0 = scene.heading[0]
    v0 = scene.velocity[0]
    along = 3.0 * (np.cos(h0) * v0[0] + np.sin(h0) * v0[1]) / 50.0
    np.testing.assert_allclose(out[0][ego_slot, 2, 1], np.clip(along, -1, 1), atol=1e-5)


def test_world_frame_features_are_unchanged_by_the_heading() -> None:
    """In the world frame the heading is unused: the features equal those of heading 0."""
    scene = Scene.create(np.array([[0.0, 0.0], [10.0, 2.0]]), np.array([[5.0, 0.0], [0.0, 3.0]]),
                         heading=np.array([1.0, 0.2]))
    pred = _prediction(scene, 0.0, np.zeros(2))
    slots = slots_of(scene, ObservedRows(scene.ids), 2)
    assert slots.heading == 1.0
    zero = slots_of(Scene.create(scene.position, scene.velocity, heading=np.zeros(2)),
                    ObservedRows(scene.ids), 2)
    norm = Normalisation()
    np.testing.assert_array_equal(prediction_features(pred, slots, np.array([1.0]),
                                                      scene.position, norm),
                                  prediction_features(pred, zero, np.array([1.0]),
                                                      scene.position, norm))


def test_ego_frame_needs_relative_positions() -> None:
    with pytest.raises(ValueError, match="relative"):
        Normalisation(relative=False, frame="ego")
    with pytest.raises(ValueError, match="frame"):
        Normalisation(frame="body")


def _env(frame: str) -> CitySimReplayEnv:
    return CitySimReplayEnv({"recording": straight_recording(), "duration": 3.0,
                             "action": {"type": "DiscreteMetaAction"}, "reactive": "idm",
                             "observation": {"type": "Kinematics", "frame": frame,
                                             "features_range": {"x": [-50, 50],
                                                                "y": [-50, 50]}}})


def test_the_replay_env_with_the_ego_frame_passes_the_env_checkers() -> None:
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(_env("ego"), skip_render_check=True)
        sb3_check_env(_env("ego"), warn=False)
        wrapped = PredictionWrapper(_env("ego"), horizons_s=(1.0, 2.0), score=("cv",))
        check_env(wrapped, skip_render_check=True)
        sb3_check_env(wrapped, warn=False)
    obs, _ = wrapped.reset(seed=0)
    assert wrapped.observation_space.contains(obs)
    assert wrapped.source.glk_layout().frame == "ego"


def test_the_wrapper_features_follow_the_env_frame() -> None:
    """The straight recording runs along +x, so ego and world frame agree up to the ego's
    heading; the base rows 1: and the feature displacements turn alike."""
    env = PredictionWrapper(_env("ego"), horizons_s=(1.0,), score=(), dict_obs=True)
    obs, _ = env.reset(seed=0)
    base = env.unwrapped
    h0 = float(base.glk_scene().heading[env.last_observed_rows[0]])
    world = PredictionWrapper(_env("world"), horizons_s=(1.0,), score=(), dict_obs=True)
    wobs, _ = world.reset(seed=0)
    c, s = np.cos(h0), np.sin(h0)
    px, py = wobs["predictions"][:, 0, 1], wobs["predictions"][:, 0, 2]
    np.testing.assert_allclose(obs["predictions"][:, 0, 1], c * px + s * py, atol=1e-5)
    np.testing.assert_allclose(obs["predictions"][:, 0, 2], -s * px + c * py, atol=1e-5)
    np.testing.assert_allclose(obs["observation"][0, 1:3], 0.0)


def test_the_ego_run_config_observes_in_the_ego_frame() -> None:
    """`citysim_replay_reactive_ego_ppo.yaml` (`rl_compare.py --envs replay-reactive-ego`):
    the base rows and the `+glk-cv` features are in the ego frame; the world config is not."""
    from pathlib import Path

    from agents.config import load_config
    from agents.envs import make_env
    from experiments.rl_compare import ENVS

    root = Path(__file__).resolve().parents[1] / "agents" / "configs"
    assert ENVS["replay-reactive-ego"] == "citysim_replay_reactive_ego_ppo.yaml"
    for name, frame in (("citysim_replay_reactive_ego_ppo.yaml", "ego"),
                        ("citysim_replay_reactive_ppo.yaml", "world")):
        cfg = load_config(root / name, ["observation.variant=+glk-cv"])
        env = make_env(cfg["env"]["id"], cfg["env"]["config"], cfg["observation"],
                       score_online=False)
        obs, _ = env.reset(seed=0)
        assert env.unwrapped.observation_type.frame == frame
        assert env.source.glk_layout().frame == frame
        if frame == "ego":
            assert np.all(obs[1:3] == 0.0)  # the ego row's x, y
