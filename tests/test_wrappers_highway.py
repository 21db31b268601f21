"""highway-env -> Scene adapter: lane sampling geometry, successors, ids, history."""

from __future__ import annotations

import gymnasium as gym
import highway_env  # noqa: F401  (registers the envs)
import numpy as np
import pytest
from highway_env.road.lane import CircularLane, SineLane, StraightLane
from highway_env.road.road import RoadNetwork

from glk_env.wrappers import HighwaySceneAdapter, lane_map_from_road, sample_lane, scene_from_env


def _distance_to_polyline(point: np.ndarray, poly: np.ndarray) -> float:
    a, b = poly[:-1], poly[1:]
    ab = b - a
    t = np.clip(((point - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0.0, 1.0)
    foot = a + t[:, None] * ab
    return float(np.min(np.hypot(*(foot - point).T)))


# ---------------------------------------------------------------- known geometry


def _line_and_arc() -> tuple[RoadNetwork, StraightLane, CircularLane]:
    net = RoadNetwork()
    line = StraightLane([0.0, 0.0], [100.0, 0.0], width=3.5)
    # clockwise=True in highway-env means phi increases: counter-clockwise in the maths frame.
    arc = CircularLane([100.0, 20.0], 20.0, -np.pi / 2, 0.0, clockwise=True, width=3.0)
    net.add_lane("a", "b", line)
    net.add_lane("b", "c", arc)
    return net, line, arc


def test_known_line_and_arc_vertices_lie_on_the_curves() -> None:
    net, _, arc = _line_and_arc()
    lm, index = lane_map_from_road(net, spacing_m=2.0)
    assert lm.ids == ("a>b>0", "b>c>0")
    assert index == {("a", "b", 0): 0, ("b", "c", 0): 1}

    straight = lm.centerline(index[("a", "b", 0)])
    np.testing.assert_allclose(straight[:, 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(straight[[0, -1]], [[0.0, 0.0], [100.0, 0.0]], atol=1e-12)
    assert np.max(np.diff(straight[:, 0])) <= 2.0 + 1e-9
    assert lm.lengths[0] == pytest.approx(100.0, abs=1e-9)

    curve = lm.centerline(index[("b", "c", 0)])
    radius = np.hypot(curve[:, 0] - 100.0, curve[:, 1] - 20.0)
    np.testing.assert_allclose(radius, 20.0, atol=1e-9)
    np.testing.assert_allclose(curve[0], arc.position(0.0, 0.0), atol=1e-9)
    np.testing.assert_allclose(curve[-1], arc.position(arc.length, 0.0), atol=1e-9)
    # chords of angle dphi: length 2 r sin(dphi/2) each, within dphi^2/24 of the arc
    assert lm.lengths[1] == pytest.approx(arc.length, rel=2e-4)
    assert arc.length == pytest.approx(10.0 * np.pi)
    # left-turning arc: curvature +1/r on every segment
    seg = lm.seg_lane == 1
    np.testing.assert_allclose(lm.seg_curvature[seg], 1.0 / 20.0, rtol=2e-3)
    np.testing.assert_allclose(lm.seg_curvature[lm.seg_lane == 0], 0.0, atol=1e-12)

    np.testing.assert_allclose(lm.widths, [3.5, 3.0])
    assert lm.successors == ((1,), ())


def test_fast_paths_match_lane_position() -> None:
    _, line, arc = _line_and_arc()
    for lane in (line, arc):
        pts = sample_lane(lane, spacing_m=1.5)
        seg = np.hypot(*np.diff(pts, axis=0).T)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        # evenly spaced: sample k sits at s_k = k L / K along the lane
        s_exact = np.linspace(0.0, lane.length, len(pts))
        expected = np.array([lane.position(si, 0.0) for si in s_exact])
        np.testing.assert_allclose(pts, expected, atol=1e-9)
        assert s[-1] <= lane.length + 1e-9


def test_tight_arc_is_sampled_by_angle() -> None:
    arc = CircularLane([0.0, 0.0], 4.0, np.pi, 0.0, clockwise=False)
    pts = sample_lane(arc, spacing_m=5.0)
    phi = np.unwrap(np.arctan2(pts[:, 1], pts[:, 0]))
    assert np.max(np.abs(np.diff(phi))) <= 0.05 + 1e-12
    assert phi[-1] - phi[0] == pytest.approx(-np.pi)  # clockwise=False: phi decreases


def test_sine_lane_generic_path_follows_position_and_is_refined() -> None:
    lane = SineLane([0.0, 0.0], [60.0, 0.0], amplitude=3.0, pulsation=2 * np.pi / 10, phase=0.0)
    pts = sample_lane(lane, spacing_m=3.0)
    s = np.linspace(0.0, lane.length, len(pts))
    np.testing.assert_allclose(pts, [lane.position(si, 0.0) for si in s], atol=1e-9)
    heading = np.arctan2(*np.diff(pts, axis=0)[:, ::-1].T)
    assert np.max(np.abs(np.diff(heading))) < 0.08
    assert len(pts) > 60.0 / 3.0 + 1  # refined beyond the requested spacing


def test_successor_rule_same_index_or_closest_and_filters() -> None:
    net = RoadNetwork()
    for i in range(2):
        net.add_lane("a", "b", StraightLane([0.0, 9.0 * i], [50.0, 9.0 * i]))
        net.add_lane("b", "c", StraightLane([50.0, 9.0 * i], [90.0, 9.0 * i]))
    net.add_lane("b", "d", StraightLane([50.0, 9.0], [80.0, 25.0]))  # one-lane branch
    net.add_lane("c", "a", StraightLane([90.0, 0.0], [0.0, 0.0]))  # U-turn closing the graph
    lm, idx = lane_map_from_road(net)
    succ = {lm.ids[k]: {lm.ids[j] for j in s} for k, s in enumerate(lm.successors)}
    assert succ["a>b>0"] == {"b>c>0"}  # the branch is 9 m away: > max_gap_m
    assert succ["a>b>1"] == {"b>c>1", "b>d>0"}
    assert succ["b>c>0"] == set()  # the U-turn is dropped by the heading filter
    lm_all, _ = lane_map_from_road(net, max_heading_change_rad=np.pi)
    assert lm_all.ids[lm_all.successors[idx[("b", "c", 0)]][0]] == "c>a>0"


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"spacing_m": 0.0}, "spacing_m"),
        ({"spacing_m": float("nan")}, "spacing_m"),
        ({"straight_spacing_m": -1.0}, "straight_spacing_m"),
        ({"max_gap_m": -1.0}, "max_gap_m"),
    ],
)
def test_bad_parameters_name_themselves(kwargs: dict, name: str) -> None:
    net, _, _ = _line_and_arc()
    with pytest.raises(ValueError, match=name):
        lane_map_from_road(net, **kwargs)


