"""The env and data code that projects through `glk_env.geometry.kernels` equals plain loops.

References are written from each caller's docstring: the ego-route projection of the replay
env (window, then the whole route; arc length clamped to the segment), its road check, the
lane follower's (s, d) and the track-to-polyline distances of `lanes_from_tracks`.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from reference_geometry import clamped_segment_distance

from glk_env.data.lanes_from_tracks import _distances_to_lines, _polyline_distance
from glk_env.envs.actions import LaneFollower
from glk_env.envs.road import RoadCheck
from glk_env.envs.route import project_on_route, route_pack
from glk_env.geometry import LaneMap


def reference_route_projection(poly, p, near, heading):
    """Nearest segment (first on a tie) of the window near-10 .. near+59, else of the route."""
    k = poly.shape[0] - 1
    for lo, hi in ((max(near - 10, 0), min(near + 60, k)), (0, k)):
        best = None
        for j in range(lo, hi):
            a, b = poly[j], poly[j + 1]
            length = float(np.hypot(*(b - a)))
            u = (b - a) / length if length > 0 else np.zeros(2)
            t = min(max(float(np.dot(p - a, u)), 0.0), length)
            d2 = float(np.sum((p - a - t * u) ** 2))
            if best is None or d2 < best[0]:
                best = (d2, j, t, length)
        if best[0] <= 100.0 or (lo, hi) == (0, k):
            break
    d2, j, t, length = best
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(poly, axis=0).T))])
    if length > 0:
        heading = float(np.arctan2(*(poly[j + 1] - poly[j])[::-1]))
    return cum[j] + t, heading, j


@given(st.integers(0, 10_000), st.integers(2, 120))
@settings(max_examples=40, deadline=None)
def test_replay_route_projection_equals_the_plain_loop(seed, k):
    rng = np.random.default_rng(seed)
    poly = np.cumsum(rng.normal([1.0, 0.0], 1.0, size=(k, 2)), axis=0)
    poly[rng.random(k) < 0.1] = poly[0]  # repeated points: zero-length segments, loops
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(poly, axis=0).T))])
    pack = route_pack(poly, cum)
    for _ in range(5):
        p = poly[rng.integers(0, k)] + rng.normal(0.0, 8.0, 2)
        near = int(rng.integers(0, max(k - 1, 1)))
        s, h, j = project_on_route(poly, pack, p, near, 0.3)
        ws, wh, wj = reference_route_projection(poly, p, near, 0.3)
        assert j == wj
        assert h == wh
        assert abs(s - ws) <= 1e-9 * max(1.0, abs(ws))


def test_road_check_equals_a_scan_of_every_segment():
    th = np.linspace(0.0, np.pi, 30)
    lm = LaneMap.from_polylines([np.c_[20 * np.cos(th), 20 * np.sin(th)], [[0, 0], [50, 0]],
                                 [[50, 0], [80, 10]]], successors=[[], [2], []],
                                widths=[3.0, 3.5, 4.0])
    check = RoadCheck(lm, radius=30.0)
    u = (lm.seg_end - lm.seg_start) / lm.seg_length[:, None]
    w = lm.widths[lm.seg_lane]
    open_end = lm.seg_last & np.array([not s for s in lm.successors])[lm.seg_lane]
    rng = np.random.default_rng(0)
    pts = np.cumsum(rng.normal(0.0, 3.0, size=(400, 2)), axis=0) * 0.5 + np.array([10.0, 5.0])
    for p in pts:  # a random walk: the local cache refreshes along the way
        dist = clamped_segment_distance(p[None], lm.seg_start, u, lm.seg_length)
        r = p - lm.seg_start
        along = np.sum(r * u, axis=1)
        lateral = np.abs(u[:, 0] * r[:, 1] - u[:, 1] * r[:, 0])
        want = 0 if np.any(dist <= w) else (
            1 if np.any(open_end & (along > lm.seg_length) & (lateral <= w)) else 2)
        assert check.status(p) == want


def test_lane_follower_projection_is_the_lanes_nearest_segment():
    th = np.linspace(0.0, 1.5 * np.pi, 40)
    lm = LaneMap.from_polylines([np.c_[30 * np.cos(th), 30 * np.sin(th)]])
    follower = LaneFollower(lm, np.array([30.0, 0.0]), np.pi / 2, 10.0, np.array([10.0]), 4.5)
    u = (lm.seg_end - lm.seg_start) / lm.seg_length[:, None]
    rng = np.random.default_rng(1)
    for p in rng.uniform(-40, 40, size=(200, 2)):
        s, d = follower._project(p, 0)
        dist = clamped_segment_distance(p[None], lm.seg_start, u, lm.seg_length)
        j = int(np.argmin(dist))
        r = p - lm.seg_start[j]
        t = float(np.dot(r, u[j]))
        if j > 0:
            t = max(t, 0.0)
        if j < lm.num_segments - 1:
            t = min(t, float(lm.seg_length[j]))
        assert s == np.float64(lm.seg_s0[j] + t) or abs(s - (lm.seg_s0[j] + t)) < 1e-9
        assert abs(d - (u[j, 0] * r[1] - u[j, 1] * r[0])) < 1e-9


@given(st.integers(0, 10_000))
@settings(max_examples=25, deadline=None)
def test_track_distances_are_the_polyline_distances(seed):
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, 30)
    bend = rng.uniform(-0.3, 0.3)
    lines = np.stack([np.c_[60 * t, 5 * k + 20 * bend * t**2] for k in range(3)])
    pts = rng.uniform([-5, -5], [65, 15], size=(40, 2))
    for k in range(3):
        seg = lines[k]
        u = np.diff(seg, axis=0)
        length = np.hypot(u[:, 0], u[:, 1])
        true = clamped_segment_distance(pts[:, None], seg[None, :-1], (u / length[:, None])[None],
                                        length[None]).min(axis=1)
        np.testing.assert_allclose(_polyline_distance(pts, seg), true, rtol=0, atol=1e-9)
        near = _distances_to_lines(pts, lines)[k]
        assert np.all(near >= true - 1e-9)  # never below the true distance
        on = true < 2.0  # close to the gently curved line: exact
        np.testing.assert_allclose(near[on], true[on], rtol=0, atol=1e-9)
