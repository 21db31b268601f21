"""PredictionWrapper on highway-env: feature values, Kinematics ordering, scoring in info,
checkers, vector envs, rendering, construction errors."""

from __future__ import annotations

import warnings
from typing import ClassVar

import gymnasium as gym
import highway_env  # noqa: F401  (registers the envs)
import numpy as np
import pytest
from conftest import ExactCV

from glk_env.predictors import available
from glk_env.predictors.base import register
from glk_env.wrappers.prediction import PredictionWrapper

_TestCV = ExactCV


class _Counting(_TestCV):
    def __init__(self) -> None:
        self.observed: list[float] = []
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1
        self.observed = []

    def observe(self, scene) -> None:
        self.observed.append(scene.time)


if "_test-cv" not in available():
    register("_test-cv")(_TestCV)
    register("_test-count")(_Counting)
    register("_test-cv2")(_TestCV)

CV = "_test-cv"
SCORE = ("_test-cv", "_test-cv2")


def _make(env_id="highway-fast-v0", config=None, **kwargs):
    env = gym.make(env_id, config=config or {})
    kwargs.setdefault("predictor", CV)
    kwargs.setdefault("score", SCORE)
    return PredictionWrapper(env, **kwargs)


def _place(env, states):
    """Keep only len(states) vehicles (ego first) and set (x, y, speed, heading) by hand."""
    road = env.unwrapped.road
    ego = env.unwrapped.vehicle
    others = [v for v in road.vehicles if v is not ego][: len(states) - 1]
    road.vehicles[:] = [ego, *others]
    for v, (x, y, speed, heading) in zip(road.vehicles, states, strict=True):
        v.position = np.array([x, y], dtype=float)
        v.speed = float(speed)
        v.heading = float(heading)
    return road.vehicles


def _lmap(v, lo, hi):
    return np.clip(-1.0 + (v - lo) * 2.0 / (hi - lo), -1.0, 1.0)


# --------------------------------------------------------------------------- features
@pytest.mark.parametrize("model", ["cv", CV])
def test_cv_features_on_hand_placed_vehicles_equal_kinematics_normalisation(model):
    w = _make(predictor=model, horizons_s=(1.0, 2.0, 3.0), include_std=True)
    w.reset(seed=1)
    states = [(100.0, 4.0, 20.0, 0.0), (130.0, 0.0, 25.0, 0.0), (95.0, 8.0, 30.0, 0.0),
              (110.0, 4.0, 10.0, 0.1), (60.0, 0.0, 20.0, 0.0)]
    _place(w.unwrapped, states)
    feats = w.current_features()
    fr = w.unwrapped.observation_type.features_range
    (xlo, xhi), (ylo, yhi) = fr["x"], fr["y"]
    assert feats.shape == (5, 3, 5)
    # Kinematics' order: ego, then by |lane distance|: 95 (5 m), 110 (10 m), 130 (30 m); the
    # car at 60 m is more than 2 lengths behind and see_behind is False: not observed
    base_obs = w.unwrapped.observation_type.observe()
    ego_x, ego_y = states[0][:2]
    expected_order = [0, 2, 3, 1]
    np.testing.assert_allclose(
        base_obs[1:4, 1], _lmap(np.array([states[i][0] for i in expected_order[1:]]) - ego_x,
                                xlo, xhi), rtol=1e-6)
    for slot, i in enumerate(expected_order):
        x, y, v, th = states[i]
        for k, h in enumerate((1.0, 2.0, 3.0)):
            px = x + v * np.cos(th) * h - ego_x
            py = y + v * np.sin(th) * h - ego_y
            assert feats[slot, k, 0] == 1.0
            assert feats[slot, k, 1] == pytest.approx(_lmap(px, xlo, xhi), abs=1e-6)
            assert feats[slot, k, 2] == pytest.approx(_lmap(py, ylo, yhi), abs=1e-6)
            if model != CV:
                continue
            # std sqrt(h) m scaled by the half range
            assert feats[slot, k, 3] == pytest.approx(np.sqrt(h) / (0.5 * (xhi - xlo)), rel=1e-5)
            assert feats[slot, k, 4] == pytest.approx(np.sqrt(h) / (0.5 * (yhi - ylo)), rel=1e-5)
    np.testing.assert_array_equal(feats[4], 0.0)  # empty slot


