"""Lane geometry queries against closed forms: projection, association, routes."""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from reference_geometry import clamped_segment_distance

from glk_env.geometry import (
    LaneMap,
    RouteBatch,
    RouteStore,
    associate,
    build_route_templates,
    build_routes,
    cartesian_velocity_to_frenet,
    enumerate_routes,
    frenet_to_cartesian,
    frenet_velocity_to_cartesian,
    locate_on_routes,
    point_on_routes,
    project_on_routes,
    project_onto_lanes,
    project_onto_map,
)
from glk_env.geometry.association import DEFAULT_MAX_LATERAL_FRACTION
from glk_env.geometry.projection import nearest_segments
from glk_env.scene import wrap_angle


def circle(radius: float, n: int, center=(0.0, 0.0), start=0.0, sweep=2 * np.pi) -> np.ndarray:
    th = start + np.linspace(0.0, sweep, n + 1)
    return np.c_[center[0] + radius * np.cos(th), center[1] + radius * np.sin(th)]


STRAIGHT = LaneMap.from_polylines([[[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]]])


# ------------------------------------------------------------------------------ projection


@pytest.mark.parametrize(
    ("point", "s", "d", "foot"),
    [
        ((5.0, 0.0), 5.0, 0.0, (5.0, 0.0)),
        ((5.0, 2.0), 5.0, 2.0, (5.0, 0.0)),
        ((15.0, -1.5), 15.0, -1.5, (15.0, 0.0)),
        ((-3.0, 1.0), -3.0, 1.0, (-3.0, 0.0)),
        ((26.0, -2.0), 26.0, -2.0, (26.0, 0.0)),
        ((10.0, 0.5), 10.0, 0.5, (10.0, 0.0)),
    ],
    ids=["on", "left", "right", "before-start", "past-end", "at-vertex"],
)
def test_straight_projection(point, s, d, foot):
    proj = project_onto_map(STRAIGHT, np.array([point]))
    assert proj.valid[0]
    assert proj.s[0] == pytest.approx(s)
    assert proj.d[0] == pytest.approx(d)
    np.testing.assert_allclose(proj.foot[0], foot, atol=1e-12)
    assert proj.heading[0] == pytest.approx(0.0)
    assert proj.curvature[0] == pytest.approx(0.0)
    # the clamped distance is the true distance to the polyline
    px, py = point
    want = np.hypot(px - np.clip(px, 0, 20), py)
    assert proj.distance[0] == pytest.approx(want)


def test_arc_projection_closed_form():
    """Points on the bisector of each chord of a regular CCW polygon inscribed in R."""
    radius, n = 30.0, 36
    lm = LaneMap.from_polylines([circle(radius, n, sweep=np.pi)])  # half circle, 36 chords
    dth = np.pi / n
    j = np.arange(2, n - 2)
    ang = (j + 0.5) * dth
    for rho in (radius - 1.0, radius + 1.5):
        pts = np.c_[rho * np.cos(ang), rho * np.sin(ang)]
        proj = project_onto_map(lm, pts)
        chord = 2 * radius * np.sin(dth / 2)
        np.testing.assert_allclose(proj.s, (j + 0.5) * chord, rtol=1e-12)
        # left of a CCW circle is inside: d = R cos(dth/2) - rho
        np.testing.assert_allclose(proj.d, radius * np.cos(dth / 2) - rho, atol=1e-12)
        np.testing.assert_allclose(wrap_angle(proj.heading - ang - np.pi / 2), 0.0, atol=1e-12)
        np.testing.assert_allclose(proj.curvature, 1.0 / radius, rtol=1e-3)


def test_full_circle_heading_wraps_and_curvature():
    lm = LaneMap.from_polylines([circle(10.0, 72)])
    ang = np.linspace(0.05, 2 * np.pi - 0.05, 50)
    proj = project_onto_map(lm, np.c_[11 * np.cos(ang), 11 * np.sin(ang)])
    assert np.all(proj.d < 0)  # outside a CCW circle: right of the driving direction
    np.testing.assert_allclose(np.cos(proj.heading), -np.sin(ang), atol=0.05)
    np.testing.assert_allclose(proj.curvature, 0.1, rtol=1e-3)
    assert np.all(np.diff(proj.s) > 0)