def test_not_a_network_is_refused() -> None:
    with pytest.raises(ValueError, match="RoadNetwork"):
        lane_map_from_road(object())


@pytest.mark.filterwarnings("ignore:invalid value encountered in divide")
def test_zero_length_lane_is_one_vertex() -> None:
    net = RoadNetwork()
    net.add_lane("a", "b", StraightLane([1.0, 2.0], [1.0, 2.0]))
    lm, _ = lane_map_from_road(net)
    assert lm.num_lanes == 1 and lm.num_segments == 0
    np.testing.assert_allclose(lm.centerline(0), [[1.0, 2.0]])


# ---------------------------------------------------------------- the stock envs

ENVS = [
    "highway-fast-v0",
    "intersection-v0",
    "roundabout-v0",
    "racetrack-v0",
    "merge-v0",
    "two-way-v0",
    "u-turn-v0",
    "exit-v0",
]
CONNECTED = set(ENVS) - {"highway-fast-v0", "two-way-v0"}


def _idle(env: gym.Env):
    space = env.action_space
    if isinstance(space, gym.spaces.Discrete):
        return 1  # IDLE in highway-env's discrete meta-actions
    return np.zeros(space.shape, dtype=space.dtype)


@pytest.mark.parametrize("env_id", ENVS)
def test_env_scenes(env_id: str) -> None:
    env = gym.make(env_id)
    env.reset(seed=0)
    adapter = HighwaySceneAdapter(env, history_steps=3)
    u = env.unwrapped
    scenes = [adapter.scene()]
    for _ in range(2):
        _, _, terminated, truncated, _ = env.step(_idle(env))
        scenes.append(adapter.scene())
        if terminated or truncated:
            break
    lm = adapter.lanes
    assert lm.num_lanes > 0 and lm.num_segments > 0
    assert scenes[-1].lanes is lm
    if env_id in CONNECTED:
        assert sum(len(s) for s in lm.successors) > 0

    for scene in scenes:
        scene.validate()
        assert scene.num_agents == len(u.road.vehicles) or scene is not scenes[-1]
        assert scene.ids[0] == adapter.id_of(u.vehicle)  # ego first
        assert adapter.vehicle_of(scene.ids[0]) is u.vehicle
        sizes = np.array([(v.LENGTH, v.WIDTH) for v in map(adapter.vehicle_of, scene.ids)])
        np.testing.assert_allclose(scene.size, sizes)

    last = scenes[-1]
    assert last.time == pytest.approx(u.time)
    # every vehicle is within about half a lane width of its own lane's sampled centre line
    own = adapter.lane_of(last.ids)
    assert np.all(own >= 0)
    for k, lane in enumerate(own.tolist()):
        d = _distance_to_polyline(last.position[k], lm.centerline(lane))
        assert d <= 0.6 * lm.widths[lane] + 0.1, (env_id, lm.ids[lane], d)

    # ids are stable: the same vehicle object keeps its id from step to step
    for scene in scenes:
        for agent in scene.ids.tolist():
            assert adapter.id_of(adapter.vehicle_of(agent)) == agent
        assert len(set(scene.ids.tolist())) == scene.num_agents
    first_ids = dict(zip(scenes[0].ids.tolist(), scenes[0].position, strict=True))
    for agent in set(first_ids) & set(last.ids.tolist()):
        v = adapter.vehicle_of(agent)
        assert v in u.road.vehicles
        assert adapter.id_of(v) == agent

    # history: the latest step is the scene itself, earlier steps are the earlier scenes
    hist = last.history
    assert hist is not None and hist.position.shape == (last.num_agents, 3, 2)
    assert hist.dt == pytest.approx(1.0 / u.config["policy_frequency"])
    np.testing.assert_array_equal(hist.position[:, -1], last.position)
    assert hist.valid[:, -1].all()
    if len(scenes) == 3:
        prev = dict(zip(scenes[-2].ids.tolist(), scenes[-2].position, strict=True))
        for k, agent in enumerate(last.ids.tolist()):
            assert hist.valid[k, -2] == (agent in prev)
            if agent in prev:
                np.testing.assert_array_equal(hist.position[k, -2], prev[agent])
    assert np.all(np.isfinite(hist.position)) and np.all(np.isfinite(hist.heading))
    env.close()