def test_absolute_option_gives_world_positions():
    w = _make(config={"observation": {"type": "Kinematics", "absolute": True,
                                      "normalize": False}}, horizons_s=(2.0,))
    w.reset(seed=0)
    _place(w.unwrapped, [(50.0, 0.0, 20.0, 0.0), (70.0, 4.0, 10.0, 0.0)])
    feats = w.current_features()
    np.testing.assert_allclose(feats[0, 0, 1:3], [90.0, 0.0], rtol=1e-6)
    np.testing.assert_allclose(feats[1, 0, 1:3], [90.0, 4.0], rtol=1e-6)
    assert np.all(np.isinf(w.observation_space.high[-2:]))  # unnormalised: unbounded


def test_empty_road_stays_finite():
    w = _make(include_std=True)
    w.reset(seed=0)
    _place(w.unwrapped, [(0.0, 0.0, 0.0, 0.0)])  # the ego alone, standing still
    feats = w.current_features()
    assert np.all(np.isfinite(feats))
    assert feats[0, 0, 0] == 1.0 and np.all(feats[1:] == 0.0)


@pytest.mark.parametrize(
    ("env_id", "order"),
    [("highway-fast-v0", "sorted"), ("highway-fast-v0", "shuffled"),
     ("intersection-v0", "sorted"), ("roundabout-v0", "sorted")],
)
def test_slots_follow_kinematics_rows(env_id, order):
    k = 7
    config = {"observation": {"type": "Kinematics", "vehicles_count": k, "order": order}}
    if env_id == "intersection-v0":  # its own Kinematics options: absolute, fixed ranges
        config = {"observation": {**gym.make(env_id).unwrapped.config["observation"],
                                  "vehicles_count": k}}
    w = _make(env_id, config=config, horizons_s=(1.0,))
    obs, _ = w.reset(seed=3)
    obs_type = w.unwrapped.observation_type
    fr, nf, absolute = obs_type.features_range, len(obs_type.features), obs_type.absolute
    checked = 0
    for _ in range(3):
        base = obs[: k * nf].reshape(k, nf)
        rows = w.last_observed_rows
        scene = w.last_scene
        present = rows >= 0
        assert present[0] and np.array_equal(present, base[:, 0] == 1)
        xy = scene.position[rows[present][1:]]
        if not absolute:
            xy = xy - scene.position[rows[0]]
        np.testing.assert_allclose(base[present][1:, 1], _lmap(xy[:, 0], *fr["x"]), atol=1e-6)
        np.testing.assert_allclose(base[present][1:, 2], _lmap(xy[:, 1], *fr["y"]), atol=1e-6)
        checked += xy.shape[0]
        obs, _, terminated, truncated, _ = w.step(1)
        if terminated or truncated:
            break
    assert checked > 0


def test_rows_stay_paired_when_the_env_changes_the_road_after_observing():
    # intersection-v0 removes and spawns vehicles at the end of `step`, after its
    # observation: listing the road afterwards paired rows with other vehicles' futures
    config = {"observation": {"type": "Kinematics", "vehicles_count": 6, "absolute": False,
                              "normalize": False, "features": ["presence", "x", "y"]},
              "duration": 13}
    checked = 0
    for seed in (0, 1, 2):
        w = PredictionWrapper(gym.make("intersection-v0", config=config), predictor="cv",
                              score=(), horizons_s=(0.1, 1.0), dict_obs=True,
                              include_std=False)
        obs, _ = w.reset(seed=seed)
        for _ in range(12):
            base, pred = obs["observation"], obs["predictions"]
            for k in range(1, 6):  # row 0 is the ego: absolute in highway-env's own row
                if base[k, 0] == 1 and pred[k, 0, 0] == 1:
                    # 0.1 s ahead of the very vehicle of the row: within a few metres
                    assert np.hypot(*(pred[k, 0, 1:3] - base[k, 1:3])) < 3.0, (seed, k)
                    checked += 1
                assert not (pred[k, 0, 0] == 1 and base[k, 0] == 0)
            obs, _, term, trunc, _ = w.step(1)
            if term or trunc:
                break
        w.close()
    assert checked > 50