def test_repeated_vertices_do_not_change_projection():
    a = LaneMap.from_polylines([[[0, 0], [0, 0], [10, 0], [10, 0], [10, 10]]])
    b = LaneMap.from_polylines([[[0, 0], [10, 0], [10, 10]]])
    pts = np.array([[3.0, 1.0], [12.0, 5.0], [-1.0, -1.0], [10.0, 14.0]])
    pa, pb = project_onto_map(a, pts), project_onto_map(b, pts)
    np.testing.assert_allclose(pa.s, pb.s)
    np.testing.assert_allclose(pa.d, pb.d)
    assert pa.s[3] == pytest.approx(24.0)  # past the end: extrapolated
    assert pa.d[1] == pytest.approx(-2.0)  # right of the upward segment


def test_one_vertex_lane_is_never_chosen():
    lm = LaneMap.from_polylines([[[0.0, 0.0]], [[0.0, 5.0], [10.0, 5.0]]])
    proj = project_onto_map(lm, np.array([[0.0, 0.0], [1.0, 4.0]]))
    assert proj.lane.tolist() == [1, 1]
    on0 = project_onto_lanes(lm, np.array([[0.0, 0.0]]), np.array([0]))
    assert not on0.valid[0] and np.all(np.isfinite(on0.s))
    only = LaneMap.from_polylines([[[1.0, 1.0]]])
    p = project_onto_map(only, np.array([[0.0, 0.0]]))
    assert not p.valid[0] and p.lane[0] == -1 and np.isfinite(p.d[0])
    assert not project_onto_map(LaneMap.empty(), np.zeros((3, 2))).valid.any()


def test_project_onto_given_lanes():
    lm = LaneMap.from_polylines([[[0, 0], [10, 0]], [[0, 4], [10, 4]]])
    pts = np.array([[5.0, 1.0], [5.0, 1.0], [2.0, 3.0]])
    proj = project_onto_lanes(lm, pts, np.array([0, 1, -1]))
    assert proj.d[0] == pytest.approx(1.0)
    assert proj.d[1] == pytest.approx(-3.0)
    assert proj.valid.tolist() == [True, True, False]
    with pytest.raises(ValueError, match=r"lanes\[1\] = 5: lane index out of range"):
        project_onto_lanes(lm, pts, np.array([0, 5, 0]))
    with pytest.raises(ValueError, match=r"lanes\[0\] = 1.9 is not an integer lane index"):
        project_onto_lanes(lm, pts, [1.9, 0, 0])
    with pytest.raises(ValueError, match=r"lanes\[2\] = nan is not an integer"):
        project_onto_lanes(lm, pts, [0, 0, np.nan])
    with pytest.raises(ValueError, match=r"one entry per point \(3\), got 1"):
        project_onto_lanes(lm, pts, [0])
    np.testing.assert_array_equal(project_onto_lanes(lm, pts, [0.0, 1.0, -1.0]).d, proj.d)
    with pytest.raises(ValueError, match=r"\[N, 2\]"):
        project_onto_map(lm, np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"points\[1\] = \[inf, 0.0\] is not finite"):
        project_onto_map(lm, [[0.0, 0.0], [np.inf, 0.0]])


def test_associate_names_a_non_finite_heading():
    lm = LaneMap.from_polylines([[[0, 0], [10, 0]]])
    with pytest.raises(ValueError, match=r"heading\[1\] = nan is not finite"):
        associate(lm, [[5.0, 0.0], [6.0, 0.0]], [0.0, np.nan])


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    n_lanes=st.integers(1, 6),
    n_points=st.integers(0, 30),
)
def test_nearest_segment_matches_brute_force(seed, n_lanes, n_points):
    rng = np.random.default_rng(seed)
    lines = [np.cumsum(rng.normal(0, 5, (rng.integers(2, 30), 2)), axis=0) for _ in range(n_lanes)]
    lm = LaneMap.from_polylines(lines)
    pts = rng.uniform(-60, 60, (n_points, 2))
    seg, dist = nearest_segments(lm, pts, k=2)
    if lm.num_segments == 0 or n_points == 0:
        return
    u = (lm.seg_end - lm.seg_start) / lm.seg_length[:, None]
    brute = clamped_segment_distance(pts[:, None], lm.seg_start[None], u[None], lm.seg_length)
    np.testing.assert_allclose(dist, brute.min(axis=1), atol=1e-9)
    np.testing.assert_allclose(brute[np.arange(n_points), seg], dist, atol=1e-9)


