"""Leader detection and the interactive predictors ls-idm / glk-idm (+ -mm)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from glk_env.geometry import LaneMap
from glk_env.geometry.route_store import build_route_templates, build_routes
from glk_env.geometry.routes import project_on_routes
from glk_env.predictors import make
from glk_env.predictors.idm import IDMParams, idm_acceleration
from glk_env.predictors.interactive import InteractivePredictor
from glk_env.predictors.leaders import (
    DEFAULT_VEHICLE_LENGTH,
    find_leaders,
    nearest_ahead,
    vehicle_lengths,
)
from glk_env.scene import Scene

SIZE = (4.0, 1.8)


def two_lanes_with_successor() -> LaneMap:
    # lane a: (0,0)->(100,0) continues into c: (100,0)->(200,0); lane b beside a at y = 4.
    return LaneMap.from_polylines(
        [[[0, 0], [100, 0]], [[0, 4], [100, 4]], [[100, 0], [200, 0]]],
        ids=["a", "b", "c"],
        successors={"a": ["c"]},
    )


def leaders_of(lm: LaneMap, pos: np.ndarray, lanes: np.ndarray, heading: np.ndarray | None = None,
               length: np.ndarray | None = None, **kw: float):
    n = pos.shape[0]
    heading = np.zeros(n) if heading is None else heading
    length = np.full(n, SIZE[0]) if length is None else length
    routes, rq, _ = build_routes(lm, lanes, np.full(n, 300.0), 1)
    s = project_on_routes(routes, pos[rq]).s
    return find_leaders(routes, rq, s, pos, heading, length, **kw)


def test_same_lane_adjacent_behind_and_successor() -> None:
    lm = two_lanes_with_successor()
    pos = np.array(
        [[10.0, 0.0], [30.0, 0.4], [20.0, 4.0], [5.0, 0.0], [85.0, 0.0], [110.0, -0.3]]
    )
    lanes = np.array([0, 0, 1, 0, 0, 2])
    found = leaders_of(lm, pos, lanes)
    # 0 -> 1 (same lane ahead, 20 m); 1 -> 4 (55 m); 2 (lane b) sees nobody: 0 and 1 are on
    # the adjacent lane; 3 -> 0 (5 m ahead); 4 -> 5 through the successor; 5 has nobody.
    np.testing.assert_array_equal(found.leader, [1, 4, -1, 0, 5, -1])
    np.testing.assert_allclose(found.ds[[0, 1, 3, 4]], [20.0, 55.0, 5.0, 25.0])
    np.testing.assert_allclose(found.gap[[0, 3]], [20.0 - SIZE[0], 5.0 - SIZE[0]])
    assert np.isinf(found.gap[2]) and not found.has_leader[2]


def test_lookahead_heading_and_validity() -> None:
    lm = two_lanes_with_successor()
    pos = np.array([[0.0, 0.0], [70.0, 0.0], [40.0, 0.0]])
    heading = np.array([0.0, 0.0, np.pi])  # agent 2 drives the other way
    found = leaders_of(lm, pos, np.array([0, 0, 0]), heading=heading)
    assert found.leader[0] == -1  # 2 is oncoming, 1 is 70 m > 60 m away
    found = leaders_of(lm, pos, np.array([0, 0, 0]), lookahead=80.0)
    assert found.leader[0] == 2  # same heading now: the nearest ahead
    found = leaders_of(lm, pos, np.array([0, 0, 0]), lookahead=80.0,
                       valid=np.array([True, True, False]))
    assert found.leader[0] == 1  # invalid agents never lead


def test_default_length_for_nan_size() -> None:
    np.testing.assert_allclose(
        vehicle_lengths(np.array([[np.nan, 2.0], [5.0, 2.0], [0.0, 1.0]])),
        [DEFAULT_VEHICLE_LENGTH, 5.0, DEFAULT_VEHICLE_LENGTH],
    )


def test_nearest_ahead_on_given_frenet() -> None:
    # rows 0, 1; candidates with (ds, d, heading diff)
    found = nearest_ahead(
        3,
        row=np.array([0, 0, 0, 1, 1]),
        candidate=np.array([7, 8, 9, 7, 8]),
        ds=np.array([30.0, 12.0, -3.0, 5.0, 8.0]),
        d=np.array([0.0, 0.2, 0.0, 2.0, -1.0]),
        heading_diff=np.array([0.0, 2 * np.pi, 0.0, 0.0, 0.1]),  # 2 pi wraps to 0
        half_lengths=np.full(5, 4.0),
    )
    np.testing.assert_array_equal(found.leader, [8, 8, -1])
    np.testing.assert_allclose(found.gap[:2], [8.0, 4.0])
    with pytest.raises(ValueError, match="lookahead"):
        nearest_ahead(1, [], [], [], [], [], [], lookahead=-1.0)


# ------------------------------------------------------------------------ predictions


def queue_scene() -> Scene:
    lm = LaneMap.from_polylines([[[0.0, 0.0], [300.0, 0.0]]])
    pos = np.array([[150.0, 0.0], [120.0, 0.0], [95.0, 0.0], [70.0, 0.0]])
    vel = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 0.0], [10.0, 0.0]])
    return Scene.create(pos, vel, heading=np.zeros(4), size=np.tile(SIZE, (4, 1)), lanes=lm)


@pytest.mark.parametrize("name", ["ls-idm", "glk-idm", "ls-idm-mm", "glk-idm-mm"])
def test_queue_brakes_together(name: str) -> None:
    scene = queue_scene()
    pred = make(name, min_observations=0).predict(scene, 6.0, 0.1)
    pred.validate()
    x = pred.mean[:, 0, :, 0]
    speed = np.hypot(pred.mean[:, 0, :, 2], pred.mean[:, 0, :, 3])
    np.testing.assert_allclose(x[0], 150.0)  # stopped, nobody ahead: stays stopped
    np.testing.assert_allclose(speed[0], 0.0)
    # The last car starts 20.5 m behind an equally fast car: on its own (leader at constant
    # speed) the IDM with these parameters would accelerate it; it brakes because its leader's
    # predicted braking is used.
    prior = IDMParams.from_array(InteractivePredictor().filter.prior.mean)
    assert idm_acceleration(10.0, 25.0 - SIZE[0], 10.0, prior) > 0
    assert speed[3, -1] < 5.0
    assert np.all(np.diff(speed[1]) <= 1e-9)  # the first follower only brakes
    gaps = x[:-1] - x[1:] - SIZE[0]
    assert np.all(gaps > 0)  # nobody drives through the car ahead
    assert np.all(np.isfinite(pred.cov))
    if name.startswith("ls"):
        np.testing.assert_allclose(pred.mean[:, 0, :, 1], 0.0, atol=1e-12)  # on the lane


@pytest.mark.parametrize("name", ["ls-idm", "glk-idm"])
def test_desired_gap_option_behind_a_leader_pulling_away(name: str) -> None:
    """A 10 m/s follower 20.5 m behind a 25 m/s leader: as printed, s* < 0 and its square
    brakes the follower; with max(0, s*) it accelerates towards its desired speed."""
    lm = LaneMap.from_polylines([[[0.0, 0.0], [400.0, 0.0]]])
    scene = Scene.create([[100.0, 0.0], [75.5, 0.0]], [[25.0, 0.0], [10.0, 0.0]],
                         heading=np.zeros(2), size=np.tile(SIZE, (2, 1)), lanes=lm)
    speed = {}
    for clip in (False, True):
        pred = make(name, min_observations=0, clip_desired_gap=clip).predict(scene, 1.0, 0.1)
        speed[clip] = np.hypot(pred.mean[1, 0, :, 2], pred.mean[1, 0, :, 3])
    assert speed[False][0] < 10.0 < speed[True][0]


@pytest.mark.parametrize(
    ("interactive", "reference"),
    [("ls-idm", "ls-cv"), ("glk-idm", "glk-cv"), ("ls-idm-mm", "ls-cv-mm"),
     ("glk-idm-mm", "glk-cv-mm")],
)
def test_gated_unconverged_filter_is_the_cv_counterpart(interactive: str, reference: str) -> None:
    lm = LaneMap.from_polylines(
        [[[0, 0], [100, 0], [150, 20]], [[0, 4], [100, 4]], [[150, 20], [210, 10]]],
        successors={"0": ["2"]},
    )
    scene = Scene.create(
        [[10, 0.5], [30, 4.2], [50, 0], [60, 30], [20, 0.2]],
        [[10, 0.5], [8, 0], [5, 0], [3, 0], [9, 0]],
        lanes=lm,
        size=np.tile(SIZE, (5, 1)),
    )
    # nothing observed: the gate (an option, not the default) keeps the CV counterpart
    a = make(interactive, min_observations=20).predict(scene, 6.0, 0.1)
    b = make(reference).predict(scene, 6.0, 0.1)
    np.testing.assert_allclose(a.mean, b.mean, atol=1e-9)
    np.testing.assert_allclose(a.cov, b.cov, atol=1e-9)
    np.testing.assert_array_equal(a.lane, b.lane)
    np.testing.assert_allclose(a.prob, b.prob)
    assert a.model == interactive


@pytest.mark.parametrize(("interactive", "reference"), [("ls-idm", "ls-cv"), ("glk-idm", "glk-cv")])
def test_idm_from_the_first_prediction_by_default(interactive: str, reference: str) -> None:
    """The paper's protocol: with nothing observed yet, a follower closing in on a slower car
    already brakes (IDM with the prior mean), while cars without a leader are the CV model."""
    scene = queue_scene()
    model = make(interactive)
    assert model.min_observations == 0
    a = model.predict(scene, 6.0, 0.1)
    b = make(reference).predict(scene, 6.0, 0.1)
    speed = np.hypot(a.mean[:, 0, :, 2], a.mean[:, 0, :, 3])
    assert speed[1, -1] < 5.0  # behind the stopped car: the IDM brakes it
    np.testing.assert_allclose(a.mean[0], b.mean[0], atol=1e-9)  # no leader: CV counterpart
    assert not np.allclose(a.mean[1], b.mean[1])


def platoon_scenes(lm: LaneMap, seconds: float, dt: float = 0.1) -> list[Scene]:
    """A leader with oscillating speed and three IDM followers on lane y = 0 (our simulation)."""
    truth = IDMParams(v0=16.0, s0=2.0, s1=1.0, T=1.0, a_max=2.0, b=2.0)
    x = np.array([100.0, 75.0, 50.0, 25.0])
    v = np.full(4, 10.0)
    scenes = []
    for k in range(round(seconds / dt) + 1):
        scenes.append(
            Scene.create(np.stack([x, np.zeros(4)], 1), np.stack([v, np.zeros(4)], 1),
                         ids=np.array([10, 11, 12, 13]), heading=np.zeros(4),
                         size=np.tile(SIZE, (4, 1)), time=k * dt, lanes=lm)
        )
        a = np.empty(4)
        a[0] = 1.5 * np.sin(2 * np.pi * k * dt / 8.0)
        a[1:] = idm_acceleration(v[1:], x[:-1] - x[1:] - SIZE[0], v[:-1], truth)
        v = np.maximum(v + a * dt, 0.0)
        x = x + v * dt
    return scenes


def test_observe_then_predict() -> None:
    lm = LaneMap.from_polylines([[[0.0, 0.0], [1000.0, 0.0]]])
    scenes = platoon_scenes(lm, 4.0)
    pred_a = make("glk-idm", num_particles=100, seed=3)
    pred_b = make("glk-idm", num_particles=100, seed=3)
    for scene in scenes:
        pred_a.observe(scene)
        pred_b.observe(scene)
        pred_b.observe(scene)  # the same instant twice: skipped
    last = scenes[-1]
    _, count = pred_a.filter.estimate(last.ids)
    assert count[0] == 0 and np.all(count[1:] >= 20)
    a = pred_a.predict(last, 6.0, 0.1)
    b = pred_b.predict(last, 6.0, 0.1)
    np.testing.assert_array_equal(a.mean, b.mean)  # same seed, same data
    cv = make("glk-cv").predict(last, 6.0, 0.1)
    np.testing.assert_allclose(a.mean[0], cv.mean[0], atol=1e-9)  # the head: no leader
    assert np.abs(a.mean[1:] - cv.mean[1:]).max() > 0.1  # followers use their IDM
    # A vehicle seen once (no informative update yet) keeps the CV counterpart.
    new = Scene.create(
        np.vstack([last.position, [[200.0, 0.0]]]), np.vstack([last.velocity, [[12.0, 0.0]]]),
        ids=np.r_[last.ids, 99], heading=np.zeros(5), size=np.tile(SIZE, (5, 1)),
        time=last.time + 0.1, lanes=lm,
    )
    pred_a.observe(new)
    c = pred_a.predict(new, 6.0, 0.1)
    cv_new = make("glk-cv").predict(new, 6.0, 0.1)
    np.testing.assert_allclose(c.mean[4], cv_new.mean[4], atol=1e-9)
    pred_a.reset()
    assert pred_a.filter.num_vehicles == 0


def test_observing_back_in_time_without_reset_is_an_error() -> None:
    lm = LaneMap.from_polylines([[[0.0, 0.0], [1000.0, 0.0]]])
    scenes = platoon_scenes(lm, 1.0)
    model = make("glk-idm", num_particles=50, seed=0)
    for scene in scenes:
        model.observe(scene)
    with pytest.raises(ValueError, match=r"scene time 0 s is before the last observed 1 s; "
                                         r"call reset\(\)"):
        model.observe(scenes[0])  # an episode replayed from its start
    model.reset()
    for scene in scenes:  # after a reset the same sequence is taken in again
        model.observe(scene)
    _, count = model.filter.estimate(scenes[-1].ids)
    assert np.all(count[1:] >= 1)


def test_degenerate_scenes_stay_finite() -> None:
    lm = LaneMap.from_polylines([[[0.0, 0.0], [100.0, 0.0]]])
    p = make("glk-idm", min_observations=0, num_particles=10)
    empty = Scene.empty(lanes=lm)
    p.observe(empty)
    assert p.predict(empty, 2.0, 0.5).mean.shape == (0, 1, 4, 4)
    # overlapping boxes, a stopped follower, unknown sizes, an invalid slot, no lanes
    pos = np.array([[50.0, 0.0], [48.0, 0.0], [30.0, 0.0], [0.0, 0.0]])
    vel = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    scene = Scene.create(pos, vel, heading=np.zeros(4), lanes=lm,
                         valid=np.array([True, True, True, False]))
    for lanes in (lm, None):
        s = Scene.create(pos, vel, heading=np.zeros(4), lanes=lanes, valid=scene.valid)
        p.observe(s)
        pred = p.predict(s, 3.0, 0.1)
        assert np.all(np.isfinite(pred.mean)) and np.all(np.isfinite(pred.cov))
        assert not pred.valid[3].any()
    pred = p.predict(scene, 3.0, 0.1)
    speed = np.hypot(pred.mean[:, 0, :, 2], pred.mean[:, 0, :, 3])
    assert np.all(speed >= 0)
    assert speed[1, -1] == 0.0  # the overlapping follower brakes to a stop


def test_factories_refuse_fixed_options() -> None:
    with pytest.raises(TypeError, match="blend"):
        make("glk-idm", blend="ls")
    with pytest.raises(TypeError, match="max_modes"):
        make("ls-idm", max_modes=3)
    with pytest.raises(ValueError, match="estimate"):
        make("glk-idm", estimate="median")
    with pytest.raises(ValueError, match="lookahead"):
        make("glk-idm", lookahead=0.0)
    with pytest.raises(ValueError, match="clip_desired_gap"):
        make("glk-idm", clip_desired_gap="yes")


@pytest.mark.parametrize("seed", range(4))
def test_find_leaders_matches_brute_force_on_a_curve(seed: int) -> None:
    # A quarter circle of radius 80 m (many short segments) continuing into a straight lane;
    # agents scattered along it, on the lane (|d| <= 1.2 m) or clearly off it (|d| >= 2 m).
    rng = np.random.default_rng(seed)
    phi = np.linspace(-np.pi / 2, 0.0, 40)
    arc = np.stack([80 * np.cos(phi), 80 + 80 * np.sin(phi)], 1)
    lm = LaneMap.from_polylines(
        [arc, [[80.0, 80.0], [80.0, 200.0]]], successors={"0": ["1"]}
    )
    n = 40
    s = rng.uniform(0.0, 200.0, n)
    d = np.where(rng.random(n) < 0.7, rng.uniform(-1.2, 1.2, n),
                 rng.choice([-1, 1], n) * rng.uniform(2.0, 3.0, n))
    length_arc = 80 * np.pi / 2
    on_arc = s < length_arc
    ang = -np.pi / 2 + s / 80.0
    radial = 80.0 - d  # left of the driving direction is towards the centre (0, 80)
    pos = np.where(on_arc[:, None],
                   np.stack([radial * np.cos(ang), 80 + radial * np.sin(ang)], 1),
                   np.stack([80.0 - d, 80.0 + (s - length_arc)], 1))
    tangent = np.where(on_arc, ang + np.pi / 2, np.pi / 2)
    heading = tangent + np.where(rng.random(n) < 0.1, np.pi, rng.normal(0, 0.1, n))
    length = rng.uniform(3.0, 6.0, n)
    lanes = np.where(on_arc, 0, 1)
    routes, rq, _ = build_routes(lm, lanes, np.full(n, 400.0), 1)
    row_s = project_on_routes(routes, pos[rq]).s
    fast = find_leaders(routes, rq, row_s, pos, heading, length)
    # brute force: every agent projected onto every row's route with the full search
    rows = np.repeat(np.arange(n), n)
    cand = np.tile(np.arange(n), n)
    proj = project_on_routes(routes.take(rows), pos[cand])
    not_self = rq[rows] != cand
    brute = nearest_ahead(
        n, rows[not_self], cand[not_self], (proj.s - row_s[rows])[not_self], proj.d[not_self],
        (heading[cand] - proj.heading)[not_self],
        (0.5 * (length[rq[rows]] + length[cand]))[not_self],
    )
    np.testing.assert_array_equal(fast.leader, brute.leader)
    np.testing.assert_allclose(fast.gap, brute.gap, atol=1e-9)
    assert fast.has_leader.sum() > 5  # the scene does exercise the search


@settings(max_examples=25, deadline=None)
@given(
    x=st.lists(st.floats(-20.0, 220.0), min_size=1, max_size=12),
    data=st.data(),
)
def test_random_scenes_stay_finite(x: list[float], data: st.DataObject) -> None:
    n = len(x)
    y = data.draw(st.lists(st.sampled_from([0.0, 0.3, 4.0, 2.0, 30.0]), min_size=n, max_size=n))
    v = data.draw(st.lists(st.floats(0.0, 30.0), min_size=n, max_size=n))
    length = data.draw(st.lists(st.sampled_from([np.nan, 0.5, 4.5, 12.0]), min_size=n,
                                max_size=n))
    lm = two_lanes_with_successor()
    scene = Scene.create(
        np.stack([x, y], 1), np.stack([v, np.zeros(n)], 1), heading=np.zeros(n),
        size=np.stack([length, np.full(n, 1.8)], 1), lanes=lm,
    )
    for name in ("ls-idm", "glk-idm-mm"):
        pred = make(name, min_observations=0, num_particles=8).predict(scene, 3.0, 0.1)
        pred.validate()
        assert np.all(np.isfinite(pred.mean)) and np.all(np.isfinite(pred.cov))
        speed = np.hypot(pred.mean[..., 2], pred.mean[..., 3])
        # with the prior-mean v0 = 15 m/s the IDM never drives a car past max(start speed, v0)
        assert np.all(speed[pred.valid] <= max(*v, 15.0) + 1e-9)
        np.testing.assert_allclose(pred.prob.sum(axis=1), 1.0)


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    offset=st.sampled_from([0.0, 1e6]),
    n=st.integers(0, 40),
    lookahead=st.floats(5.0, 90.0),
    lateral_tol=st.floats(0.3, 20.0),
    heading_tol=st.floats(0.05, 3.2),
)
def test_compiled_leaders_equal_the_reference(
    seed: int, offset: float, n: int, lookahead: float, lateral_tol: float, heading_tol: float
) -> None:
    """`find_leaders` (numba) == `find_leaders_reference` (numpy): a curve of short segments
    into a straight (a joint), a fork, a closed loop, route ends (extrapolation), cars on and
    off the lanes, invalid cars, far coordinates."""
    rng = np.random.default_rng(seed)
    phi = np.linspace(-np.pi / 2, 0.0, int(rng.integers(2, 30)))
    arc = np.stack([80 * np.cos(phi), 80 + 80 * np.sin(phi)], 1)
    loop = np.stack([40 * np.cos(phi * 4), 40 * np.sin(phi * 4)], 1)[::-1]
    shift = np.array([offset, 0.0])
    lm = LaneMap.from_polylines(
        [arc + shift, [[80.0 + offset, 80.0], [80.0 + offset, 200.0]],
         [[80.0 + offset, 80.0], [160.0 + offset, 120.0]], loop + shift + np.array([200.0, 0])],
        successors={"0": ["1", "2"], "3": ["3"]},
    )
    pos = np.c_[rng.uniform(-20, 250, n) + offset, rng.uniform(-50, 200, n)]
    heading = rng.uniform(-np.pi, np.pi, n)
    length = rng.uniform(3.0, 6.0, n)
    valid = rng.random(n) < 0.9
    lanes = rng.integers(0, 4, n)
    routes, rq, _ = build_routes(lm, lanes, np.full(n, 300.0), 2)
    row_s = project_on_routes(routes, pos[rq]).s
    kw = {"lookahead": lookahead, "lateral_tol": lateral_tol, "heading_tol": heading_tol}
    fast = find_leaders(routes, rq, row_s, pos, heading, length, valid, **kw)
    ref = find_leaders(routes, rq, row_s, pos, heading, length, valid, backend="numpy", **kw)
    np.testing.assert_array_equal(fast.leader, ref.leader)
    np.testing.assert_allclose(fast.gap, ref.gap, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.ds, ref.ds, rtol=0, atol=1e-9)
    # the same rows on shared route templates (`route_index`, as a plan holds them)
    templates, rq2, _, row_route = build_route_templates(lm, lanes, np.full(n, 300.0), 2)
    np.testing.assert_array_equal(rq2, rq)
    for backend in ("numba", "numpy"):
        shared = find_leaders(templates, rq, row_s, pos, heading, length, valid,
                              route_index=row_route, backend=backend, **kw)
        np.testing.assert_array_equal(shared.leader, ref.leader)
        np.testing.assert_array_equal(shared.gap, fast.gap if backend == "numba" else ref.gap)


def test_compiled_leaders_find_a_queue() -> None:
    """A queue on one lane: each car's leader is the next one (the kernel is not vacuous)."""
    lm = two_lanes_with_successor()
    pos = np.c_[np.arange(5) * 12.0 + 3.0, np.zeros(5)]
    found = leaders_of(lm, pos, np.zeros(5, np.int64))
    np.testing.assert_array_equal(found.leader, [1, 2, 3, 4, -1])
    np.testing.assert_allclose(found.gap[:4], 12.0 - SIZE[0])
    with pytest.raises(ValueError, match="backend"):
        leaders_of(lm, pos, np.zeros(5, np.int64), backend="cuda")


