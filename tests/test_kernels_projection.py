"""The projection kernels (`glk_env.geometry.kernels`) against a brute-force oracle.

The oracle evaluates every candidate of the documented candidate list (hint - 1 .. hint +
window - 1 clamped to the range, or the whole range) with plain numpy, then applies the
documented tie rule and end extrapolation. Scenes: random polylines with segment joints,
exact ties (integer grids), closed loops, points far off the line, coordinates offset by 1e6 m.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from glk_env.geometry import kernels
from glk_env.geometry.routes import RouteBatch, frenet_to_cartesian, locate_on_routes

TOL = kernels.TIE_TOLERANCE_M2


def oracle_project(p, pk, lo, hi, hint, window, tie_tol):
    if window < 0:
        hint, window = lo, hi - lo + 1
    cand = np.clip(hint - 1 + np.arange(window + 1), lo, hi)
    r = p[None, :] - np.c_[pk.ax[cand], pk.ay[cand]]
    u = np.c_[pk.ux[cand], pk.uy[cand]]
    along = (r * u).sum(1)
    tc = np.clip(along, 0.0, pk.ln[cand])
    d2 = ((r - tc[:, None] * u) ** 2).sum(1)
    j = int(np.argmin(d2))
    if j + 1 < cand.size and d2[j + 1] <= d2[j] + tie_tol:
        j += 1
    f = int(cand[j])
    t = along[j]
    t = t if f == lo else max(t, 0.0)
    t = t if f == hi else min(t, pk.ln[f])
    d = u[j, 0] * r[j, 1] - u[j, 1] * r[j, 0]
    return pk.s0[f] + t, d, f, np.sqrt(d2[j])


def oracle_locate(s, pk, lo, hi):
    starts = pk.s0[lo + 1 : hi + 1]
    return lo + int(np.count_nonzero(starts <= s))


@st.composite
def polylines(draw):
    n = draw(st.integers(2, 9))
    grid = draw(st.booleans())  # integer vertices: exact distance ties at joints
    steps = draw(st.lists(st.tuples(st.integers(-4, 4), st.integers(-4, 4)), min_size=n - 1,
                          max_size=n - 1))
    scale = 1.0 if grid else draw(st.floats(0.05, 20.0))
    jitter = 0.0 if grid else draw(st.floats(0.0, 0.3))
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    pts = np.cumsum(np.r_[[[0, 0]], np.array(steps, float)], axis=0) * scale
    pts = pts + jitter * rng.normal(size=pts.shape)
    if draw(st.booleans()) and n > 3:
        pts[-1] = pts[0]  # a closed loop
    return pts + draw(st.sampled_from([0.0, 1e6]))


def batch_or_none(lines):
    try:
        return RouteBatch.from_polylines(lines)
    except ValueError:  # fewer than two distinct vertices
        return None


@settings(max_examples=150, deadline=None)
@given(lines=st.lists(polylines(), min_size=1, max_size=3), data=st.data())
def test_project_point_equals_the_oracle(lines, data):
    rb = batch_or_none(lines)
    if rb is None:
        return
    pk = rb.packed
    for row in range(rb.num_routes):
        lo, hi = int(pk.lo[row]), int(pk.hi[row])
        v = rb.vertices[row, data.draw(st.integers(0, rb.num_vertices[row] - 1))]
        off = data.draw(st.sampled_from([0.0, 0.5, 3.0, 500.0]))
        grid = data.draw(st.booleans())
        delta = np.round(data.draw(st.tuples(st.floats(-1, 1), st.floats(-1, 1)))) if grid \
            else np.array(data.draw(st.tuples(st.floats(-1, 1), st.floats(-1, 1))))
        p = v + off * delta
        hint = lo + data.draw(st.integers(0, hi - lo))
        lower = kernels.LOWER_INDEX_TIES
        for window, tie in ((-1, TOL), (1, TOL), (2, TOL), (3, TOL), (-1, lower), (2, lower)):
            got = kernels.project_point(p[0], p[1], pk.ax, pk.ay, pk.ux, pk.uy, pk.ln, pk.s0,
                                        lo, hi, hint, window, tie)
            want = oracle_project(p, pk, lo, hi, hint, window, tie)
            assert got[2] == want[2], (window, tie)
            np.testing.assert_allclose(got[:2] + got[3:], want[:2] + want[3:], rtol=0,
                                       atol=1e-9)


@settings(max_examples=150, deadline=None)
@given(line=polylines(), data=st.data())
def test_locate_and_place_equal_the_oracle(line, data):
    rb = batch_or_none([line])
    if rb is None:
        return
    pk = rb.packed
    lo, hi = int(pk.lo[0]), int(pk.hi[0])
    length = float(rb.length[0])
    on_vertex = data.draw(st.booleans())
    s = float(rb.s[0, data.draw(st.integers(0, rb.num_vertices[0] - 1))]) if on_vertex \
        else data.draw(st.floats(-5.0, length + 5.0))
    want = oracle_locate(s, pk, lo, hi)
    for hint, walk in ((lo, 0), (hi, 1), (data.draw(st.integers(lo, hi)), 16)):
        assert kernels.locate(s, pk.s0, pk.ln, lo, hi, hint, walk) == want
    assert locate_on_routes(rb, np.array([s]))[0] == want - lo
    x, y, ux, uy = kernels.place(s, want, pk.ax, pk.ay, pk.ux, pk.uy, pk.s0)
    xy, heading, seg = frenet_to_cartesian(rb, np.array([s]), np.array([0.0]))
    np.testing.assert_allclose(xy[0], [x, y], rtol=0, atol=1e-9)
    assert seg[0] == want - lo
    np.testing.assert_allclose([np.cos(heading[0]), np.sin(heading[0])], [ux, uy], atol=1e-12)


def test_tie_rules_on_a_vertex_wedge():
    # a left turn at (10, 0); (11, -1) lies in the corner's outer wedge
    rb = RouteBatch.from_polylines([[[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]])
    pk = rb.packed
    p = (11.0, -1.0)  # both segments clamp to the corner vertex: an exact tie
    later = kernels.project_point(*p, pk.ax, pk.ay, pk.ux, pk.uy, pk.ln, pk.s0, 0, 1, 1, 2, TOL)
    lower = kernels.project_point(*p, pk.ax, pk.ay, pk.ux, pk.uy, pk.ln, pk.s0, 0, 1, 1, 2,
                                  kernels.LOWER_INDEX_TIES)
    assert later[2] == 1 and lower[2] == 0
    assert later[3] == lower[3] == np.sqrt(2.0)
    # the last segment extrapolates: s past the end, d from its line
    s, d, f, _ = kernels.project_point(20.0, 15.0, pk.ax, pk.ay, pk.ux, pk.uy, pk.ln, pk.s0,
                                       0, 1, 1, -1, TOL)
    assert f == 1
    assert s == pytest.approx(25.0, abs=1e-12) and d == pytest.approx(-10.0, abs=1e-12)


def _refops_in_loops(llvm_ir: str) -> int:
    """NRT_incref / NRT_decref calls of the first function of `llvm_ir` that sit in a block
    on a cycle of its control-flow graph (a loop body, executed per iteration)."""
    body = llvm_ir.split("define ", 2)[1]
    succ: dict[str, list[str]] = {"entry": []}
    refs: dict[str, int] = {"entry": 0}
    block = "entry"
    for line in body.splitlines():
        label = re.match(r"^([\w.\-]+):", line)
        if label:
            block = label.group(1)
            succ[block], refs[block] = [], 0
        elif re.search(r"call void @NRT_(incref|decref)", line):
            refs[block] += 1
        elif line.strip().startswith(("br ", "switch ", "i64 ", "i32 ")):
            succ[block] += re.findall(r"label %([\w.\-]+)", line)

    def reaches(a: str, b: str) -> bool:
        seen, todo = set(), list(succ.get(a, []))
        while todo:
            x = todo.pop()
            if x == b:
                return True
            if x not in seen:
                seen.add(x)
                todo += succ.get(x, [])
        return False

    return sum(n for blk, n in refs.items() if n and reaches(blk, blk))


def test_the_primitives_leave_no_reference_counts_in_a_callers_loop() -> None:
    """`project_point` and `locate` are inlined into the step loops of every rollout; an array
    read after one of their loops (or an early return) makes numba keep an incref / decref
    pair per array per step in the caller, which cost several times the search itself."""
    numba = pytest.importorskip("numba")

    def steps(n, ax, ay, ux, uy, ln, s0, lo, hi):  # a rollout's pattern: project, locate
        total, f, x = 0.0, lo, 0.3
        for _ in range(n):
            s, d, f, _ = kernels.project_point(x, 0.1, ax, ay, ux, uy, ln, s0, lo, hi, f, 2,
                                               TOL)
            f = kernels.locate(s + 0.5, s0, ln, lo, hi, f, 16)
            x, total = x + 0.7, total + s + d
        return total

    fresh = numba.njit(steps)  # uncached: its IR can be inspected
    line = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.5], [3.0, 0.5]])
    pk = RouteBatch.from_polylines([line]).packed
    args = (50, pk.ax, pk.ay, pk.ux, pk.uy, pk.ln, pk.s0, 0, int(pk.hi[0]))
    assert np.isfinite(fresh(*args))
    assert _refops_in_loops(fresh.inspect_llvm(fresh.signatures[0])) == 0