def test_shuffled_with_empty_rows_in_the_middle():
    config = {"observation": {"type": "Kinematics", "vehicles_count": 6, "order": "shuffled"}}
    w = _make(config=config, horizons_s=(1.0,))
    w.reset(seed=5)
    _place(w.unwrapped, [(100.0, 4.0, 20.0, 0.0), (120.0, 0.0, 25.0, 0.0),
                         (140.0, 8.0, 30.0, 0.0)])
    fr = w.unwrapped.observation_type.features_range
    for _ in range(4):  # several permutations
        base = w.unwrapped.observation_type.observe()
        w.current_features(base)
        rows = w.last_observed_rows
        np.testing.assert_array_equal(rows >= 0, base[:, 0] == 1)
        x = w.last_scene.position[rows[rows >= 0], 0] - 100.0
        # row 0 is the ego, which Kinematics reports in absolute coordinates
        np.testing.assert_allclose(base[base[:, 0] == 1, 1][1:], _lmap(x[1:], *fr["x"]),
                                   atol=1e-6)


def test_non_kinematics_observation_uses_nearest_vehicles():
    w = _make("racetrack-v0", vehicles=3, horizons_s=(1.0,))
    w.reset(seed=0)
    rows = w.last_observed_rows
    scene = w.last_scene
    assert rows[0] == 0  # the ego
    d = np.hypot(*(scene.position - scene.position[0]).T)
    got = d[rows[rows >= 0][1:]]
    others = np.sort(d[1:])
    np.testing.assert_allclose(got, others[: got.size])


def test_dict_obs_layout():
    w = _make(dict_obs=True, horizons_s=(1.0, 2.0), include_std=False)
    obs, _ = w.reset(seed=0)
    assert set(obs) == {"observation", "predictions"}
    assert obs["predictions"].shape == (5, 2, 3)
    assert w.observation_space.contains(obs)


# --------------------------------------------------------------------------- scoring
def test_stateful_models_observe_every_step_once_per_name():
    w = _make(predictor="_test-count", score=("_test-count", CV))
    w.reset(seed=0)
    model = w._models["_test-count"]
    resets = model.resets
    for _ in range(2):
        w.step(1)
    assert model.observed == [0.0, 1.0, 2.0]
    w.reset(seed=1)
    assert model.resets == resets + 1 and model.observed == [0.0]


def test_info_prediction_and_episode_summary_on_truncation():
    w = _make(config={"duration": 3}, horizons_s=(1.0, 2.0))
    _, info = w.reset(seed=0)
    assert info["prediction"][CV]["pending"] > 0
    truncated = False
    steps = 0
    while not truncated:
        _, _, terminated, truncated, info = w.step(1)
        steps += 1
        assert not terminated
        if not truncated:
            assert "prediction_episode" not in info
    assert steps == 3
    report = info["prediction"]
    assert set(report) == set(SCORE)  # model names only, never the summary beside them
    assert report[CV]["complete"] > 0 and report[CV]["ade"] >= 0
    summary = info["prediction_episode"]
    assert set(summary) == set(SCORE)
    for name in SCORE:
        s = summary[name]
        assert {"ade", "fde", "miss_rate", "nll", "complete", "incomplete"} <= set(s)
        assert 0.0 <= s["miss_rate"] <= 1.0
        assert s["fde"] >= 0 and np.isfinite(s["nll"])
        assert s["incomplete"] > 0  # the predictions issued in the last 2 s never completed
    assert summary[CV] == summary["_test-cv2"]  # same model, same numbers