def test_velocity_transforms_round_trip():
    rng = np.random.default_rng(1)
    v = rng.normal(0, 10, (20, 2))
    h, d, k = rng.uniform(-3, 3, 20), rng.normal(0, 1, 20), rng.normal(0, 0.05, 20)
    sd, dd = cartesian_velocity_to_frenet(v, h, d, k)
    np.testing.assert_allclose(frenet_velocity_to_cartesian(sd, dd, h, d, k), v, atol=1e-9)
    sd0, dd0 = cartesian_velocity_to_frenet(np.array([[3.0, 4.0]]), np.zeros(1), 0.0, 0.0)
    assert (sd0[0], dd0[0]) == (3.0, 4.0)


# ----------------------------------------------------------------------------- association


PARALLEL = LaneMap.from_polylines(
    [[[0, 0], [50, 0]], [[0, 3.5], [50, 3.5]], [[50, -3.5], [0, -3.5]]],
    ids=["right", "left", "oncoming"],
)


def test_associate_ranks_by_score():
    # a gate wider than the default (half a lane) so that the neighbour lane is a candidate
    a = associate(PARALLEL, np.array([[10.0, 1.0]]), np.array([0.0]), max_lateral=2.625)
    assert a.lane[0, :2].tolist() == [0, 1]  # |d| = 1 before |d| = 2.5
    assert a.valid[0].tolist() == [True, True, False, False]
    np.testing.assert_allclose(a.d[0, :2], [1.0, -2.5])
    np.testing.assert_allclose(a.score[0, :2], [1.0, 6.25])
    assert a.lane[0, 2] == -1 and np.isinf(a.score[0, 2])


def test_associate_thresholds():
    pos = np.array([[10.0, 0.2], [10.0, 0.2], [80.0, 0.0], [10.0, -2.0]])
    heading = np.array([0.0, 1.0, 0.0, 0.0])
    a = associate(PARALLEL, pos, heading, max_candidates=2, max_lateral=2.625)
    assert a.lane[0, 0] == 0
    assert not a.valid[1].any()  # 1 rad > pi/4
    assert not a.valid[2].any()  # 30 m beyond the lane end
    assert a.lane[3].tolist() == [0, -1]  # the nearer oncoming lane is 180 deg off
    assert a.heading_diff[0, 0] == pytest.approx(0.0)
    a2 = associate(PARALLEL, pos, heading, max_lateral=0.1)
    assert not a2.valid.any()
    with pytest.raises(ValueError, match="max_heading"):
        associate(PARALLEL, pos, heading, max_heading=-1.0)
    e = associate(LaneMap.empty(), pos, heading)
    assert e.lane.shape == (4, 4) and not e.valid.any()


def test_associate_brute_force_path_matches_kd_path():
    rng = np.random.default_rng(3)
    lines = [np.c_[np.linspace(0, 100, 200), np.full(200, 3.5 * k)] for k in range(6)]
    lm = LaneMap.from_polylines(lines)
    pos = np.c_[rng.uniform(0, 100, 50), rng.uniform(-2, 20, 50)]
    a = associate(lm, pos, np.zeros(50), max_candidates=6)
    for i in range(50):
        dists = np.abs(pos[i, 1] - 3.5 * np.arange(6))
        want = set(np.flatnonzero(dists <= DEFAULT_MAX_LATERAL_FRACTION * 3.5).tolist())
        assert set(a.lane[i][a.valid[i]].tolist()) == want



# ---------------------------------------------------------------------------------- routes


def test_route_batch_from_polylines_and_padding():
    rb = RouteBatch.from_polylines([[[0, 0], [10, 0]], [[0, 0], [0, 0], [3, 4], [6, 8]]])
    assert rb.num_vertices.tolist() == [2, 3]
    np.testing.assert_allclose(rb.length, [10.0, 10.0])
    np.testing.assert_allclose(rb.s[0], [0.0, 10.0, 10.0])
    with pytest.raises(ValueError, match="route 0"):
        RouteBatch.from_polylines([[[1, 1], [1, 1]]])



