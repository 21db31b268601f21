"""The CitySim replay env: API checks, modes, determinism, exact replay, rewards, errors."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from hypothesis import given, settings
from hypothesis import strategies as st

import glk_env  # noqa: F401  (registers the env)
from glk_env.data.recording import Recording
from glk_env.envs import REPLAY_ENV_ID
from glk_env.envs.observation import KinematicsObservation
from glk_env.envs.replay import CitySimReplayEnv
from glk_env.geometry.lane_map import LaneMap
from glk_env.scene import Scene

LANE_W = 3.5
FPS = 10.0


def _columns(tracks: list[tuple[np.ndarray, np.ndarray, np.ndarray]], frame0: int = 0):
    """tracks: (frames [T], xy [T, 2], v [T, 2]) per agent -> Recording columns."""
    f, a, x, y, vx, vy = [], [], [], [], [], []
    for k, (fr, xy, v) in enumerate(tracks):
        f.append(fr + frame0)
        a.append(np.full(fr.size, k))
        x.append(xy[:, 0])
        y.append(xy[:, 1])
        vx.append(v[:, 0])
        vy.append(v[:, 1])
    return [np.concatenate(c) for c in (f, a, x, y, vx, vy)]


def straight_recording(duration_s: float = 12.0, per_lane: int = 3) -> Recording:
    """Two lanes along +x (y = 0 and y = 3.5), cars 20 m apart at 10 / 11 m/s.

    Lane 0: agents 0, 1, 2 at x = 0, 20, 40; lane 1: agents 3, 4, 5 at x = 12, 32, 52 (t = 0).
    """
    t = np.arange(round(duration_s * FPS)) / FPS
    tracks = []
    for lane in range(2):
        for k in range(per_lane):
            v = 10.0 + lane
            xy = np.stack([k * 20.0 + lane * 12.0 + v * t, np.full(t.size, lane * LANE_W)], axis=1)
            tracks.append((np.arange(t.size), xy, np.tile([v, 0.0], (t.size, 1))))
    cols = _columns(tracks)
    lanes = LaneMap.from_polylines([[[-100.0, k * LANE_W], [600.0, k * LANE_W]] for k in range(2)])
    r = cols[0].size
    return Recording.from_columns("straight", FPS, *cols, length=np.full(r, 4.5),
                                  width=np.full(r, 1.8), lanes=lanes)


def curve_recording(duration_s: float = 10.0) -> Recording:
    """Three cars on a 50 m radius circle (counter-clockwise), 8 m/s, 15 m apart."""
    radius, v = 50.0, 8.0
    t = np.arange(round(duration_s * FPS)) / FPS
    tracks = []
    for k in range(3):
        phi = (k * 15.0 + v * t) / radius
        xy = radius * np.stack([np.cos(phi), np.sin(phi)], axis=1)
        vel = v * np.stack([-np.sin(phi), np.cos(phi)], axis=1)
        tracks.append((np.arange(t.size), xy, vel))
    cols = _columns(tracks)
    phi = np.linspace(0, 2 * np.pi, 200)
    lanes = LaneMap.from_polylines([radius * np.stack([np.cos(phi), np.sin(phi)], axis=1)])
    return Recording.from_columns("curve", FPS, *cols, lanes=lanes)


@pytest.fixture(scope="module")
def straight() -> Recording:
    return straight_recording()


MODES = {
    "log": {"action": "LogReplay"},
    "continuous": {"action": {"type": "ContinuousAction"}},
    "discrete": {"action": {"type": "DiscreteMetaAction"}},
    "idm": {"action": {"type": "ContinuousAction"}, "reactive": "idm"},
}


def make(rec: Recording, render_mode: str | None = None, **config) -> CitySimReplayEnv:
    return CitySimReplayEnv({"recording": rec, "duration": 3.0, **config}, render_mode=render_mode)


# ---------------------------------------------------------------- API conformity
@pytest.mark.parametrize("mode", list(MODES))
def test_gymnasium_check_env(straight: Recording, mode: str) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gym_check_env(make(straight, **MODES[mode]), skip_render_check=True)


def test_gymnasium_check_env_with_render(straight: Recording) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gym_check_env(make(straight, render_mode="rgb_array", screen_width=120,
                           screen_height=80))


@pytest.mark.parametrize("mode", list(MODES))
def test_sb3_check_env(straight: Recording, mode: str) -> None:
    from stable_baselines3.common.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(make(straight, **MODES[mode]), warn=True)


def test_gym_make_registered_id(straight: Recording) -> None:
    env = gym.make(REPLAY_ENV_ID, config={"recording": straight, "duration": 1.0})
    assert isinstance(env.unwrapped, CitySimReplayEnv)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (5, 5) and obs.dtype == np.float32
    assert env.observation_space.shape == (5, 5)
    assert env.action_space == gym.spaces.Discrete(1)
    env.close()


def test_default_config_and_configure(straight: Recording) -> None:
    cfg = CitySimReplayEnv.default_config()
    assert cfg["policy_frequency"] == 10 and cfg["observation"]["type"] == "Kinematics"
    env = make(straight)
    env.configure({"policy_frequency": 5, "observation": {"vehicles_count": 3}})
    obs, _ = env.reset(seed=0)
    assert obs.shape == (3, 5)
    assert env.dt == pytest.approx(0.2)
    assert env.metadata["render_fps"] == 5


# ---------------------------------------------------------------- episodes
@pytest.mark.parametrize("mode", ["log", "continuous", "idm"])
def test_same_seed_same_episode(straight: Recording, mode: str) -> None:
    def rollout(seed: int):
        env = make(straight, **MODES[mode])
        env.action_space.seed(seed)
        obs, info = env.reset(seed=seed)
        out = [obs]
        for _ in range(10):
            obs, _, term, trunc, info = env.step(env.action_space.sample())
            out.append(obs)
            if term or trunc:
                break
        return info["ego_id"], np.stack(out)

    ego_a, obs_a = rollout(3)
    ego_b, obs_b = rollout(3)
    assert ego_a == ego_b
    np.testing.assert_array_equal(obs_a, obs_b)
    episodes = {(rollout(s)[0], rollout(s)[1][0].tobytes()) for s in range(6)}
    assert len(episodes) > 1  # the seed changes the ego or the start


def test_log_replay_positions_equal_log_exactly() -> None:
    rec = curve_recording()
    env = CitySimReplayEnv({"recording": rec, "ego": 1, "start": "first", "duration": 100.0,
                            "min_ego_track_s": 1.0})
    env.reset(seed=0)
    sl = rec.track_slice(1)
    steps = 0
    while True:
        sc = env.glk_scene()
        frame = round(sc.time * rec.fps)
        row = sl.start + frame  # the track starts at frame 0, one row per frame
        assert sc.ids[0] == 1
        assert sc.position[0, 0] == rec.x[row] and sc.position[0, 1] == rec.y[row]
        assert sc.velocity[0, 0] == rec.vx[row] and sc.heading[0] == rec.heading[row]
        # replayed vehicles are exactly the log too
        for k in sc.ids[1:]:
            r = rec.track_slice(int(k)).start + frame
            assert sc.position[list(sc.ids).index(k), 0] == rec.x[r]
        _, _, term, trunc, _ = env.step(0)
        steps += 1
        assert not term
        if trunc:
            break
    # truncated at the end of the ego's log: 100 frames, 1 frame per step
    assert steps == 99


def test_continuous_zero_action_is_constant_velocity(straight: Recording) -> None:
    env = make(straight, action={"type": "ContinuousAction"}, ego=0, start="first")
    env.reset(seed=0)
    x0 = env.glk_scene().position[0].copy()
    for _ in range(5):
        _, _, term, _, info = env.step(np.zeros(2, dtype=np.float32))
        assert not term
    np.testing.assert_allclose(env.glk_scene().position[0], x0 + np.array([5.0, 0.0]), atol=1e-9)
    assert info["speed"] == pytest.approx(10.0)


def test_continuous_full_throttle_matches_kinematics(straight: Recording) -> None:
    env = make(straight, action={"type": "ContinuousAction"}, ego=0, start="first",
               simulation_frequency=20)
    env.reset(seed=0)
    env.step(np.array([1.0, 0.0], dtype=np.float32))  # a = 5 m/s^2 for 0.1 s in 2 substeps
    # explicit Euler at 20 Hz: x += v dt before v += a dt
    assert env.glk_scene().position[0, 0] == pytest.approx(10.0 * 0.05 + 10.25 * 0.05)
    assert env.glk_scene().speed[0] == pytest.approx(10.5)


def test_discrete_meta_lane_change_and_speed(straight: Recording) -> None:
    # ego 5: the front car of the left lane (y = 3.5), 11 m/s -> target speed 10 m/s
    env = make(straight, action={"type": "DiscreteMetaAction"}, ego=5, start="first",
               duration=8.0)
    env.reset(seed=0)
    assert env.glk_scene().position[0, 1] == pytest.approx(LANE_W)
    env.step(0)  # LANE_LEFT: no lane left of the left lane -> stays
    for _ in range(5):
        env.step(1)
    assert env.glk_scene().position[0, 1] == pytest.approx(LANE_W, abs=0.05)
    env.step(2)  # LANE_RIGHT -> the lane at y = 0
    for _ in range(40):
        _, _, term, _, _ = env.step(1)
        assert not term
    sc = env.glk_scene()
    assert sc.position[0, 1] == pytest.approx(0.0, abs=0.1)
    assert abs(sc.heading[0]) < 0.05
    env.step(3)  # FASTER: 10 -> 15 m/s target
    for _ in range(30):
        env.step(1)
    assert env.glk_scene().speed[0] == pytest.approx(15.0, abs=0.3)


def _stopped_car_recording() -> Recording:
    """Car 0 stands at x = 60; car 1 is logged driving through it at 10 m/s; ego 2 far away."""
    t = np.arange(100) / FPS
    stopped = (np.arange(100), np.tile([60.0, 0.0], (100, 1)), np.zeros((100, 2)))
    v = np.tile([10.0, 0.0], (100, 1))
    through = (np.arange(100), np.stack([10.0 * t, np.zeros(100)], 1), v)
    far = (np.arange(100), np.stack([10.0 * t, np.full(100, 100.0)], 1), v)
    cols = _columns([stopped, through, far])
    r = cols[0].size
    lanes = LaneMap.from_polylines([[[-50.0, 0.0], [300.0, 0.0]], [[-50.0, 100.0], [300.0, 100.0]]])
    return Recording.from_columns("stopped", FPS, *cols, length=np.full(r, 4.0),
                                  width=np.full(r, 2.0), lanes=lanes)


def test_collision_terminates(straight: Recording) -> None:
    rec = _stopped_car_recording()
    # ego = the car logged driving through the stopped one, ContinuousAction with no braking
    env = CitySimReplayEnv({"recording": rec, "ego": 1, "start": "first", "duration": 9.0,
                            "action": {"type": "ContinuousAction"}})
    env.reset(seed=0)
    assert env.glk_crashed_ids().size == 0
    rewards = []
    for _ in range(80):
        _, reward, term, _, info = env.step(np.zeros(2, dtype=np.float32))
        rewards.append(reward)
        if term:
            break
    assert term and info["crashed"] and info["rewards"]["collision_reward"] == 1.0
    # the ego and the stopped car it hit are the crashed ones, not the car 100 m away
    assert env.glk_ego_id() == 1
    assert sorted(env.glk_crashed_ids().tolist()) == [0, 1]
    # front bumper at 60 - 2 - 2 = 56 m: the crash happens once x > 56
    assert env.glk_scene().position[0, 0] == pytest.approx(56.0, abs=1.0 + 1e-9)
    # unnormalised (the default): the crash step costs the collision weight, 5
    assert rewards[-2] - rewards[-1] == pytest.approx(5.0)
    normalised = CitySimReplayEnv({"recording": rec, "ego": 1, "start": "first", "duration": 9.0,
                                   "action": {"type": "ContinuousAction"},
                                   "normalize_reward": True})
    normalised.reset(seed=0)
    scaled = [normalised.step(np.zeros(2, dtype=np.float32))[1] for _ in range(len(rewards))]
    # normalised over [-5 - 5, 0.4 + 0.1]: the crash costs 5 / 10.5 against the step before
    assert scaled[-2] - scaled[-1] == pytest.approx(5.0 / 10.5)
    assert min(scaled) >= 0.0 and max(scaled) <= 1.0


def test_log_replay_overlaps_are_reported_not_terminal() -> None:
    rec = _stopped_car_recording()  # the log drives car 1 through the stopped car 0
    env = CitySimReplayEnv({"recording": rec, "ego": 1, "start": "first", "duration": 9.5})
    env.reset(seed=0)
    crashed = []
    for _ in range(94):
        _, _, term, trunc, info = env.step(0)
        assert not term
        crashed.append(info["crashed"])
        if trunc:
            break
    crashed = np.array(crashed)
    # overlapping while |x - 60| < 4 (x = 10 t): steps 57..63, then clear again
    assert crashed.any() and not crashed[-1]
    assert np.flatnonzero(crashed).tolist() == list(range(56, 63))
    env_t = CitySimReplayEnv({"recording": rec, "ego": 1, "start": "first", "duration": 9.5,
                              "collision_terminal": True})
    env_t.reset(seed=0)
    for _ in range(94):
        _, _, term, _, _ = env_t.step(0)
        if term:
            break
    assert term


def test_leaving_the_map_end_truncates(straight: Recording) -> None:
    short = LaneMap.from_polylines([[[-10.0, k * LANE_W], [70.0, k * LANE_W]] for k in range(2)])
    rec = Recording.from_columns("short", FPS, straight.frame, straight.agent, straight.x,
                                 straight.y, straight.vx, straight.vy, lanes=short)
    env = CitySimReplayEnv({"recording": rec, "ego": 5, "start": "first", "duration": 10.0,
                            "action": {"type": "ContinuousAction"}})
    env.reset(seed=0)
    for _ in range(100):
        _, _, term, trunc, info = env.step(np.zeros(2, dtype=np.float32))
        if term or trunc:
            break
    assert trunc and not term and info["rewards"]["offroad_reward"] == 0.0
    # on the road while within a lane width (3.5 m) of the lane's end point; 1.1 m per step
    assert 73.5 < env.glk_scene().position[0, 0] <= 74.6


def test_fps_override_changes_frames_per_step(straight: Recording) -> None:
    env = CitySimReplayEnv({"recording": straight, "fps": 20.0, "ego": 0, "start": "first",
                            "policy_frequency": 10})
    env.reset(seed=0)
    env.step(0)
    sc = env.glk_scene()
    assert sc.time == pytest.approx(0.1)
    assert sc.position[0, 0] == straight.x[straight.track_slice(0).start + 2]


def test_offroad_terminates(straight: Recording) -> None:
    env = make(straight, action={"type": "ContinuousAction"}, ego=0, start="first", duration=10.0)
    env.reset(seed=0)
    for _ in range(100):
        _, _, term, _, info = env.step(np.array([0.0, -1.0], dtype=np.float32))
        if term:
            break
    assert term and not info["crashed"] and info["rewards"]["offroad_reward"] == 1.0
    assert env.glk_scene().position[0, 1] < -LANE_W + 1e-9  # beyond one lane width


def _meta_action_drive(rec: Recording, ego: int, actions: list[int],
                       simulation_frequency: int | None) -> tuple[np.ndarray, np.ndarray]:
    """(heading change per policy step `[T]` rad, ego position `[T, 2]` m) of a
    DiscreteMetaAction ego at 2 Hz driving `actions`."""
    env = CitySimReplayEnv({"recording": rec, "ego": ego, "start": "first", "duration": 6.0,
                            "policy_frequency": 2, "simulation_frequency": simulation_frequency,
                            "action": {"type": "DiscreteMetaAction"}})
    env.reset(seed=0)
    headings, positions = [env.glk_scene().heading[0]], []
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        sc = env.glk_scene()
        headings.append(sc.heading[0])
        positions.append(sc.position[0])
        if term or trunc:
            break
    return np.abs(np.angle(np.exp(1j * np.diff(headings)))), np.array(positions)


def test_lane_follower_needs_sub_steps_at_a_low_policy_frequency() -> None:
    """highway-env's lane-keeping controller (tuned for 15 Hz) is unstable when integrated
    once per 0.5 s policy step: the ego weaves; 5 sub-steps (10 Hz, the RL configs) keep it on
    its lane. Why `agents/configs/*replay_reactive*` set `simulation_frequency: 10`."""
    curve = curve_recording()  # 50 m radius, IDLE all along
    dh2, p2 = _meta_action_drive(curve, 0, [1] * 12, None)
    dh10, p10 = _meta_action_drive(curve, 0, [1] * 12, 10)
    off2 = np.abs(np.hypot(p2[:, 0], p2[:, 1]) - 50.0)
    off10 = np.abs(np.hypot(p10[:, 0], p10[:, 1]) - 50.0)
    assert dh2.max() > 1.0 and off2.max() > 1.0  # weaving: > 57 deg in one step, > 1 m off
    # on the circle the heading turns by v dt / R = 8 * 0.5 / 50 = 0.08 rad per step
    assert dh10.max() < 0.15 and off10.max() < 0.2
    # a lane change (LANE_LEFT, then IDLE) to the lane at y = 3.5 m
    rec = straight_recording()
    _, q2 = _meta_action_drive(rec, 1, [0] + [1] * 11, None)
    _, q10 = _meta_action_drive(rec, 1, [0] + [1] * 11, 10)
    assert q2[:, 1].max() > 2 * LANE_W - 1.0  # overshoots past the next lane
    assert q10[:, 1].max() < LANE_W + 0.1 and abs(q10[-1, 1] - LANE_W) < 0.1


def test_reactive_idm_stops_behind_stopped_car() -> None:
    rec = _stopped_car_recording()
    env = CitySimReplayEnv({"recording": rec, "ego": 2, "start": "first", "duration": 9.5,
                            "reactive": "idm"})
    env.reset(seed=0)
    xs = []
    for _ in range(94):
        _, _, term, trunc, _ = env.step(0)
        sc = env.glk_scene()
        xs.append(sc.position[list(sc.ids).index(1), 0])
        if term or trunc:
            break
    xs = np.array(xs)
    # the scene's history of a reactive agent is its simulated past, not its log
    sc = env.glk_scene()
    k = list(sc.ids).index(1)
    np.testing.assert_allclose(sc.history.position[k, -3:, 0], xs[-3:])
    assert np.all(np.diff(xs) >= -1e-9)  # moves forwards only
    assert xs.max() < 60.0 - 4.0  # never reaches the stopped car's bumper
    assert xs[-1] > 40.0  # but it did drive up to it
    # the replayed (non-reactive) version drives straight through
    env2 = CitySimReplayEnv({"recording": rec, "ego": 2, "start": "first", "duration": 9.5})
    env2.reset(seed=0)
    for _ in range(90):
        env2.step(0)
    sc2 = env2.glk_scene()
    assert sc2.position[list(sc2.ids).index(1), 0] == pytest.approx(90.0)


# ---------------------------------------------------------------- observation / hooks
def test_observation_matches_highway_semantics(straight: Recording) -> None:
    env = make(straight, ego=1, start="first", observation={"vehicles_count": 4})
    obs, _ = env.reset(seed=0)
    ids = env.glk_observed_ids()
    sc = env.glk_scene()
    assert ids[0] == 1 == env.glk_ego_id()
    # ego 1 at (20, 0); car 3 at (12, 3.5) is 8 m behind (> -10 m: seen) 8.7 m away, car 4
    # (32, 3.5) 12.5 m, car 2 (40, 0) 20 m, car 5 32.2 m; car 0 (0, 0) is 20 m behind: hidden
    assert ids.tolist() == [1, 3, 4, 2]
    fr = env.observation_type.features_range
    assert fr["x"] == [-200.0, 200.0] and fr["y"] == [-8.0, 8.0] and fr["vx"] == [-80.0, 80.0]
    ego = sc.position[0]
    np.testing.assert_allclose(ego, [20.0, 0.0])
    np.testing.assert_allclose(obs[0], [1.0, 20.0 / 200.0, 0.0, 10.0 / 80.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(obs[1], [1.0, -8.0 / 200, 3.5 / 8, 1.0 / 80, 0.0], atol=1e-6)


def test_observation_options(straight: Recording) -> None:
    env = make(straight, ego=1, start="first", observation={
        "vehicles_count": 8, "absolute": True, "normalize": False, "see_behind": True,
        "features": ["presence", "x", "y", "heading", "cos_h", "sin_h", "lat_off", "long_off"]})
    obs, _ = env.reset(seed=0)
    assert obs.shape == (8, 8)
    ids = env.glk_observed_ids()
    assert (ids >= 0).sum() == 6 and np.all(obs[6:] == 0)  # 6 cars, then padding
    assert obs[0, 1] == pytest.approx(20.0) and obs[0, 4] == pytest.approx(1.0)
    assert np.all(obs[:6, 6] % LANE_W == pytest.approx(0.0))  # on lane centres
    shuffled = make(straight, ego=1, start="first",
                    observation={"vehicles_count": 8, "order": "shuffled", "absolute": True,
                                 "normalize": False, "see_behind": True})
    obs_s, _ = shuffled.reset(seed=0)
    ids_s = shuffled.glk_observed_ids()
    assert ids_s[0] == 1 and sorted(ids_s[ids_s >= 0].tolist()) == sorted(ids[ids >= 0].tolist())
    sc = shuffled.glk_scene()
    for row, agent in enumerate(ids_s):
        if agent >= 0:
            np.testing.assert_allclose(obs_s[row, 1:3], sc.position[list(sc.ids).index(agent)],
                                       rtol=1e-6)
        else:
            assert np.all(obs_s[row] == 0)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    n=st.integers(1, 30),
    count=st.integers(1, 8),
    see_behind=st.booleans(),
)
def test_selection_is_nearest_first(seed: int, n: int, count: int, see_behind: bool) -> None:
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-250, 250, (n, 2))
    heading = rng.uniform(-np.pi, np.pi, n)
    scene = Scene.create(pos, np.zeros((n, 2)), heading=heading)
    obs_type = KinematicsObservation({"vehicles_count": count, "see_behind": see_behind},
                                     lambda: rng)
    rows = obs_type.select(scene)
    assert rows[0] == 0 and len(rows) <= count and len(set(rows.tolist())) == len(rows)
    d = np.hypot(*(pos - pos[0]).T)
    lon = (pos - pos[0]) @ np.array([np.cos(heading[0]), np.sin(heading[0])])
    eligible = (d < 200.0) & (see_behind | (lon > -10.0))
    eligible[0] = False
    assert np.all(eligible[rows[1:]])
    assert np.all(np.diff(d[rows[1:]]) >= 0)
    if len(rows) < count:  # not saturated: every eligible vehicle is in
        assert eligible.sum() == len(rows) - 1
    elif len(rows) > 1:  # saturated: nobody eligible left out is nearer than the last one in
        out = eligible.copy()
        out[rows] = False
        assert np.all(d[out] >= d[rows[-1]])


def test_glk_scene_history(straight: Recording) -> None:
    env = make(straight, action={"type": "ContinuousAction"}, ego=0, start="random",
               min_ego_track_s=5.0, history_s=0.5)
    env.reset(seed=1)
    past = [env.glk_scene().position[0].copy()]
    for _ in range(3):
        env.step(np.array([1.0, 0.2], dtype=np.float32))
        past.append(env.glk_scene().position[0].copy())
    sc = env.glk_scene()
    sc.validate()
    h = sc.history
    assert h is not None and h.position.shape == (sc.num_agents, 6, 2)
    assert h.dt == pytest.approx(0.1)
    np.testing.assert_allclose(h.position[0, -4:], np.stack(past))  # simulated ego history
    np.testing.assert_array_equal(h.position[:, -1], sc.position)
    # replayed car 3 (lane 1): history is its log
    k = list(sc.ids).index(3)
    t = sc.time - 0.1 * np.arange(5, -1, -1)
    xy, valid = straight.positions_at(np.array([3]), t)
    np.testing.assert_allclose(h.position[k][valid[0]], xy[0][valid[0]])


def test_render_rgb_array_and_world_to_pixel(straight: Recording) -> None:
    env = make(straight, render_mode="rgb_array", screen_width=200, screen_height=100)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (100, 200, 3) and frame.dtype == np.uint8
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 3  # lanes and cars drawn
    centre = env.world_to_pixel(env.glk_scene().position[:1])
    np.testing.assert_allclose(centre, [[100.0, 50.0]])
    assert tuple(frame[52, 95]) == (50, 200, 0)  # the ego, highlighted, at the centre
    env.step(0)
    assert env.render().shape == (100, 200, 3)
    env.close()


def test_human_render_without_display_warns_and_draws_off_screen(
    straight: Recording, monkeypatch
) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.delenv("SDL_VIDEODRIVER", raising=False)
    env = make(straight, render_mode="human")
    with pytest.warns(UserWarning, match="without a display"):
        env.reset(seed=0)
    env.step(env.action_space.sample())  # warned once; the window keeps working
    env.close()


def test_env_checker_with_every_render_mode_passes_headless(straight: Recording,
                                                            monkeypatch) -> None:
    # gymnasium's checker makes an env for each of metadata["render_modes"], human included
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    env = gym.make(REPLAY_ENV_ID, config={"recording": straight, "duration": 1.0},
                   render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gym_check_env(env.unwrapped)
    env.close()


def test_ppo_short_run(straight: Recording) -> None:
    from stable_baselines3 import PPO

    env = gym.make(REPLAY_ENV_ID, config={"recording": straight, "duration": 2.0,
                                          "action": {"type": "ContinuousAction"}})
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=128)
    assert model.num_timesteps >= 128


# ---------------------------------------------------------------- errors
@pytest.mark.parametrize(
    ("config", "match"),
    [
        ({"recording": "/nonexistent/file.csv"}, r"config\['recording'\].*no such file"),
        ({"ego": 999}, r"config\['ego'\] = 999"),
        ({"action": {"type": "Teleport"}}, r"'Teleport' is unknown; valid types"),
        ({"actions": "LogReplay"}, r"unknown config keys \['actions'\]; valid keys"),
        ({"observation": {"type": "Kinematics", "vehicle_count": 3}},
         r"unknown config\['observation'\] keys \['vehicle_count'\]"),
        ({"observation": {"features": ["presence", "speed"]}}, r"unknown features \['speed'\]"),
        ({"policy_frequency": 3}, r"policy_frequency.*does not divide"),
        ({"action": {"type": "ContinuousAction", "steering": 1}}, r"unknown config\['action'\]"),
        ({"reactive": "social-force"}, r"config\['reactive'\]"),
        ({"min_ego_track_s": 100.0}, r"min_ego_track_s"),
        ({"normalize_reward": "no"}, r"config\['normalize_reward'\] must be True or False"),
        ({"offroad_terminal": 1}, r"config\['offroad_terminal'\] must be True or False"),
        ({"collision_terminal": "no"}, r"config\['collision_terminal'\] must be True, False"),
        ({"seed": "abc"}, r"config\['seed'\] must be None or an int >= 0, got 'abc'"),
        ({"reward_speed_range": 5}, r"config\['reward_speed_range'\] must be \[lo, hi\]"),
        ({"reward_speed_range": [5, "a"]}, r"reward_speed_range'\] must be \[lo, hi\]"),
        ({"history_s": -1.0}, r"config\['history_s'\] must be a number >= 0, got -1.0"),
    ],
    ids=["missing-file", "unknown-ego", "unknown-action", "unknown-key", "unknown-obs-key",
         "unknown-feature", "frequency", "unknown-action-key", "reactive", "short-tracks",
         "bool-normalize", "bool-offroad", "bool-collision", "seed", "speed-range-scalar",
         "speed-range-text", "history"],
)
def test_bad_config_raises_clear_error(straight: Recording, config: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        CitySimReplayEnv({"recording": straight, **config})


def test_discrete_meta_without_lanes_is_an_error(straight: Recording) -> None:
    bare = straight.select_agents(straight.agent_ids)  # same rows
    bare = Recording.from_columns("bare", bare.fps, bare.frame, bare.agent, bare.x, bare.y,
                                  bare.vx, bare.vy)
    with pytest.raises(ValueError, match="DiscreteMetaAction needs lanes"):
        CitySimReplayEnv({"recording": bare, "action": "DiscreteMetaAction"})
    # without lanes the other modes run and never flag off-road
    env = CitySimReplayEnv({"recording": bare, "action": "ContinuousAction", "duration": 1.0})
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.0, 1.0], dtype=np.float32))
    assert info["rewards"]["offroad_reward"] == 0.0


def test_default_recording_without_config() -> None:
    from glk_env.data.synthetic import default_recording_paths

    env = gym.make(REPLAY_ENV_ID, config={"duration": 1.0})
    obs, info = env.reset(seed=0)
    assert obs.shape == (5, 5) and info["ego_id"] >= 0
    env.step(0)
    csv, lanes = default_recording_paths()
    by_path = CitySimReplayEnv({"recording": str(csv), "lanes": str(lanes), "duration": 1.0,
                                "policy_frequency": 5})
    by_path.reset(seed=0)
    assert by_path.lanes is not None and by_path.lanes.num_lanes > 0
    assert by_path.recording.fps / 5 == by_path._frames_per_step


def test_a_10fps_file_replays_at_10fps_without_being_told(tmp_path) -> None:
    # issue 18.1: read at an assumed 30 fps, the ego of a 10 fps file crawled at a third of
    # its speed; the replay env reads through load_recording and gets the file's own rate
    import pandas as pd

    from glk_env.data.synthetic import default_recording_paths

    csv, lanes = default_recording_paths()
    df = pd.read_csv(csv)
    df = df[df.frameNum % 3 == 0].copy()
    df["frameNum"] //= 3
    ten = tmp_path / "ten.csv"
    df.to_csv(ten, index=False)
    env = CitySimReplayEnv({"recording": str(ten), "lanes": str(lanes), "duration": 2.0,
                            "ego": 1, "start": "first"})
    env.reset(seed=0)
    assert env.recording.fps == 10.0
    assert env.recording.provenance["fps_source"] == "speed column"
    full = CitySimReplayEnv({"recording": str(csv), "lanes": str(lanes), "duration": 2.0,
                             "ego": 1, "start": "first"})
    full.reset(seed=0)
    assert env.recording.duration == pytest.approx(full.recording.duration, abs=0.1)
    env.close()
    full.close()