def test_episode_summary_on_termination():
    w = _make(horizons_s=(1.0,))
    w.reset(seed=0)
    ego_x = w.unwrapped.vehicle.position[0]
    ego_y = w.unwrapped.vehicle.position[1]
    _place(w.unwrapped, [(ego_x, ego_y, 25.0, 0.0), (ego_x + 6.0, ego_y, 0.0, 0.0)])
    terminated = False
    for _ in range(3):
        _, _, terminated, truncated, info = w.step(1)
        if terminated or truncated:
            break
    assert terminated
    assert set(info["prediction_episode"]) == set(info["prediction"])


# --------------------------------------------------------------------------- checkers
CHECK_ENVS = ["highway-fast-v0", "intersection-v0", "roundabout-v0", "merge-v0",
              "racetrack-v0", "two-way-v0", "u-turn-v0", "exit-v0"]


@pytest.mark.parametrize("env_id", CHECK_ENVS)
def test_env_checkers(env_id):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    # the real models: glk-cv features, cv / ls-cv / glk-cv scored
    w = PredictionWrapper(gym.make(env_id), horizons_s=(1.0, 2.0))
    assert w.include_std
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(w, skip_render_check=True)
        sb3_check_env(w, warn=False)
    obs, _ = w.reset(seed=0)
    assert w.observation_space.contains(obs)


def test_gymnasium_sync_vector_env():
    venv = gym.vector.SyncVectorEnv([lambda: _make(horizons_s=(1.0,)) for _ in range(2)])
    obs, info = venv.reset(seed=0)
    assert obs.shape == (2, 25 + 5 * 3)
    for _ in range(2):
        obs, _, _, _, info = venv.step(np.array([1, 1]))
    assert obs.dtype == np.float32 and np.all(np.isfinite(obs))
    assert "prediction" in info
    venv.close()


@pytest.mark.parametrize("kind", ["dummy", "subproc"])
def test_sb3_vec_envs(kind):
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    fns = [lambda: _make(horizons_s=(1.0,)) for _ in range(2)]
    venv = DummyVecEnv(fns) if kind == "dummy" else SubprocVecEnv(fns, start_method="fork")
    obs = venv.reset()
    assert obs.shape == (2, 40)
    obs, _, _, infos = venv.step(np.array([1, 1]))
    assert np.all(np.isfinite(obs)) and all("prediction" in i for i in infos)
    venv.close()


# --------------------------------------------------------------------------- render
def test_render_draws_paths_on_the_frame():
    env = gym.make("highway-fast-v0", render_mode="rgb_array")
    w = PredictionWrapper(env, predictor="glk-cv", score=(), horizons_s=(3.0,))
    w.reset(seed=0)
    frame = w.render()
    plain = env.render()
    assert frame.shape == plain.shape and frame.dtype == np.uint8
    from glk_env.render.draw import ELLIPSE_COLOR, PATH_COLOR

    assert np.any(np.all(frame == PATH_COLOR, axis=-1))
    assert np.any(np.all(frame == ELLIPSE_COLOR, axis=-1))
    assert not np.any(np.all(plain == PATH_COLOR, axis=-1))


def test_render_hides_crashed_and_removed_vehicles_and_adds_a_legend():
    from glk_env.render.draw import PATH_COLOR, world_to_pixel

    env = gym.make("highway-fast-v0", render_mode="rgb_array")
    w = PredictionWrapper(env, predictor="glk-cv", score=(), horizons_s=(3.0,))
    w.reset(seed=0)
    w.step(1)
    base = w.unwrapped
    ego = base.vehicle
    others = [v for v in base.road.vehicles if v is not ego]
    crashed, removed = others[0], others[1]
    assert w.source.glk_hidden_ids(w.last_scene).size == 0
    plain = env.render()
    frame = w.render()
    # the legend: a light tile in the bottom-left corner of the frame
    assert np.all(plain[-20:-6, 6:60] < 150) and np.mean(frame[-20:-6, 6:60]) > 200

    def path_pixels(frame, vehicle):
        """PATH_COLOR pixels within 1 px of the vehicle's predicted positions."""
        surface = base.viewer.sim_surface
        row = int(np.flatnonzero(w.last_scene.ids == w.source.adapter.id_of(vehicle))[0])
        xy = w.last_prediction.mean[row, 0, 5:, :2]
        px = np.floor(world_to_pixel(xy, surface.origin, surface.scaling)).astype(int)
        h, wd = frame.shape[:2]
        ok = (px[:, 0] >= 1) & (px[:, 0] < wd - 1) & (px[:, 1] >= 1) & (px[:, 1] < h - 1)
        return sum(int(np.all(frame[r - 1 : r + 2, c - 1 : c + 2] == PATH_COLOR, axis=-1).sum())
                   for c, r in px[ok])

    assert path_pixels(frame, crashed) > 0 and path_pixels(frame, removed) > 0
    crashed.crashed = True  # made here: a crash and a removal after the prediction was made
    base.road.vehicles.remove(removed)
    ids = {w.source.adapter.id_of(crashed), w.source.adapter.id_of(removed)}
    assert set(w.source.glk_hidden_ids(w.last_scene).tolist()) == ids
    frame = w.render()
    assert path_pixels(frame, crashed) == 0 and path_pixels(frame, removed) == 0
    assert np.any(np.all(frame == PATH_COLOR, axis=-1))  # the others keep theirs


