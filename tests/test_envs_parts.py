"""The replay env's parts on their own: config, ego dynamics, route, reward, collision, traffic."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from glk_env.data.recording import Recording
from glk_env.envs.collision import boxes_overlap, ego_overlaps
from glk_env.envs.config import REWARD_TERMS, default_config, merged_config, validate_config
from glk_env.envs.ego import EgoState
from glk_env.envs.reward import reward_terms, weighted_reward
from glk_env.envs.road import RoadCheck
from glk_env.envs.route import LoggedRoute
from glk_env.envs.traffic import Traffic
from glk_env.geometry.lane_map import LaneMap
from glk_env.scene import Scene


# ---------------------------------------------------------------- config
def test_defaults_are_valid_and_fresh() -> None:
    cfg = default_config()
    validate_config(cfg)
    cfg["observation"]["vehicles_count"] = 99
    cfg["duration"] = -1.0
    assert default_config()["observation"] == {"type": "Kinematics"}
    assert default_config()["duration"] == 20.0


def test_merged_config_checks_the_whole_update_and_leaves_the_current_alone() -> None:
    current = default_config()
    new = merged_config(current, {"duration": 5.0, "reactive": "idm"}, default_config())
    assert new["duration"] == 5.0 and new["reactive"] == "idm"
    assert current["duration"] == 20.0 and current["reactive"] is False
    with pytest.raises(ValueError, match=r"unknown config keys \['durations'\]; valid keys: "
                                         r"\['action', "):
        merged_config(current, {"durations": 5.0}, default_config())
    with pytest.raises(ValueError, match="config must be a dict, got list"):
        merged_config(current, [("duration", 5.0)], default_config())  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"config\['duration'\] must be a number > 0, got 0"):
        merged_config(current, {"duration": 0}, default_config())
    assert current["duration"] == 20.0


@pytest.mark.parametrize(
    ("key", "value", "match"),
    [
        ("duration", float("inf"), r"config\['duration'\] must be a number > 0, got inf"),
        ("duration", True, r"config\['duration'\] must be a number > 0, got True"),
        ("policy_frequency", "10", r"config\['policy_frequency'\] must be a number > 0, got '10'"),
        ("min_ego_track_s", -0.5, r"config\['min_ego_track_s'\] must be a number >= 0, got -0.5"),
        ("scaling", 0.0, r"config\['scaling'\] must be a number > 0, got 0.0"),
        ("screen_width", 15, r"config\['screen_width'\] must be an int >= 16 pixels, got 15"),
        ("screen_height", 600.0, r"config\['screen_height'\] must be an int >= 16 pixels, "
                                 r"got 600.0"),
        ("simulation_frequency", 15, r"config\['simulation_frequency'\] = 15 must be an integer "
                                     r"multiple of config\['policy_frequency'\] = 10"),
        ("simulation_frequency", 5, r"config\['simulation_frequency'\] = 5 must be an integer "
                                    r"multiple"),
        ("fps", -30.0, r"config\['fps'\] must be a number > 0, got -30.0"),
        ("ego", 2.0, r"config\['ego'\] must be 'random' or an agent id \(int\), got 2.0"),
        ("start", "last", r"config\['start'\] must be 'random' or 'first', got 'last'"),
        ("reactive", "mobil", r"config\['reactive'\] must be False or 'idm'.*got 'mobil'"),
        ("reward_speed_range", [12.0, 5.0], r"config\['reward_speed_range'\] must be \[lo, hi\]"
                                            r" m/s, got \[12.0, 5.0\]"),
        ("reward_speed_range", [5.0, float("nan")], r"reward_speed_range'\] must be"),
        ("normalize_reward", 0, r"config\['normalize_reward'\] must be True or False, got 0"),
        ("collision_terminal", 1, r"config\['collision_terminal'\] must be True, False or None"
                                  r" \(the action type's default\), got 1"),
        ("seed", -1, r"config\['seed'\] must be None or an int >= 0, got -1"),
        ("seed", False, r"config\['seed'\] must be None or an int >= 0, got False"),
        ("collision_reward", float("nan"), r"config\['collision_reward'\] must be a finite "
                                           r"number, got nan"),
        ("progress_reward", "0.1", r"config\['progress_reward'\] must be a finite number, "
                                   r"got '0.1'"),
        ("observation", {"vehicles_count": 0}, r"config\['observation'\]\['vehicles_count'\] "
                                               r"must be an int >= 1, got 0"),
        ("action", {"type": "Fly"}, r"'Fly' is unknown"),
    ],
    ids=lambda v: v if isinstance(v, str) and not v.startswith("config") else None,
)
def test_a_bad_value_names_its_key_and_value(key: str, value: object, match: str) -> None:
    cfg = {**default_config(), key: value}
    with pytest.raises(ValueError, match=match):
        validate_config(cfg)


def test_the_first_bad_key_in_checking_order_is_named() -> None:
    cfg = {**default_config(), "seed": -1, "duration": -1.0, "start": "x"}
    with pytest.raises(ValueError, match=r"config\['duration'\]"):
        validate_config(cfg)


# ---------------------------------------------------------------- ego dynamics
def _ego(x: float = 0.0, y: float = 0.0, heading: float = 0.0, speed: float = 10.0,
         length: float = 5.0) -> EgoState:
    return EgoState(position=np.array([x, y]),
                    velocity=speed * np.array([np.cos(heading), np.sin(heading)]),
                    heading=heading, speed=speed, size=np.array([length, 2.0]))


@settings(max_examples=60, deadline=None)
@given(v0=st.floats(0.0, 30.0), a=st.floats(-1.0, 1.0), h=st.floats(-np.pi, np.pi),
       n=st.integers(1, 40), dt=st.floats(0.01, 0.2))
def test_straight_bicycle_has_the_discrete_closed_form(v0: float, a: float, h: float, n: int,
                                                       dt: float) -> None:
    """Steering 0: the heading stays, v_n = v0 + n a dt, and the Euler position is
    p_n = p0 + (n v0 dt + a dt^2 n (n - 1) / 2) (cos h, sin h)."""
    ego = _ego(1.0, -2.0, h, v0)
    for _ in range(n):
        ego = ego.bicycle_step(a, 0.0, dt)
    dist = n * v0 * dt + a * dt * dt * n * (n - 1) / 2
    np.testing.assert_allclose(ego.position, [1.0 + dist * np.cos(h), -2.0 + dist * np.sin(h)],
                               rtol=1e-9, atol=1e-9)
    assert ego.heading == pytest.approx(h, abs=1e-12)
    assert ego.speed == pytest.approx(v0 + n * a * dt, rel=1e-12, abs=1e-12)
    np.testing.assert_allclose(ego.velocity, ego.speed * np.array([np.cos(h), np.sin(h)]))


@settings(max_examples=60, deadline=None)
@given(v=st.floats(0.5, 25.0), delta=st.floats(-0.7, 0.7).filter(lambda d: abs(d) > 1e-3),
       h0=st.floats(-np.pi, np.pi), n=st.integers(1, 50), dt=st.floats(0.01, 0.2),
       length=st.floats(2.0, 8.0))
def test_constant_steering_bicycle_has_the_discrete_closed_form(
    v: float, delta: float, h0: float, n: int, dt: float, length: float
) -> None:
    """a = 0, steering delta: beta = atan(tan(delta) / 2), w = v sin(beta) / (L / 2);
    h_n = h0 + n w dt and, as complex numbers, the sum of the chords
    p_n = p0 + v dt e^{i (h0 + beta)} (e^{i n w dt} - 1) / (e^{i w dt} - 1)."""
    ego = _ego(3.0, 4.0, h0, v, length)
    for _ in range(n):
        ego = ego.bicycle_step(0.0, delta, dt)
    beta = np.arctan(0.5 * np.tan(delta))
    w = v * np.sin(beta) / (length / 2.0)
    chords = v * dt * np.exp(1j * (h0 + beta)) * (np.exp(1j * n * w * dt) - 1) / (
        np.exp(1j * w * dt) - 1)
    np.testing.assert_allclose(ego.position, [3.0 + chords.real, 4.0 + chords.imag],
                               rtol=1e-8, atol=1e-8)
    assert ego.heading == pytest.approx(h0 + n * w * dt, rel=1e-12, abs=1e-12)
    assert ego.speed == v


def test_speed_limit_and_crash_braking_closed_forms() -> None:
    # above the top speed the acceleration is limited to (hi - v): v' = v + (hi - v) dt
    fast = _ego(speed=50.0).bicycle_step(5.0, 0.0, 0.1, (-40.0, 40.0))
    assert fast.speed == pytest.approx(50.0 + (40.0 - 50.0) * 0.1)
    slow = _ego(speed=-45.0).bicycle_step(-5.0, 0.0, 0.1, (-40.0, 40.0))
    assert slow.speed == pytest.approx(-45.0 + (-40.0 + 45.0) * 0.1)
    # a crashed ego brakes with a = -v and does not steer: v_n = v0 (1 - dt)^n, a straight line
    ego = _ego(heading=0.3, speed=12.0)
    for _ in range(20):
        assert ego.crash_controls()[1] == 0.0
        ego = ego.bicycle_step(*ego.crash_controls(), 0.1)
    assert ego.speed == pytest.approx(12.0 * 0.9**20, rel=1e-12)
    assert ego.heading == 0.3
    dist = 12.0 * 0.1 * (1 - 0.9**20) / (1 - 0.9)  # sum of v_k dt
    np.testing.assert_allclose(ego.position, dist * np.array([np.cos(0.3), np.sin(0.3)]))


def test_ego_from_log_and_frozen() -> None:
    rec = Recording.from_columns("one", 10.0, np.array([0, 1]), np.array([7, 7]),
                                 np.array([1.0, 2.0]), np.array([3.0, 3.0]),
                                 np.array([3.0, 3.0]), np.array([4.0, 4.0]))
    ego = EgoState.from_log(rec, 1, np.array([4.5, 1.8]))
    np.testing.assert_array_equal(ego.position, [2.0, 3.0])
    np.testing.assert_array_equal(ego.velocity, [3.0, 4.0])
    assert ego.speed == 5.0 and ego.length == 4.5
    assert ego.heading == pytest.approx(float(rec.heading[1]))
    with pytest.raises(dataclasses.FrozenInstanceError):
        ego.speed = 1.0  # type: ignore[misc]


# ---------------------------------------------------------------- route and road
def test_logged_route_progress_and_heading_on_an_l_shape() -> None:
    points = np.array([[0.0, 0.0], [5.0, 0.0], [10.0, 0.0], [10.0, 5.0], [10.0, 10.0]])
    route = LoggedRoute(points, 0, np.array([3.0, 0.4]), 0.0)
    assert route.s == pytest.approx(3.0) and route.heading == 0.0
    assert route.advance(np.array([8.0, -0.3])) == pytest.approx(5.0)
    gained = route.advance(np.array([10.2, 7.0]))  # past the corner: s = 10 + 7
    assert gained == pytest.approx(17.0 - 8.0)
    assert route.heading == pytest.approx(np.pi / 2) and route.segment == 3


def test_road_check_on_road_says_past_the_map_end_is_on_the_road() -> None:
    lm = LaneMap.from_polylines([[[0.0, 0.0], [50.0, 0.0]]], widths=[3.5])
    check = RoadCheck(lm)
    assert check.on_road(np.array([20.0, 1.0])) == (True, False)
    assert check.on_road(np.array([55.0, 1.0])) == (True, True)  # beyond the open end
    assert check.on_road(np.array([20.0, 8.0])) == (False, False)


# ---------------------------------------------------------------- reward
def test_reward_terms_closed_forms() -> None:
    stopped = _ego(speed=0.0)
    r = reward_terms(stopped, 0.0, 0.0, False, True, (5.0, 12.0), 0.1)
    assert r == {"collision_reward": 0.0, "offroad_reward": 0.0, "high_speed_reward": 0.0,
                 "progress_reward": 0.0, "on_road_reward": 1.0}
    # forward speed 8.5 m/s = mid band; progress hi dt = 1.2 m is the full term
    mid = reward_terms(_ego(speed=8.5), 0.0, 1.2, True, False, (5.0, 12.0), 0.1)
    assert mid["high_speed_reward"] == pytest.approx(0.5)
    assert mid["progress_reward"] == pytest.approx(1.0)
    assert mid["collision_reward"] == 1.0 and mid["offroad_reward"] == 1.0
    # across the route: forward speed 17 cos(60 deg) = 8.5 m/s
    side = reward_terms(_ego(heading=np.pi / 3, speed=17.0), 0.0, 0.6, False, True,
                        (5.0, 12.0), 0.1)
    assert side["high_speed_reward"] == pytest.approx(0.5)
    assert side["progress_reward"] == pytest.approx(0.5)
    assert reward_terms(_ego(speed=30.0), 0.0, 9.0, False, True, (5.0, 12.0), 0.1)[
        "progress_reward"] == 1.0  # clipped


def test_weighted_reward_sums_and_normalises() -> None:
    cfg = default_config()
    r = {"collision_reward": 1.0, "offroad_reward": 0.0, "high_speed_reward": 0.5,
         "progress_reward": 1.0, "on_road_reward": 1.0}
    assert weighted_reward(r, cfg) == pytest.approx(-5.0 + 0.4 * 0.5 + 0.1)
    cfg["normalize_reward"] = True
    # [sum of negative weights, sum of positive weights] = [-10, 0.5] -> [0, 1]
    assert weighted_reward(r, cfg) == pytest.approx((-5.0 + 0.3 + 10.0) / 10.5)
    zero = {**cfg, **dict.fromkeys(REWARD_TERMS, 0.0)}
    assert weighted_reward(r, zero) == 0.0


# ---------------------------------------------------------------- collision
@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**16), n=st.integers(0, 12))
def test_ego_overlaps_equals_sat_on_every_vehicle(seed: int, n: int) -> None:
    """The distance prefilter loses no overlap: the rows equal SAT run on all of them."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-8.0, 8.0, size=(n + 1, 2))
    head = rng.uniform(-np.pi, np.pi, n + 1)
    size = rng.uniform([1.0, 0.5], [7.0, 3.0], size=(n + 1, 2))
    scene = Scene.create(pos, np.zeros((n + 1, 2)), heading=head, size=size)
    want = np.flatnonzero(boxes_overlap(pos[0], head[0], size[0], pos[1:], head[1:],
                                        size[1:])) + 1
    for backend in ("numba", "numpy"):  # the compiled loop and the numpy path
        got = ego_overlaps(scene, backend=backend)
        assert got.dtype == np.int64
        np.testing.assert_array_equal(got, want)