@given(st.integers(0, 10_000), st.integers(0, 4), st.integers(1, 4))
@settings(max_examples=40, deadline=None)
def test_extended_route_batch_equals_building_all_at_once(seed, n_old, n_new):
    # the shared route store grows by `extended`: the rows must be those of one build
    rng = np.random.default_rng(seed)

    def line() -> np.ndarray:
        k = int(rng.integers(2, 9))
        return np.cumsum(rng.normal(size=(k, 2)) + np.array([2.0, 0.0]), axis=0)

    lines = [line() for _ in range(n_old + n_new)]
    lanes = [tuple(rng.integers(0, 9, size=int(rng.integers(1, 4))).tolist()) for _ in lines]
    whole = RouteBatch.from_polylines(lines, lanes)
    if n_old:
        grown = RouteBatch.from_polylines(lines[:n_old], lanes[:n_old]).extended(
            lines[n_old:], lanes[n_old:]
        )
    else:
        grown = RouteBatch.from_polylines([], []).extended(lines, lanes)
    for field in whole.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(grown, field), getattr(whole, field), err_msg=field)
    with pytest.raises(ValueError, match=f"route {len(lines)}"):
        whole.extended([[[1, 1], [1, 1]]])


def test_shared_route_store_is_append_only():
    lm = LaneMap.from_polylines(
        [[[0, 0], [10, 0]], [[10, 0], [20, 0]], [[10, 0], [15, 5]]],
        successors=[[1, 2], [], []],
    )
    store = RouteStore(lm)
    first, _, _, rows_a = build_route_templates(lm, np.array([1]), np.array([5.0]), store=store)
    second, _, _, rows_b = build_route_templates(
        lm, np.array([1, 0]), np.array([5.0, 15.0]), store=store
    )
    assert rows_b[0] == rows_a[0]  # an existing route keeps its row
    assert second.num_routes == first.num_routes + 2  # (0, 1) and (0, 2) are new
    fresh, _, _, rows_f = build_route_templates(lm, np.array([1, 0]), np.array([5.0, 15.0]))
    for got, want in zip(rows_b, rows_f, strict=True):  # same routes (padding may differ)
        nv = int(fresh.num_vertices[want])
        assert second.num_vertices[got] == nv
        np.testing.assert_array_equal(second.vertices[got, :nv], fresh.vertices[want, :nv])
        np.testing.assert_array_equal(second.s[got, :nv], fresh.s[want, :nv])
        np.testing.assert_array_equal(second.seg_dir[got, : nv - 1], fresh.seg_dir[want, : nv - 1])

def test_frenet_round_trip_on_arc_route():
    rb = RouteBatch.from_polylines([circle(20.0, 90, sweep=np.pi)] * 3)
    s = np.array([5.0, 30.0, 55.0])
    d = np.array([1.0, -2.0, 0.5])
    xy, heading, _ = frenet_to_cartesian(rb, s, d)
    proj = project_on_routes(rb, xy)
    np.testing.assert_allclose(proj.s, s, atol=1e-9)
    np.testing.assert_allclose(proj.d, d, atol=1e-9)
    np.testing.assert_allclose(proj.heading, heading)
    on, _ = point_on_routes(rb, s)
    np.testing.assert_allclose(np.hypot(on[:, 0], on[:, 1]), 20.0, rtol=2e-4)


def test_route_ends_extrapolate():
    rb = RouteBatch.from_polylines([[[0, 0], [10, 0], [10, 10]]])
    xy, h, seg = frenet_to_cartesian(rb, np.array([25.0]), np.array([1.0]))
    np.testing.assert_allclose(xy[0], [9.0, 15.0])
    assert seg[0] == 1 and h[0] == pytest.approx(np.pi / 2)
    xy, _, seg = frenet_to_cartesian(rb, np.array([-4.0]))
    np.testing.assert_allclose(xy[0], [-4.0, 0.0])
    proj = project_on_routes(rb, np.array([[-4.0, 2.0]]))
    assert proj.s[0] == pytest.approx(-4.0) and proj.d[0] == pytest.approx(2.0)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), window=st.integers(2, 6))
def test_windowed_queries_match_full_search(seed, window):
    rng = np.random.default_rng(seed)
    r = 8
    rb = RouteBatch.from_polylines(
        [circle(rng.uniform(10, 40), int(rng.integers(5, 60)), sweep=np.pi) for _ in range(r)]
    )
    s = rng.uniform(0, 1, r) * rb.length
    full = locate_on_routes(rb, s)
    hint = np.clip(full + rng.integers(-3, 4, r), 0, rb.num_segments - 1)
    np.testing.assert_array_equal(locate_on_routes(rb, s, hint, window), full)
    # near the route the answer is within hint - 1 .. hint + 1 (window >= 2)
    xy, _, seg = frenet_to_cartesian(rb, s, rng.uniform(-0.3, 0.3, r))
    p_full = project_on_routes(rb, xy)
    p_hint = project_on_routes(rb, xy, seg_hint=seg, window=window)
    np.testing.assert_allclose(p_hint.s, p_full.s, atol=1e-9)
    np.testing.assert_allclose(p_hint.d, p_full.d, atol=1e-9)