# --------------------------------------------------------------------------- errors
@pytest.mark.parametrize(
    ("kwargs", "word"),
    [
        ({"predictor": "nope"}, "available"),
        ({"score": ("nope",)}, "score"),
        ({"horizons_s": (0.0, 1.0)}, "horizons_s"),
        ({"horizons_s": (2.0, 1.0)}, "sorted"),
        ({"horizons_s": (1.0, 1.0)}, "unique"),
        ({"horizons_s": (100.0,)}, "duration"),
        ({"vehicles": 0}, "vehicles"),
        ({"dt": -0.1}, "dt"),
        ({"score_every": 0}, "score_every"),
    ],
)
def test_bad_arguments(kwargs, word):
    with pytest.raises(ValueError, match=word):
        _make(**kwargs)


@pytest.mark.parametrize(
    ("config", "kwargs", "message"),
    [
        # highway-fast-v0 steps 1 s: a 0.5 s score horizon never meets its truth
        ({}, {"horizons_s": (0.5,)}, r"shorter than one env step \(1 s at policy_frequency=1 Hz\)"),
        # on a 4 s model grid, a 1 s horizon is predicted to 4 s: past a 3 s episode
        ({"duration": 3}, {"horizons_s": (1.0,), "dt": 4.0},
         r"score_horizon_s=1.0 \(on the dt=4.0 s grid: 4 s\) is beyond the episode duration 3 s"),
        ({"observation": {"type": "Kinematics", "order": "shuffled",
                          "features": ["presence", "cos_h", "sin_h"]}}, {},
         "order='shuffled' needs 'x' and 'y' among the Kinematics features"),
        ({}, {"predictor_params": {"glk-cvv": {}}}, r"predictor_params: unknown model\(s\) "
                                                    r"\['glk-cvv'\]"),
    ],
    ids=["below-one-step", "grid-past-duration", "shuffled-without-xy", "params-typo"],
)
def test_settings_the_env_cannot_serve_are_refused(config, kwargs, message):
    with pytest.raises(ValueError, match=message):
        _make(config=config, **kwargs)


def test_scalar_horizon_and_single_score_name_are_accepted():
    w = _make(horizons_s=2.0, score=CV)
    assert w.horizons_s.tolist() == [2.0] and w.score_names == (CV,)
    w.close()


def test_score_horizons_between_env_steps_warn():
    with pytest.warns(UserWarning, match=r"score horizons \[1.5\] s fall between env steps"):
        _make(horizons_s=(1.0, 1.5)).close()


def test_reset_after_reconfiguring_the_env_is_an_error():
    w = _make()
    w.reset(seed=0)
    w.unwrapped.configure({"observation": {"type": "Kinematics", "vehicles_count": 8}})
    with pytest.raises(ValueError, match=r"reconfigured after the wrapper was built.*"
                                         r"vehicles_count: 5 -> 8"):
        w.reset(seed=0)
    w.close()


class _ExtraRow(gym.ObservationWrapper):
    """An env whose observations carry one row more than its own space declares."""

    def observation(self, observation):
        return np.concatenate([observation, observation[-1:]], axis=0)