@pytest.mark.parametrize("name", ["ls-idm", "glk-idm-mm"])
@pytest.mark.parametrize("clip", [False, True])
def test_compiled_idm_model_equals_the_numpy_backend(name: str, clip: bool) -> None:
    """observe + predict with backend="numba" (filter, leader search, rollout) equals the numpy
    references end to end, with the desired gap as printed and clipped."""
    lm = LaneMap.from_polylines([[[0.0, 0.0], [1000.0, 0.0]]])
    scenes = platoon_scenes(lm, 3.0)
    fast = make(name, num_particles=64, seed=1, clip_desired_gap=clip)
    ref = make(name, num_particles=64, seed=1, clip_desired_gap=clip, backend="numpy")
    for scene in scenes:
        fast.observe(scene)
        ref.observe(scene)
    for got, want in zip(fast.filter.particles(scenes[-1].ids),
                         ref.filter.particles(scenes[-1].ids), strict=True):
        np.testing.assert_array_equal(got, want)
    a = fast.predict(scenes[-1], 4.0, 0.1)
    b = ref.predict(scenes[-1], 4.0, 0.1)
    np.testing.assert_allclose(a.mean, b.mean, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.cov, b.cov, rtol=0, atol=1e-9)
    cv = make("ls-cv" if name.startswith("ls") else "glk-cv-mm").predict(scenes[-1], 4.0, 0.1)
    assert not np.allclose(a.mean[1:], cv.mean[1:])  # the followers' IDM did act