def test_route_index_shares_routes():
    rb = RouteBatch.from_polylines([[[0, 0], [10, 0]], [[0, 0], [0, 10]]])
    pts = np.array([[5.0, 1.0], [1.0, 5.0], [2.0, -1.0]])
    proj = project_on_routes(rb, pts, route_index=np.array([0, 1, 0]))
    np.testing.assert_allclose(proj.s, [5.0, 5.0, 2.0])
    np.testing.assert_allclose(proj.d, [1.0, -1.0, -1.0])
    with pytest.raises(ValueError, match="route_index"):
        project_on_routes(rb, pts, route_index=np.array([0, 2, 0]))


FORK = LaneMap.from_polylines(
    [
        [[0, 0], [20, 0]],
        [[20, 0], [40, 0]],  # straight on
        [[20, 0], [35, 10]],  # branch to the left
        [[40, 0], [60, 0]],
    ],
    ids=["in", "straight", "left", "far"],
    successors={"in": ["left", "straight"], "straight": ["far"]},
)


def test_enumerate_routes_branches_straightest_first():
    routes = enumerate_routes(FORK, 0, 100.0, max_routes=4)
    assert routes == [(0, 1, 3), (0, 2)]
    assert enumerate_routes(FORK, 0, 100.0, max_routes=1) == [(0, 1, 3)]
    assert enumerate_routes(FORK, 0, 10.0) == [(0,)]
    with pytest.raises(ValueError, match="max_routes"):
        enumerate_routes(FORK, 0, 10.0, max_routes=0)


def test_cycles_terminate():
    ring = LaneMap.from_polylines(
        [circle(10, 18, sweep=np.pi), circle(10, 18, start=np.pi, sweep=np.pi)],
        successors=[[1], [0]],
    )
    (route,) = enumerate_routes(ring, 0, 200.0)
    assert len(route) == 7 and route[:3] == (0, 1, 0)  # 7 half circles of 31.37 m >= 200 m
    # zero-length lanes in a cycle still terminate
    dots = LaneMap.from_polylines([[[0, 0]], [[0, 0]]], successors=[[1], [0]])
    (route,) = enumerate_routes(dots, 0, 10.0)
    assert len(route) == 64


def test_build_routes_rows_and_geometry():
    rb, q, rank = build_routes(FORK, np.array([0, 1, 0]), np.array([45.0, 10.0, 45.0]), 3)
    assert q.tolist() == [0, 0, 1, 2, 2]
    assert rank.tolist() == [0, 1, 0, 0, 1]
    assert rb.lanes[0].tolist()[:3] == [0, 1, 3]
    assert rb.lanes[1].tolist()[:2] == [0, 2]
    np.testing.assert_allclose(rb.length[:2], [60.0, 20.0 + np.hypot(15, 10)])
    tpl, q2, _, row = build_route_templates(FORK, np.array([0, 1, 0]), [45.0, 10.0, 45.0], 3)
    assert tpl.num_routes == 3 and q2.tolist() == q.tolist()
    np.testing.assert_allclose(tpl.vertices[row], rb.vertices)
    with pytest.raises(ValueError, match="out of range"):
        build_routes(FORK, np.array([7]), 10.0)
    one = LaneMap.from_polylines([[[0, 0]]])
    with pytest.raises(ValueError, match="no segment"):
        build_routes(one, np.array([0]), 10.0)


def test_associate_uses_each_lanes_width():
    lm = LaneMap.from_polylines([[[0, 0], [50, 0]], [[0, 10], [50, 10]]], widths=[2.0, 6.0])
    # 1.1 m from lane 0 (limit 0.5 * 2 = 1 m), 2.9 m from lane 1 (limit 3 m)
    a = associate(lm, np.array([[10.0, 1.1], [10.0, 7.1]]), np.zeros(2))
    assert not a.valid[0].any()
    assert a.lane[1, 0] == 1 and a.d[1, 0] == pytest.approx(-2.9)