@pytest.mark.parametrize("count", [1, 5])
def test_observation_that_breaks_its_own_space_is_an_error(count):
    # the broken observation is made here, whatever the installed highway-env does
    env = _ExtraRow(gym.make("highway-fast-v0", config={
        "observation": {"type": "Kinematics", "vehicles_count": count}}))
    w = PredictionWrapper(env, predictor=CV, score=SCORE)
    message = rf"shape \({count + 1}, 5\) for its observation space of shape \({count}, 5\)"
    with pytest.raises(ValueError, match=message) as info:
        w.reset(seed=0)
    # the vehicles_count=1 hint names the old upstream behaviour only where it applies
    assert ("vehicles_count=1" in str(info.value)) == (count == 1)
    w.close()


def test_an_observation_that_fits_its_space_passes_with_one_vehicle():
    w = _make(config={"observation": {"type": "Kinematics", "vehicles_count": 1}})
    obs, _ = w.reset(seed=0)
    assert w.observation_space.contains(obs)
    w.close()


# --------------------------------------------------------------------------- replay-like env
class _ReplayLike(gym.Env):
    """Exposes the scene itself, like the CitySim replay env: three cars at constant speed."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (3, 5), np.float32)
    action_space = gym.spaces.Discrete(2)
    metadata: ClassVar[dict] = {"render_modes": []}

    def __init__(self) -> None:
        self.config = {"duration": 4.0}
        self.t = 0.0
        self.pos0 = np.array([[0.0, 0.0], [10.0, 3.5], [-20.0, 0.0]])
        self.vel = np.array([[10.0, 0.0], [8.0, 0.0], [12.0, 1.0]])

    def glk_scene(self):
        from glk_env.scene import Scene

        return Scene.create(self.pos0 + self.t * self.vel, self.vel,
                            ids=np.array([10, 20, 30]), time=self.t)

    def glk_observed_ids(self):
        return np.array([20, 10])  # the ego (20) first

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0.0
        return np.zeros((3, 5), np.float32), {}

    def step(self, action):
        self.t += 0.5
        return np.zeros((3, 5), np.float32), 0.0, False, self.t >= 4.0, {}


def test_replay_like_env_supplies_scene_and_observed_ids():
    w = PredictionWrapper(_ReplayLike(), predictor=CV, score=(CV,), horizons_s=(1.0, 2.0),
                          vehicles=3, include_std=False)
    obs, _ = w.reset(seed=0)
    feats = obs[15:].reshape(3, 2, 3)
    d = 200.0  # +-PERCEPTION_DISTANCE default for envs without Kinematics
    np.testing.assert_allclose(feats[0, :, 1], np.array([8.0, 16.0]) / d, atol=1e-7)
    np.testing.assert_allclose(feats[1, :, 1:3], np.array([[0.0, -3.5], [10.0, -3.5]]) / d,
                               atol=1e-7)
    np.testing.assert_array_equal(feats[2], 0.0)
    truncated = False
    while not truncated:
        _, _, _, truncated, info = w.step(0)
    summary = info["prediction_episode"][CV]
    assert summary["complete"] == 3 * 5  # issued at 0 .. 2 s, horizon 2 s, 3 agents
    assert summary["ade"] == pytest.approx(0.0, abs=1e-9)


def test_replay_slots_beyond_vehicles_count_take_the_next_nearest():
    import glk_env.envs  # noqa: F401  (registers the replay env)
    from glk_env.envs import REPLAY_ENV_ID

    env = gym.make(REPLAY_ENV_ID, config={"duration": 3.0, "start": "first",
                                          "observation": {"type": "Kinematics",
                                                          "vehicles_count": 3}})
    w = PredictionWrapper(env, vehicles=6, score=())
    w.reset(seed=0)
    scene, rows = w.last_scene, w.last_observed_rows
    base = env.unwrapped
    observed = base.glk_observed_ids()
    assert observed.size == 3 and np.all(observed >= 0)
    np.testing.assert_array_equal(scene.ids[rows[:3]], observed)
    # the extra slots: the next vehicles by distance (the observation's "sorted" rule)
    dist = np.hypot(*(scene.position - scene.position[0]).T)
    rest = np.setdiff1d(np.arange(scene.num_agents), rows[:3])
    want = rest[np.argsort(dist[rest], kind="stable")][:3]
    assert want.size == 3
    np.testing.assert_array_equal(rows[3:], want)
    w.close()


def test_citysim_replay_env_plugs_in():
    import glk_env.envs  # noqa: F401  (registers the replay env)
    from glk_env.envs import REPLAY_ENV_ID

    env = gym.make(REPLAY_ENV_ID, config={"duration": 2.0, "policy_frequency": 2},
                   render_mode="rgb_array")
    w = PredictionWrapper(env, horizons_s=(0.5, 1.0))
    obs, _ = w.reset(seed=0)
    base = env.unwrapped
    nf = len(base.observation_type.features)
    k = base.observation_type.vehicles_count
    observed = base.glk_observed_ids()
    rows = w.last_observed_rows
    np.testing.assert_array_equal(rows >= 0, observed >= 0)
    np.testing.assert_array_equal(w.last_scene.ids[rows[rows >= 0]], observed[observed >= 0])
    assert np.array_equal(obs[: k * nf].reshape(k, nf)[:, 0] == 1, rows >= 0)
    truncated = False
    while not truncated:
        obs, _, terminated, truncated, info = w.step(0)
        assert w.observation_space.contains(obs)
        if terminated:
            break
    assert info["prediction_episode"]["glk-cv"]["complete"] > 0
    frame = w.render()
    from glk_env.render.draw import PATH_COLOR

    assert np.any(np.all(frame == PATH_COLOR, axis=-1))


# --------------------------------------------------------------------------- drawing
def test_draw_polyline_and_ellipse_closed_forms():
    from glk_env.render.draw import affine_jacobian, draw_ellipses, draw_polylines

    frame = np.zeros((20, 30, 3), np.uint8)
    draw_polylines(frame, np.array([[[2.0, 5.0], [10.0, 5.0], [10.0, 9.0]]]), (255, 0, 0))
    hit = np.argwhere(frame[..., 0] == 255)  # (row, col)
    expected = {(5, c) for c in range(2, 11)} | {(r, 10) for r in range(5, 10)}
    assert {tuple(p) for p in hit} == expected

    frame = np.zeros((40, 40, 3), np.uint8)
    draw_ellipses(frame, np.array([[20.0, 20.0]]), np.array([[[64.0, 0.0], [0.0, 16.0]]]),
                  (0, 255, 0))
    rows, cols = np.nonzero(frame[..., 1] == 255)
    # 1-sigma ellipse: semi-axes 8 px along columns, 4 px along rows
    assert cols.min() == 12 and cols.max() in (27, 28)
    assert rows.min() == 16 and rows.max() in (23, 24)
    r = ((cols + 0.5 - 20) / 8) ** 2 + ((rows + 0.5 - 20) / 4) ** 2
    assert np.all(np.abs(np.sqrt(r) - 1) < 0.35)
    # samples outside the frame are dropped, not wrapped
    draw_polylines(frame, np.array([[[-50.0, -50.0], [-10.0, -10.0]]]))
    jac = affine_jacobian(lambda xy: (xy - [1.0, 2.0]) * 3.0, np.array([5.0, 5.0]))
    np.testing.assert_allclose(jac, 3.0 * np.eye(2))


@pytest.mark.parametrize(("predictor", "score"), [("glk-idm", ("ls-idm",)),
                                                  ("glk-cv-mm", ("ls-cv-mm", "cv-turn"))])
def test_real_stateful_and_multimodal_models(predictor, score):
    w = _make(predictor=predictor, score=score, horizons_s=(1.0, 2.0))
    obs, _ = w.reset(seed=0)
    for _ in range(3):
        obs, _, _, _, info = w.step(1)
    assert w.observation_space.contains(obs)
    for name in score:
        assert info["prediction"][name]["complete"] > 0
        assert info["prediction"][name]["ade"] >= 0