@pytest.mark.parametrize("name", ["glk-idm", "ls-idm-mm"])
def test_plan_on_the_observed_association_is_the_fresh_plan(name: str) -> None:
    """`observe` keeps its association and `plan` reuses it for that scene: the prediction
    equals one on a plan made from scratch, also when the scene's arrays change in place
    after `observe` (then the kept association must not be used)."""
    from glk_env.predictors.lane_plan import make_plan

    lm = LaneMap.from_polylines(
        [[[0.0, 0.0], [300.0, 0.0]], [[300.0, 0.0], [600.0, 0.0]], [[300.0, 0.0], [500.0, 150.0]],
         [[0.0, 4.0], [600.0, 4.0]]],
        successors=[[1, 2], [], [], []],
    )
    scenes = platoon_scenes(lm, 3.0)
    model = make(name, num_particles=50, seed=1)
    for scene in scenes:
        model.observe(scene)
    last = scenes[-1]
    assert isinstance(model, InteractivePredictor) and model.observed is not None
    key = (model.max_lateral, model.max_heading, 4)
    assert model.observed.matches(last, key)

    def fresh(scene: Scene):
        plan = make_plan(scene, 6.0, model.plan_params, model.map_index(lm))
        return model.predict(scene, 6.0, 0.1, plan=plan)

    want = fresh(last)
    got = model.predict(last, 6.0, 0.1)
    np.testing.assert_array_equal(got.mean, want.mean)
    np.testing.assert_array_equal(got.cov, want.cov)
    np.testing.assert_array_equal(got.prob, want.prob)
    last.position[1] += [0.5, 3.7]  # now on the other lane: another association
    last.heading[2] = np.pi
    assert not model.observed.matches(last, key)
    moved = model.predict(last, 6.0, 0.1)
    np.testing.assert_array_equal(moved.mean, fresh(last).mean)
    assert np.abs(moved.mean[1] - got.mean[1]).max() > 1.0


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(0, 12), c=st.integers(1, 5),
       threshold=st.floats(0.0, 3.2))