def test_ego_overlaps_touching_boxes_do_not_overlap() -> None:
    pos = np.array([[0.0, 0.0], [5.0, 0.0], [4.9, 0.0], [0.0, 30.0]])
    scene = Scene.create(pos, np.zeros((4, 2)), heading=np.zeros(4),
                         size=np.tile([5.0, 2.0], (4, 1)))
    for backend in ("numba", "numpy"):  # row 1 touches, row 3 is far
        np.testing.assert_array_equal(ego_overlaps(scene, backend=backend), [2])


# ---------------------------------------------------------------- traffic
def test_replayed_traffic_scene_is_the_log_without_the_ego() -> None:
    frames = np.array([0, 0, 0, 1, 1])
    agents = np.array([1, 2, 3, 1, 3])
    xs = np.array([0.0, 10.0, 20.0, 1.0, 21.0])
    rec = Recording.from_columns("three", 10.0, frames, agents, xs, np.zeros(5),
                                 np.full(5, 10.0), np.zeros(5), length=np.full(5, 4.0),
                                 width=np.full(5, 1.5))
    traffic = Traffic(rec, np.tile([4.0, 1.5], (5, 1)), reactive=None)
    ego = _ego(x=-3.0, speed=2.0, length=6.0)
    sc = traffic.scene(1, 1, ego, None)
    np.testing.assert_array_equal(sc.ids, [1, 3])  # the ego's own row 3 is not another car
    np.testing.assert_array_equal(sc.position, [[-3.0, 0.0], [21.0, 0.0]])
    np.testing.assert_array_equal(sc.velocity[1], [10.0, 0.0])
    np.testing.assert_array_equal(sc.size, [[6.0, 2.0], [4.0, 1.5]])
    assert sc.time == pytest.approx(0.1)
    np.testing.assert_array_equal(traffic.simulated(sc, True), [True, False])
    assert traffic.reactive_ids() is None