def test_ids_history_and_lanes_restart_on_reset() -> None:
    env = gym.make("highway-fast-v0")
    env.reset(seed=1)
    adapter = HighwaySceneAdapter(env, history_steps=4)
    s0 = adapter.scene()
    lanes0 = adapter.lanes
    # building the scene twice in one step records one history step, not two
    s0b = adapter.scene()
    np.testing.assert_array_equal(s0.ids, s0b.ids)
    assert s0b.history is not None and s0b.history.valid[:, :-1].sum() == 0
    env.step(1)
    s1 = adapter.scene(include_ego=False)
    assert adapter.id_of(env.unwrapped.vehicle) not in s1.ids.tolist()
    assert s1.num_agents == s0.num_agents - 1
    assert s1.history is not None and s1.history.valid[:, -2].all()

    env.reset(seed=2)
    s2 = adapter.scene()
    assert adapter.lanes is lanes0  # a new road with the same lanes: the same map object
    np.testing.assert_array_equal(s2.ids, np.arange(s2.num_agents))
    assert s2.history is not None and not s2.history.valid[:, :-1].any()
    env.close()


def test_skipped_step_is_not_valid_history() -> None:
    env = gym.make("highway-fast-v0")
    env.reset(seed=3)
    adapter = HighwaySceneAdapter(env, history_steps=3)
    adapter.scene()
    env.step(1)
    env.step(1)  # no scene built at this step
    s = adapter.scene()
    assert s.history is not None
    # the recorded step is 2 dt old, so it sits at slot -3, and slot -2 is a hole
    assert not s.history.valid[:, -2].any()
    assert s.history.valid[:, -3].any()
    np.testing.assert_array_equal(s.history.position[:, -2], s.position)
    env.close()


def test_scene_from_env_and_bad_history_steps() -> None:
    env = gym.make("highway-fast-v0")
    env.reset(seed=0)
    s = scene_from_env(env)
    assert s.num_agents == len(env.unwrapped.road.vehicles)
    with pytest.raises(ValueError, match="history_steps"):
        HighwaySceneAdapter(env, history_steps=0)
    env.close()


def test_empty_road_gives_an_empty_finite_scene() -> None:
    env = gym.make("highway-fast-v0")
    env.reset(seed=0)
    adapter = HighwaySceneAdapter(env, history_steps=2)
    env.unwrapped.road.vehicles = []
    s = adapter.scene()
    assert s.num_agents == 0 and s.lanes is not None and s.lanes.num_lanes == 3
    assert s.history is not None and s.history.position.shape == (0, 2, 2)
    env.close()


def test_equal_roads_share_one_lane_map_and_different_ones_do_not() -> None:
    # a reset builds a new road with the same lanes: the earlier map (and the map index its
    # holders built on it) is reused, through a memo the caller owns
    known: dict = {}
    net_a, _, _ = _line_and_arc()
    net_b, _, _ = _line_and_arc()
    lm_a, _ = lane_map_from_road(net_a, known_maps=known)
    lm_b, _ = lane_map_from_road(net_b, known_maps=known)
    assert lm_b is lm_a
    assert lane_map_from_road(net_b)[0] is not lm_a  # without a memo: always a new map
    lm_coarse, _ = lane_map_from_road(net_b, spacing_m=2.0, known_maps=known)  # other vertices
    assert lm_coarse is not lm_a
    net_c, _, _ = _line_and_arc()
    net_c.add_lane("x", "y", StraightLane([0.0, 40.0], [30.0, 40.0]))
    lm_c, _ = lane_map_from_road(net_c, known_maps=known)
    assert lm_c is not lm_a and lm_c.num_lanes == lm_a.num_lanes + 1


def test_lane_map_is_reused_across_env_resets() -> None:
    env = gym.make("intersection-v0")
    adapter = HighwaySceneAdapter(env)
    env.reset(seed=0)
    first = adapter.lanes
    env.reset(seed=1)
    assert adapter.env.road is not None and adapter.lanes is first
    env.close()