def test_first_usable_column_equals_numpy(seed: int, n: int, c: int, threshold: float) -> None:
    """The compiled selection of `observe` == each valid agent's first usable column."""
    from glk_env.predictors.interactive import _first_usable

    rng = np.random.default_rng(seed)
    valid = rng.random((n, c)) < 0.6
    heading_diff = rng.uniform(-np.pi, np.pi, (n, c))
    lane = rng.integers(0, 3, (n, c))
    s = rng.normal(0.0, 50.0, (n, c))
    offsets = np.array([0, 4, 9, 15])
    seg = offsets[lane] + rng.integers(0, 4, (n, c))
    agent_valid = rng.random(n) < 0.8
    usable = valid & (np.abs(heading_diff) <= threshold) & agent_valid[:, None]
    want_agent = np.flatnonzero(usable.any(axis=1))
    col = np.argmax(usable, axis=1)[want_agent]
    agent, lane_k, s_k, hint = _first_usable(valid, heading_diff, lane, s, seg, agent_valid,
                                             offsets, threshold)
    np.testing.assert_array_equal(agent, want_agent)
    np.testing.assert_array_equal(lane_k, lane[want_agent, col])
    np.testing.assert_array_equal(s_k, s[want_agent, col])
    np.testing.assert_array_equal(hint, seg[want_agent, col] - offsets[lane[want_agent, col]])