def test_association_does_not_extrapolate_lanes_into_their_predecessor() -> None:
    """A car just before a fork belongs to its approach lane, not to a turn lane's extension.

    Regression: 0.5 m before an intersection, a heading jitter of -0.03 rad made the
    right-turn lane (extrapolated backwards, s < 0) the best candidate.
    """
    turn = np.c_[10 + 7 * np.sin(np.linspace(0, np.pi / 2, 20)),
                 -7 + 7 * np.cos(np.linspace(0, np.pi / 2, 20))]
    lanes = LaneMap.from_polylines(
        [[(0.0, 0.0), (10.0, 0.0)], [(10.0, 0.0), (20.0, 0.0)], turn],
        ids=["approach", "straight", "turn"],
        successors={"approach": ["straight", "turn"]},
    )
    a = associate(lanes, np.array([[9.5, -0.1]]), np.array([-0.03]))
    got = [lanes.ids[j] for j, ok in zip(a.lane[0], a.valid[0], strict=True) if ok]
    assert got == ["approach"]
    # past the approach lane's end the successors take over
    b = associate(lanes, np.array([[10.5, -0.1]]), np.array([-0.03]))
    assert "approach" not in [lanes.ids[j] for j, ok in zip(b.lane[0], b.valid[0], strict=True)
                              if ok]
    # at the map's boundary (no predecessor) a lane still extrapolates
    c = associate(lanes, np.array([[-1.0, 0.2]]), np.array([0.0]))
    assert lanes.ids[c.lane[0, 0]] == "approach" and c.s[0, 0] == pytest.approx(-1.0)


# ------------------------------------------------------------------------ LaneMap successors

TWO_LANES = [[[0.0, 0.0], [50.0, 0.0]], [[50.0, 0.0], [100.0, 0.0]]]


@pytest.mark.parametrize(
    ("ids", "successors"),
    [
        (None, [[1], []]),  # indices with the default ids
        (None, {"0": ["1"]}),
        (["a", "b"], {"a": ["b"]}),
        (["a", "b"], [[1], []]),  # an int that is no id is an index
        ([10, 20], {10: [20]}),  # integer ids: keys and entries are both ids
        ([1, 0], {1: [0]}),  # ... even where an id is also a valid index
        (["a", "b"], [np.array([1]), []]),
    ],
)
def test_successors_name_lanes_the_same_way_in_keys_and_entries(ids, successors):
    lm = LaneMap.from_polylines(TWO_LANES, ids=ids, successors=successors)
    assert lm.successors == ((1,), ())


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"successors": [[-1], []]}, "successor -1 is neither a lane id nor a lane index 0..1"),
        ({"successors": [[2], []]}, "successor 2 is neither"),
        ({"successors": {"x": ["1"]}}, "successors key 'x' is neither"),
        ({"successors": [[1]]}, "1 successor lists for 2 centre lines"),
        ({"successors": ["1", []]}, "successors of lane '0' must be a list of lanes"),
        ({"successors": [[], [0]]}, "lane '1' ends 100 m from the start of its successor '0'"),
        ({"successors": [[0], []]}, "continues into itself only when closed"),
    ],
)
def test_bad_successors_are_refused_by_name(kwargs, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        LaneMap.from_polylines(TWO_LANES, **kwargs)


def test_successor_gap_limit_is_configurable_and_closed_loops_may_continue_into_themselves():
    gapped = [[[0.0, 0.0], [50.0, 0.0]], [[62.0, 0.0], [100.0, 0.0]]]
    with pytest.raises(ValueError, match="12 m"):
        LaneMap.from_polylines(gapped, successors=[[1], []])
    assert LaneMap.from_polylines(
        gapped, successors=[[1], []], max_successor_gap_m=12.5
    ).successors == ((1,), ())
    th = np.linspace(0.0, 2 * np.pi, 73)
    loop = LaneMap.from_polylines([np.c_[30 * np.cos(th), 30 * np.sin(th)]], successors=[[0]])
    assert loop.successors == ((0,),)


@pytest.mark.parametrize(
    ("lane", "length", "message"),
    [
        ([0.6], [10.0], r"lane\[0\] = 0.6 is not an integer lane index"),
        ([0], [np.nan], r"length\[0\] = nan must be a finite number >= 0 m"),
        ([0, 1], [10.0, -1.0], r"length\[1\] = -1.0 must be"),
        ([3], [10.0], "lane index 3 out of range"),
    ],
)
def test_build_routes_refuses_bad_queries_by_name(lane, length, message):
    lm = LaneMap.from_polylines(TWO_LANES, successors=[[1], []])
    with pytest.raises(ValueError, match=message):
        build_routes(lm, lane, length)
    routes, rq, _ = build_routes(lm, [0.0], [60.0])  # integral floats are lane indices
    assert rq.tolist() == [0] and routes.num_vertices[0] == 3
