"""`lane_frenet_to_cartesian`: closed forms, the inverse of `project_onto_lanes`, edge cases."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from reference_geometry import clamped_segment_distance

from glk_env.geometry import (
    LaneMap,
    LanePoint,
    cartesian_velocity_to_frenet,
    lane_frenet_to_cartesian,
    lane_segment_offsets,
    project_onto_lanes,
)
from glk_env.scene import wrap_angle


def circle(radius: float, n: int, sweep: float = 2 * np.pi) -> np.ndarray:
    """CCW polyline of n chords inscribed in a circle of `radius` about the origin from angle 0."""
    th = np.linspace(0.0, sweep, n + 1)
    return radius * np.c_[np.cos(th), np.sin(th)]


def reference(lm: LaneMap, lane: int, s: float, d: float) -> tuple[float, float, float, float]:
    """Scalar loop version of the documented convention: `(x, y, heading, curvature)`."""
    off = lane_segment_offsets(lm)
    segs = range(off[lane], off[lane + 1])
    j = segs[-1]
    for k in segs:  # the first segment ending at or after s (s0 < s <= s0 + length)
        if s <= lm.seg_s0[k] + lm.seg_length[k]:
            j = k
            break
    a, b = lm.seg_start[j], lm.seg_end[j]
    u = (b - a) / lm.seg_length[j]
    p = a + (s - lm.seg_s0[j]) * u + d * np.array([-u[1], u[0]])
    return float(p[0]), float(p[1]), float(lm.seg_heading[j]), float(lm.seg_curvature[j])


STRAIGHT = LaneMap.from_polylines([[[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]]])
ELL = LaneMap.from_polylines([[[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]])  # left turn at (10, 0)
MIXED = LaneMap.from_polylines(
    [
        [[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]],
        [[5.0, 5.0]],  # one vertex: no segment
        [[20.0, 10.0], [0.0, 10.0]],  # reversed direction
        [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]],
        [[2.0, 3.0], [2.0, 3.0], [2.0, 3.0]],  # repeated vertices collapse to one vertex
    ]
)


# ---------------------------------------------------------------------------- closed forms


@pytest.mark.parametrize("s", [-3.0, 0.0, 2.5, 10.0, 17.0, 20.0, 26.0])
@pytest.mark.parametrize("d", [-1.5, 0.0, 2.0])
def test_straight_lane_is_identity(s, d):
    out = lane_frenet_to_cartesian(STRAIGHT, np.array([0]), np.array([s]), np.array([d]))
    np.testing.assert_allclose(out.xy, [[s, d]], atol=1e-12)
    assert out.heading[0] == 0.0 and out.curvature[0] == 0.0 and out.valid[0]
    assert out.velocity is None


def test_rotated_straight_lane():
    u = np.array([0.6, 0.8])
    lm = LaneMap.from_polylines([[[1.0, 2.0], [1.0 + 30 * u[0], 2.0 + 30 * u[1]]]])
    s, d = np.array([-4.0, 0.0, 12.0, 35.0]), np.array([1.0, -2.0, 0.5, 0.0])
    out = lane_frenet_to_cartesian(lm, np.zeros(4, int), s, d)
    want = np.array([1.0, 2.0]) + s[:, None] * u + d[:, None] * np.array([-u[1], u[0]])
    np.testing.assert_allclose(out.xy, want, atol=1e-12)
    np.testing.assert_allclose(out.heading, np.arctan2(0.8, 0.6), atol=1e-15)


def test_fine_arc_matches_circle_within_chord_error():
    """Point at angle s/R on radius R - d (left of a CCW circle is inside).

    With chord angle delta and chord c = 2 R sin(delta / 2), the polyline point at s is within
    `R delta^2 / 8` (linear interpolation of the arc over one chord) `+ |d| delta / 2` (chord
    normal vs radius) `+ (R + |d|) |s| |delta / c - 1 / R|` (polyline vs circle arc length).
    """
    radius, n, sweep = 50.0, 2000, np.pi / 2
    lm = LaneMap.from_polylines([circle(radius, n, sweep)])
    delta = sweep / n
    chord = 2 * radius * np.sin(delta / 2)
    rng = np.random.default_rng(0)
    s = rng.uniform(0.0, lm.lengths[0], 500)
    d = rng.uniform(-2.0, 2.0, 500)
    out = lane_frenet_to_cartesian(lm, np.zeros(500, int), s, d)
    phi = s / radius
    want = (radius - d)[:, None] * np.c_[np.cos(phi), np.sin(phi)]
    bound = (
        radius * delta**2 / 8
        + np.abs(d) * delta / 2
        + (radius + np.abs(d)) * s * abs(delta / chord - 1 / radius)
    )
    err = np.hypot(*(out.xy - want).T)
    assert np.all(err <= bound * (1 + 1e-9) + 1e-12)
    assert bound.max() < 1e-3
    # heading: the chord's, within delta / 2 of the circle's tangent (plus the same s mismatch)
    dh = np.abs(wrap_angle(out.heading - phi - np.pi / 2))
    assert np.all(dh <= delta / 2 + s * abs(delta / chord - 1 / radius) + 1e-9)
    np.testing.assert_allclose(out.curvature, delta / chord, rtol=1e-6)
    np.testing.assert_allclose(out.curvature, 1 / radius, rtol=1e-6)


def test_full_circle():
    radius, n = 10.0, 72
    lm = LaneMap.from_polylines([circle(radius, n)])  # closed: last vertex == first
    delta = 2 * np.pi / n
    chord = 2 * radius * np.sin(delta / 2)
    assert lm.lengths[0] == pytest.approx(n * chord)
    ends = lane_frenet_to_cartesian(
        lm, np.zeros(2, int), np.array([0.0, lm.lengths[0]]), np.zeros(2)
    )
    np.testing.assert_allclose(ends.xy, [[radius, 0.0], [radius, 0.0]], atol=1e-12)  # closes
    assert wrap_angle(ends.heading[1] - ends.heading[0]) == pytest.approx(-delta)
    # off the line the seam's two chords have normals delta apart: mirror images about y = 0
    off = lane_frenet_to_cartesian(lm, np.zeros(2, int), np.array([0.0, lm.lengths[0]]), np.ones(2))
    np.testing.assert_allclose(off.xy[1], off.xy[0] * [1.0, -1.0], atol=1e-12)
    # chord midpoints: exactly on radius R cos(delta / 2) - d at the chord's mid angle
    j = np.arange(n)
    d = np.linspace(-2.0, 2.0, n)
    out = lane_frenet_to_cartesian(lm, np.zeros(n, int), (j + 0.5) * chord, d)
    ang = (j + 0.5) * delta
    rho = radius * np.cos(delta / 2) - d
    np.testing.assert_allclose(out.xy, rho[:, None] * np.c_[np.cos(ang), np.sin(ang)], atol=1e-11)
    np.testing.assert_allclose(wrap_angle(out.heading - ang - np.pi / 2), 0.0, atol=1e-12)
    np.testing.assert_allclose(out.curvature, delta / chord, rtol=1e-9)
    back = project_onto_lanes(lm, out.xy, np.zeros(n, int))
    np.testing.assert_allclose(back.s, (j + 0.5) * chord, atol=1e-9)
    np.testing.assert_allclose(back.d, d, atol=1e-9)


# ------------------------------------------------------------------------------ round trips


def test_round_trip_on_smooth_lanes():
    """project_onto_lanes(lane_frenet_to_cartesian(s, d)) == (s, d) on several lanes at once."""
    x = np.linspace(0.0, 100.0, 101)
    lines = [
        np.c_[x, 3.0 * np.sin(x / 15.0)],
        circle(30.0, 90, np.pi)[::-1],  # clockwise half circle: right turns, negative curvature
        np.c_[x[::-1], 20.0 + 0.002 * x**2],
    ]
    lm = LaneMap.from_polylines(lines)
    rng = np.random.default_rng(7)
    m = 3000
    lanes = rng.integers(0, 3, m)
    s = rng.uniform(0.0, 1.0, m) * lm.lengths[lanes]
    d = rng.uniform(-1.75, 1.75, m)
    out = lane_frenet_to_cartesian(lm, lanes, s, d)
    back = project_onto_lanes(lm, out.xy, lanes)
    # Inside a bend two (s, d) name the same point within |d| tan(turn / 2) of a vertex; the
    # turns here are <= 2 deg, so that band is < 0.03 m wide: leave out what falls in it.
    t = s - lm.seg_s0[out.seg]
    far = (t > 0.05) & (lm.seg_length[out.seg] - t > 0.05)
    assert far.mean() > 0.85
    np.testing.assert_allclose(back.s[far], s[far], atol=1e-9)
    np.testing.assert_allclose(back.d[far], d[far], atol=1e-9)
    assert np.array_equal(back.seg[far], out.seg[far])
    np.testing.assert_array_equal(back.heading[far], out.heading[far])
    np.testing.assert_array_equal(back.curvature[far], out.curvature[far])
    # the other way round holds everywhere: every (s, d) names its own point back
    again = lane_frenet_to_cartesian(lm, lanes, back.s, back.d)
    np.testing.assert_allclose(again.xy, out.xy, atol=1e-9)


def test_velocity_round_trip():
    lm = LaneMap.from_polylines([circle(20.0, 400, np.pi), [[0.0, 0.0], [50.0, 0.0]]])
    rng = np.random.default_rng(3)
    m = 200
    lanes = rng.integers(0, 2, m)
    s = rng.uniform(0.0, 1.0, m) * lm.lengths[lanes]
    d, s_dot, d_dot = rng.uniform(-2, 2, m), rng.normal(10, 5, m), rng.normal(0, 1, m)
    out = lane_frenet_to_cartesian(lm, lanes, s, d, s_dot, d_dot)
    assert out.velocity is not None and out.velocity.shape == (m, 2)
    sd, dd = cartesian_velocity_to_frenet(out.velocity, out.heading, d, out.curvature)
    np.testing.assert_allclose(sd, s_dot, atol=1e-9)
    np.testing.assert_allclose(dd, d_dot, atol=1e-9)
    # straight lane: v = (s_dot, d_dot); arc: tangential speed s_dot (1 - d / R)
    st_ = lanes == 1
    np.testing.assert_allclose(out.velocity[st_], np.c_[s_dot, d_dot][st_], atol=1e-12)
    arc = ~st_
    vt = np.einsum("ij,ij->i", out.velocity, np.c_[np.cos(out.heading), np.sin(out.heading)])
    np.testing.assert_allclose(vt[arc], (s_dot * (1 - out.curvature * d))[arc], atol=1e-12)
    np.testing.assert_allclose(out.curvature[arc], 1 / 20.0, rtol=1e-4)
    # through the projection of the point (where it picks the same segment: not inside a bend
    # within |d| tan(turn / 2) of a vertex)
    back = project_onto_lanes(lm, out.xy, lanes)
    same = back.seg == out.seg
    assert same.mean() > 0.9
    sd2, dd2 = cartesian_velocity_to_frenet(out.velocity, back.heading, back.d, back.curvature)
    np.testing.assert_allclose(sd2[same], s_dot[same], atol=1e-9)
    np.testing.assert_allclose(dd2[same], d_dot[same], atol=1e-9)


# ------------------------------------------------------------------------ ends and vertices


def test_lane_ends_extrapolate_like_the_projection():
    s = np.array([-2.0, -2.0, 24.0, 30.0])
    d = np.array([1.0, -1.0, -2.0, 0.5])
    out = lane_frenet_to_cartesian(ELL, np.zeros(4, int), s, d)
    # before the start: along the first segment (+x); past the end: along the last (+y)
    np.testing.assert_allclose(out.xy, [[-2.0, 1.0], [-2.0, -1.0], [12.0, 14.0], [9.5, 20.0]])
    np.testing.assert_allclose(out.heading, [0.0, 0.0, np.pi / 2, np.pi / 2])
    assert out.seg.tolist() == [0, 0, 1, 1]
    back = project_onto_lanes(ELL, out.xy, np.zeros(4, int))
    np.testing.assert_allclose(back.s, s, atol=1e-12)
    np.testing.assert_allclose(back.d, d, atol=1e-12)


def test_interior_vertex_takes_the_earlier_segment():
    out = lane_frenet_to_cartesian(ELL, np.zeros(3, int), np.full(3, 10.0), np.array([-1, 0, 1.0]))
    assert out.seg.tolist() == [0, 0, 0]
    np.testing.assert_allclose(out.xy, [[10.0, -1.0], [10.0, 0.0], [10.0, 1.0]])
    back = project_onto_lanes(ELL, out.xy, np.zeros(3, int))
    # outside the bend and on the line the projection's tie goes to the earlier segment too
    np.testing.assert_allclose(back.s[:2], [10.0, 10.0])
    np.testing.assert_allclose(back.d[:2], [-1.0, 0.0])
    # inside the bend (10, 1) is also (s, d) = (11, 0) on the next segment, which is nearer
    assert (back.s[2], back.d[2]) == pytest.approx((11.0, 0.0))
    again = lane_frenet_to_cartesian(ELL, np.zeros(1, int), back.s[2:], back.d[2:])
    np.testing.assert_allclose(again.xy, out.xy[2:], atol=1e-12)


def test_matches_scalar_reference_across_lanes():
    rng = np.random.default_rng(11)
    m = 400
    lanes = rng.choice([0, 2, 3], m)
    s = rng.uniform(-5.0, 35.0, m)
    s[:30] = rng.choice([0.0, 10.0, 20.0], 30)  # exactly on vertices and ends
    d = rng.uniform(-3.0, 3.0, m)
    out = lane_frenet_to_cartesian(MIXED, lanes, s, d)
    want = np.array([reference(MIXED, la, a, b) for la, a, b in zip(lanes, s, d, strict=True)])
    np.testing.assert_allclose(out.xy, want[:, :2], atol=1e-12)
    np.testing.assert_array_equal(out.heading, want[:, 2])
    np.testing.assert_array_equal(out.curvature, want[:, 3])
    assert out.valid.all()


# -------------------------------------------------------------------------- degenerate input


def test_repeated_vertices_change_nothing():
    a = LaneMap.from_polylines([[[0, 0], [0, 0], [10, 0], [10, 0], [10, 10]]])
    s, d = np.array([-1.0, 3.0, 10.0, 14.0, 30.0]), np.array([0.5, -1.0, 1.0, 2.0, 0.0])
    pa = lane_frenet_to_cartesian(a, np.zeros(5, int), s, d)
    pb = lane_frenet_to_cartesian(ELL, np.zeros(5, int), s, d)
    np.testing.assert_array_equal(pa.xy, pb.xy)
    np.testing.assert_array_equal(pa.heading, pb.heading)
    assert np.all(np.isfinite(pa.xy)) and pa.valid.all()


def test_one_vertex_lanes_and_no_lane_are_finite_and_invalid():
    lanes = np.array([1, 4, -1, 0])
    s, d = np.array([3.0, -2.0, 1.0, 4.0]), np.array([1.0, 2.0, 3.0, 0.0])
    out = lane_frenet_to_cartesian(MIXED, lanes, s, d, np.ones(4), np.ones(4))
    assert out.valid.tolist() == [False, False, False, True]
    assert out.seg.tolist()[:3] == [-1, -1, -1]
    np.testing.assert_array_equal(out.xy[:3], [[5.0, 5.0], [2.0, 3.0], [0.0, 0.0]])
    np.testing.assert_array_equal(out.heading[:3], 0.0)
    assert out.velocity is not None
    np.testing.assert_array_equal(out.velocity[:3], 0.0)
    np.testing.assert_allclose(out.xy[3], [4.0, 0.0])
    for arr in (out.xy, out.heading, out.curvature, out.velocity):
        assert np.all(np.isfinite(arr))
    only = LaneMap.from_polylines([[[1.0, 1.0]]])
    p = lane_frenet_to_cartesian(only, np.array([0, -1]), np.zeros(2), np.ones(2))
    assert not p.valid.any() and p.xy.tolist() == [[1.0, 1.0], [0.0, 0.0]]
    e = lane_frenet_to_cartesian(LaneMap.empty(), np.array([-1]), np.zeros(1), np.zeros(1))
    assert not e.valid[0] and e.xy.tolist() == [[0.0, 0.0]]


@pytest.mark.parametrize("lm", [MIXED, LaneMap.empty()], ids=["map", "empty-map"])
def test_empty_input(lm):
    z = np.zeros(0)
    out = lane_frenet_to_cartesian(lm, np.zeros(0, int), z, z, z, z)
    assert isinstance(out, LanePoint)
    assert out.xy.shape == (0, 2) and out.heading.shape == (0,) and out.curvature.shape == (0,)
    assert out.seg.shape == (0,) and out.valid.shape == (0,)
    assert out.velocity is not None and out.velocity.shape == (0, 2)
    assert lane_frenet_to_cartesian(lm, [], [], []).velocity is None


# ------------------------------------------------------------------------------------ errors


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"lanes": [0, 5, 0]}, r"lanes\[1\] = 5: lane index out of range for a map of 5 lanes"),
        ({"lanes": [0, 0, -2]}, r"lanes\[2\] = -2"),
        ({"lanes": [0.0, 0.5, 1.0]}, r"lanes\[1\] = 0\.5 is not an integer"),
        ({"lanes": [[0, 0, 0]]}, r"lanes must have shape \[N\]"),
        ({"s": [1.0, 2.0]}, r"s must have shape \[N\] = \(3,\)"),
        ({"d": np.zeros((3, 1))}, r"d must have shape \[N\]"),
        ({"s": [1.0, 2.0, np.nan]}, r"s\[2\] = nan is not finite"),
        ({"d": [0.0, np.inf, 0.0]}, r"d\[1\] = inf is not finite"),
        ({"s_dot": [1.0, np.nan, 0.0], "d_dot": [0.0] * 3}, r"s_dot\[1\] = nan"),
        ({"s_dot": [1.0] * 3, "d_dot": [0.0] * 2}, r"d_dot must have shape"),
        ({"s_dot": [1.0] * 3}, r"d_dot is missing"),
        ({"d_dot": [1.0] * 3}, r"s_dot is missing"),
    ],
)
def test_bad_input_raises_naming_the_argument(kwargs, match):
    args = {"lanes": [0, 2, 3], "s": [1.0, 2.0, 3.0], "d": [0.0, 0.0, 0.0]} | kwargs
    with pytest.raises(ValueError, match=match):
        lane_frenet_to_cartesian(MIXED, **args)


def test_lane_on_an_empty_map_raises():
    with pytest.raises(ValueError, match=r"lanes\[0\] = 0: .* map of 0 lanes"):
        lane_frenet_to_cartesian(LaneMap.empty(), [0], [0.0], [0.0])


# ------------------------------------------------------------------------------- properties


def random_map(rng: np.random.Generator, n_lanes: int) -> LaneMap:
    lines = []
    for _ in range(n_lanes):
        k = int(rng.integers(1, 15))
        steps = rng.normal(0, 4, (k, 2))
        steps[rng.random(k) < 0.15] = 0.0  # some repeated vertices
        lines.append(np.cumsum(steps, axis=0))
    return LaneMap.from_polylines(lines)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 100_000), n_lanes=st.integers(1, 5), n=st.integers(0, 40))
def test_property_inverse_of_projection(seed, n_lanes, n):
    """On random lanes (random walks, with repeated and one-vertex lanes):

    - batched output equals the scalar reference;
    - project(frenet_to_cartesian(s, d)) == (s, d) wherever the segment holding s is the
      lane's strictly nearest one to the point (the projection's own choice);
    - frenet_to_cartesian(project(p)) == p wherever the projection's foot is not clamped;
    - Frenet rates survive the velocity round trip.
    """
    rng = np.random.default_rng(seed)
    lm = random_map(rng, n_lanes)
    lanes = rng.integers(-1, n_lanes, n)
    s = rng.uniform(-5.0, 5.0, n) + rng.uniform(0.0, 1.0, n) * lm.lengths[np.maximum(lanes, 0)]
    d = rng.uniform(-3.0, 3.0, n)
    s_dot, d_dot = rng.normal(8.0, 4.0, n), rng.normal(0.0, 1.0, n)
    out = lane_frenet_to_cartesian(lm, lanes, s, d, s_dot, d_dot)
    assert np.all(np.isfinite(out.xy)) and np.all(np.isfinite(out.heading))
    has_seg = np.diff(lane_segment_offsets(lm)) > 0
    assert np.array_equal(out.valid, (lanes >= 0) & has_seg[np.maximum(lanes, 0)])
    if lm.num_segments == 0:  # only one-vertex lanes
        return
    for i in np.flatnonzero(out.valid):
        x, y, h, k = reference(lm, lanes[i], s[i], d[i])
        np.testing.assert_allclose(out.xy[i], [x, y], atol=1e-12)
        assert (out.heading[i], out.curvature[i]) == (h, k)

    # (s, d) -> xy -> (s, d) where the holding segment is strictly the nearest
    u = (lm.seg_end - lm.seg_start) / np.maximum(lm.seg_length, 1e-300)[:, None]
    dist = clamped_segment_distance(out.xy[:, None], lm.seg_start[None], u[None], lm.seg_length)
    same_lane = lm.seg_lane[None, :] == lanes[:, None]
    dist = np.where(same_lane, dist, np.inf)
    mine = dist[np.arange(n), np.maximum(out.seg, 0)]
    others = np.where(np.arange(lm.num_segments)[None] == out.seg[:, None], np.inf, dist)
    nearest = out.valid & (mine + 1e-7 < others.min(axis=1, initial=np.inf))
    back = project_onto_lanes(lm, out.xy, lanes)
    assert np.array_equal(back.valid, out.valid)
    np.testing.assert_allclose(back.s[nearest], s[nearest], atol=1e-9)
    np.testing.assert_allclose(back.d[nearest], d[nearest], atol=1e-9)
    assert np.array_equal(back.seg[nearest], out.seg[nearest])

    # velocity: Frenet rates back from the Cartesian velocity (away from the curvature centre)
    assert out.velocity is not None
    fine = out.valid & (1.0 - out.curvature * d > 1e-3)
    sd, dd = cartesian_velocity_to_frenet(out.velocity, out.heading, d, out.curvature)
    np.testing.assert_allclose(sd[fine], s_dot[fine], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(dd[fine], d_dot[fine], rtol=1e-9, atol=1e-9)

    # xy -> (s, d) -> xy for arbitrary points whose foot is not clamped to a segment end
    pts = rng.uniform(-40.0, 40.0, (n, 2))
    proj = project_onto_lanes(lm, pts, lanes)
    k = np.maximum(proj.seg, 0)
    along = np.einsum("ij,ij->i", pts - lm.seg_start[k], u[k])
    inside = (lm.seg_first[k] | (along > 1e-9)) & (
        lm.seg_last[k] | (along < lm.seg_length[k] - 1e-9)
    )
    free = proj.valid & inside
    again = lane_frenet_to_cartesian(lm, lanes, proj.s, proj.d)
    np.testing.assert_allclose(again.xy[free], pts[free], atol=1e-9)
    assert np.array_equal(again.seg[free], proj.seg[free])
    np.testing.assert_array_equal(again.heading[free], proj.heading[free])
