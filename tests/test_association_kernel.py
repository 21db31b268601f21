"""The compiled association (`glk_env.geometry.association`) equals a plain per-agent loop.

The reference below is written from the module docstring: for each agent and lane, the
lane's nearest segment by clamped distance (distances within TIE_DISTANCE_M tie: nearest
piece midpoint, then lower segment index), the gates, the score, and the C best lanes by
(score, lane index).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from glk_env.geometry import LaneMap, MapIndex, associate
from glk_env.geometry.association import (
    DEFAULT_MAX_LATERAL_FRACTION,
    PARALLEL_MIN_AGENTS,
    TIE_DISTANCE_M,
)


def reference_associate(lm: LaneMap, pos, heading, max_lateral, max_heading, c):
    n = pos.shape[0]
    out = {k: np.zeros((n, c)) for k in ("s", "d", "dh", "dist")}
    out["score"] = np.full((n, c), np.inf)
    lane_out = np.full((n, c), -1)
    has_succ = [len(x) > 0 for x in lm.successors]
    has_pred = [any(j in x for x in lm.successors) for j in range(lm.num_lanes)]
    gate = MapIndex.build(lm).gate(max_lateral)
    for i in range(n):
        px, py = pos[i]
        kept = []
        for lane in range(lm.num_lanes):
            lim = max_lateral if max_lateral is not None else (
                DEFAULT_MAX_LATERAL_FRACTION * lm.widths[lane])
            cands = []
            for g in np.flatnonzero(lm.seg_lane == lane):
                a, b = lm.seg_start[g], lm.seg_end[g]
                length = lm.seg_length[g]
                u = (b - a) / length
                rx, ry = px - a[0], py - a[1]
                along = rx * u[0] + ry * u[1]
                t = min(max(along, 0.0), length)
                ex, ey = rx - t * u[0], ry - t * u[1]
                d2 = ex * ex + ey * ey
                if not d2 <= lim * lim * (1 + 1e-9):
                    continue
                # the gate's own piece midpoints: a tie is decided on the very same numbers
                mids = gate.piece_mid[:, gate.piece_seg == g].T
                mid2 = min((px - m[0]) ** 2 + (py - m[1]) ** 2 for m in mids)
                cands.append(((math.sqrt(d2), mid2, g), g, rx, ry, along, u))
            if not cands:
                continue
            # the nearest; distances within TIE_DISTANCE_M of it tie (midpoint, then index)
            near = min(c_[0][0] for c_ in cands)
            (dist, _, g), _, rx, ry, along, u = min(
                (c_ for c_ in cands if c_[0][0] <= near + TIE_DISTANCE_M), key=lambda c_: c_[0][1:])
            lo = -np.inf if lm.seg_first[g] else 0.0
            hi = np.inf if lm.seg_last[g] else lm.seg_length[g]
            s = min(max(along, lo), hi) + lm.seg_s0[g]
            d = u[0] * ry - u[1] * rx
            dh = ((heading[i] - lm.seg_heading[g]) + np.pi) % (2 * np.pi) - np.pi
            s_min = -1e-6 if has_pred[lane] else -np.inf
            s_max = lm.lengths[lane] + 1e-6 if has_succ[lane] else np.inf
            if abs(dh) <= max_heading and dist <= lim and s_min <= s <= s_max:
                score = (d / 1.0) ** 2 + (dh / 0.25) ** 2
                kept.append((score, lane, s, d, dh, dist))
        for r, (score, lane, s, d, dh, dist) in enumerate(sorted(kept)[:c]):
            lane_out[i, r] = lane
            out["s"][i, r], out["d"][i, r], out["dh"][i, r] = s, d, dh
            out["dist"][i, r], out["score"][i, r] = dist, score
    return lane_out, out


def random_map(kind: str, rng: np.random.Generator) -> LaneMap:
    if kind == "grid":  # integer grid: many exact distance ties between lanes and segments
        lines = [np.c_[np.arange(11.0), np.full(11, float(k))] for k in range(4)]
        lines += [np.c_[np.full(11, float(k)), np.arange(11.0)] for k in range(0, 11, 5)]
        return LaneMap.from_polylines(lines)
    if kind == "fork":  # linked lanes: the link gates apply; a closed ring continues itself
        th = np.linspace(0, 2 * np.pi, 37)
        return LaneMap.from_polylines(
            [[[0, 0], [20, 0]], [[20, 0], [40, 0]], [[20, 0], [35, 10]],
             np.c_[10 * np.cos(th), 30 + 10 * np.sin(th)]],
            successors=[[1, 2], [], [], [3]], widths=[3.5, 3.0, 4.0, 3.5])
    t = np.linspace(0, np.pi, int(rng.integers(3, 40)))
    lines = [np.c_[r * np.cos(t), r * np.sin(t)] for r in (20.0, 23.5, 27.0)]
    lines.append([[-30.0, -5.0], [30.0, -5.0]])  # one long segment: cut into pieces
    return LaneMap.from_polylines(lines)


@given(st.integers(0, 10_000), st.sampled_from(["curved", "grid", "fork"]),
       st.integers(0, 30), st.sampled_from([None, 0.5, 2.0]), st.sampled_from([0.0, 1e6]))
@settings(max_examples=40, deadline=None)
def test_compiled_association_equals_the_reference_loop(seed, kind, n, max_lateral, offset):
    rng = np.random.default_rng(seed)
    lm0 = random_map(kind, rng)
    lo, hi = lm0.vertices.min(axis=0) - 5, lm0.vertices.max(axis=0) + 5
    pos = rng.uniform(lo, hi, size=(n, 2))
    if kind == "grid":
        pos = np.round(pos * 2) / 2  # on the grid's lines and vertices
    pos[: n // 4] = lm0.vertices[rng.integers(0, lm0.vertices.shape[0], n // 4)]
    heading = rng.uniform(-np.pi, np.pi, n)
    if offset:  # the same scene 1e6 m away
        lm = LaneMap.from_polylines([lm0.centerline(k) + offset for k in range(lm0.num_lanes)],
                                    successors=lm0.successors, widths=lm0.widths)
        pos = pos + offset
    else:
        lm = lm0
    got = associate(lm, pos, heading, max_lateral=max_lateral, max_heading=np.pi / 3,
                    max_candidates=3, index=MapIndex.build(lm))
    lane, want = reference_associate(lm, pos, heading, max_lateral, np.pi / 3, 3)
    np.testing.assert_array_equal(got.lane, lane)
    np.testing.assert_array_equal(got.valid, lane >= 0)
    for name, field in (("s", "s"), ("d", "d"), ("dh", "heading_diff"), ("dist", "distance")):
        np.testing.assert_array_equal(getattr(got, field), want[name], err_msg=field)
    # the score's sum of squares may be one fused multiply-add in the kernel (1 ulp apart)
    np.testing.assert_allclose(got.score, want["score"], rtol=1e-15, atol=0)


def test_far_off_agents_have_no_lane_and_stay_finite():
    lm = random_map("fork", np.random.default_rng(0))
    pos = np.array([[1e300, 0.0], [-1e12, 5.0], [0.0, -1e9]])
    a = associate(lm, pos, np.zeros(3), index=MapIndex.build(lm))
    assert not a.valid.any()
    assert np.isfinite(a.s).all() and np.isinf(a.score).all()


@given(st.integers(0, 10_000), st.sampled_from(["curved", "grid", "fork"]))
@settings(max_examples=8, deadline=None)
def test_parallel_association_equals_serial(seed, kind):
    """Above `PARALLEL_MIN_AGENTS` the agents are split over threads: the same result, bit
    for bit, as one serial pass (agents are independent)."""
    rng = np.random.default_rng(seed)
    lm = random_map(kind, rng)
    lo, hi = lm.vertices.min(axis=0) - 5, lm.vertices.max(axis=0) + 5
    n = PARALLEL_MIN_AGENTS + int(rng.integers(0, 700))
    pos = rng.uniform(lo, hi, size=(n, 2))
    heading = rng.uniform(-np.pi, np.pi, n)
    index = MapIndex.build(lm)
    whole = associate(lm, pos, heading, max_candidates=3, index=index)
    head = associate(lm, pos[:100], heading[:100], max_candidates=3, index=index)  # serial
    tail = associate(lm, pos[-100:], heading[-100:], max_candidates=3, index=index)
    for field in ("lane", "seg", "s", "d", "heading_diff", "distance", "score", "valid"):
        got = getattr(whole, field)
        np.testing.assert_array_equal(got[:100], getattr(head, field), err_msg=field)
        np.testing.assert_array_equal(got[-100:], getattr(tail, field), err_msg=field)


@given(rot=st.floats(-np.pi, np.pi), dx=st.floats(-500, 500), dy=st.floats(-500, 500),
       along=st.floats(0.0, 1.0), radius=st.floats(0.05, 1.5))
@settings(max_examples=60, deadline=None)
def test_a_vertex_outer_wedge_picks_its_segment_whatever_the_frame(rot, dx, dy, along, radius):
    """In the outer wedge of a vertex both neighbouring segments clamp to the vertex, so their
    distances differ by rounding only; the tie rule picks the same segment (and lane heading)
    in any rotated and shifted frame."""
    turn = 0.6  # rad, a left turn at the vertex (10, 0): the outer wedge lies to the right
    # unequal segments: their nearest piece midpoints are not mirror images in the wedge
    line = np.array([[0.0, 0.0], [10.0, 0.0], [10.0 + 7 * np.cos(turn), 7 * np.sin(turn)]])
    phi = -np.pi / 2 + along * turn  # between the two segments' right normals
    p = line[1] + radius * np.array([np.cos(phi), np.sin(phi)])
    c, s = np.cos(rot), np.sin(rot)
    m = np.array([[c, -s], [s, c]])
    out = []
    for r, shift, h in ((np.eye(2), np.zeros(2), 0.3), (m, np.array([dx, dy]), 0.3 + rot)):
        lm = LaneMap.from_polylines([line @ r.T + shift])
        a = associate(lm, (p @ r.T + shift)[None], np.array([h]), max_lateral=2.0,
                      index=MapIndex.build(lm))
        assert a.valid[0, 0]
        assert float(a.distance[0, 0]) == pytest.approx(radius, abs=1e-9)
        out.append((int(a.seg[0, 0]), float(a.heading_diff[0, 0])))
    assert out[0][0] == out[1][0]
    assert out[0][1] == pytest.approx(out[1][1], abs=1e-9)
