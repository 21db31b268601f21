"""Oriented-box overlap (SAT) against closed forms and an exact polygon reference."""

from __future__ import annotations

import numpy as np
import pytest

from glk_env.envs.collision import box_corners, boxes_overlap, fill_sizes


def test_box_corners_closed_form() -> None:
    c = box_corners(np.array([1.0, 1.0]), np.array(0.0), np.array([4.0, 2.0]))
    np.testing.assert_allclose(c, [[3, 0], [3, 2], [-1, 2], [-1, 0]], atol=1e-12)
    c90 = box_corners(np.array([0.0, 0.0]), np.array(np.pi / 2), np.array([4.0, 2.0]))
    np.testing.assert_allclose(c90, [[1, 2], [-1, 2], [-1, -2], [1, -2]], atol=1e-12)


def test_fill_sizes_replaces_unknown() -> None:
    out = fill_sizes(np.array([[np.nan, 1.5], [4.0, 0.0], [3.0, 1.0]]))
    np.testing.assert_array_equal(out, [[5.0, 1.5], [4.0, 2.0], [3.0, 1.0]])


@pytest.mark.parametrize(
    ("dx", "dy", "hb", "expected"),
    [
        (0.0, 0.0, 0.0, True),  # identical
        (4.9, 0.0, 0.0, True),  # bumper overlap 0.1 m
        (5.1, 0.0, 0.0, False),  # 0.1 m gap behind
        (5.0, 0.0, 0.0, False),  # touching only
        (0.0, 1.9, 0.0, True),  # side by side, 0.1 m overlap
        (0.0, 2.1, 0.0, False),  # side by side, near miss
        # B turned 90 deg: its half extent along x is its half width, reach 2.5 + 1.0
        (3.4, 0.0, np.pi / 2, True),
        (3.6, 0.0, np.pi / 2, False),
    ],
    ids=["same", "rear-overlap", "rear-gap", "touch", "side-overlap", "side-miss",
         "t-bone-hit", "t-bone-miss"],
)
def test_axis_cases(dx: float, dy: float, hb: float, expected: bool) -> None:
    got = boxes_overlap([0.0, 0.0], 0.0, [5.0, 2.0], [dx, dy], hb, [5.0, 2.0])
    assert bool(got) is expected


def test_rotated_near_miss_and_hit() -> None:
    # A: 2x2 square at the origin; B: 2x2 square turned 45 deg, its corner points at A.
    # B's corner reaches sqrt(2) from its centre, so they separate at dx = 1 + sqrt(2).
    edge = 1.0 + np.sqrt(2.0)
    a = ([0.0, 0.0], 0.0, [2.0, 2.0])
    assert boxes_overlap(*a, [edge - 0.01, 0.0], np.pi / 4, [2.0, 2.0])
    assert not boxes_overlap(*a, [edge + 0.01, 0.0], np.pi / 4, [2.0, 2.0])
    # Diagonal approach: only B's own axes separate them (A's axes all overlap).
    d = (1.0 + np.sqrt(2.0)) / np.sqrt(2.0)
    hb = np.pi / 4
    assert not boxes_overlap(*a, [d + 0.05, d + 0.05], hb, [2.0, 2.0])
    assert boxes_overlap(*a, [d - 0.3, d - 0.3], hb, [2.0, 2.0])


def _segments_cross(p1, p2, q1, q2) -> bool:
    def orient(a, b, c):
        return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])

    d1, d2 = orient(q1, q2, p1), orient(q1, q2, p2)
    d3, d4 = orient(p1, p2, q1), orient(p1, p2, q2)
    return (d1 * d2 < 0) and (d3 * d4 < 0)


def _inside(poly, p) -> bool:
    sign = []
    for i in range(4):
        a, b = poly[i], poly[(i + 1) % 4]
        sign.append((b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]))
    return all(s > 0 for s in sign) or all(s < 0 for s in sign)


def _reference(ca, ha, sa, cb, hb, sb) -> bool:
    pa = box_corners(np.array(ca), np.array(ha), np.array(sa))
    pb = box_corners(np.array(cb), np.array(hb), np.array(sb))
    if any(_inside(pa, p) for p in pb) or any(_inside(pb, p) for p in pa):
        return True
    return any(
        _segments_cross(pa[i], pa[(i + 1) % 4], pb[j], pb[(j + 1) % 4])
        for i in range(4) for j in range(4)
    )


def test_random_pairs_match_exact_polygon_test() -> None:
    rng = np.random.default_rng(1)
    n = 400
    ca = rng.uniform(-1, 1, (n, 2))
    cb = rng.uniform(-6, 6, (n, 2))
    ha, hb = rng.uniform(-np.pi, np.pi, n), rng.uniform(-np.pi, np.pi, n)
    sa = np.stack([rng.uniform(2, 6, n), rng.uniform(1, 2.5, n)], axis=1)
    sb = np.stack([rng.uniform(2, 6, n), rng.uniform(1, 2.5, n)], axis=1)
    got = boxes_overlap(ca, ha, sa, cb, hb, sb)  # batched [n]
    want = np.array([_reference(ca[i], ha[i], sa[i], cb[i], hb[i], sb[i]) for i in range(n)])
    assert got.shape == (n,)
    assert 0.2 < want.mean() < 0.8  # both outcomes well represented
    np.testing.assert_array_equal(got, want)


def test_broadcast_one_against_many() -> None:
    cb = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 1.0]])
    got = boxes_overlap([0.0, 0.0], 0.0, [5.0, 2.0], cb, np.zeros(3), np.full((3, 2), [5.0, 2.0]))
    np.testing.assert_array_equal(got, [True, False, True])
    pair = boxes_overlap(cb[:, None], np.zeros((3, 1)), np.full((3, 1, 2), [5.0, 2.0]),
                         cb[None], np.zeros((1, 3)), np.full((1, 3, 2), [5.0, 2.0]))
    assert pair.shape == (3, 3)
    np.testing.assert_array_equal(pair, pair.T)
