"""The fast paths of one observe + predict step equal their readable references.

`scene_state` (compiled) == `scene_state_reference`; `arc_length_on_routes` ==
`project_on_routes(...).s`; the filter's compiled id lookup and best estimate == the numpy
expressions they replace; a glk model's per-row gains == `glk_gain`.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from glk_env.geometry import LaneMap
from glk_env.geometry.route_store import build_route_templates
from glk_env.geometry.routes import arc_length_on_routes, project_on_routes
from glk_env.predictors import make
from glk_env.predictors.blend import glk_gain
from glk_env.predictors.cv import scene_state, scene_state_reference
from glk_env.predictors.lane_plan import LanePlan
from glk_env.predictors.particle_filter import IDMParticleFilter
from glk_env.scene import Scene

SPECIAL = [np.nan, np.inf, -np.inf, -0.0, 1e308, -1e308]


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(0, 20))
def test_scene_state_equals_reference(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    position = rng.normal(0.0, 1e3, (n, 2)) + rng.choice([0.0, 1e6], (n, 1))
    velocity = rng.normal(0.0, 10.0, (n, 2))
    for arr in (position, velocity):  # non-finite values, also in valid agents
        mask = rng.random(arr.shape) < 0.2
        arr[mask] = rng.choice(SPECIAL, int(mask.sum()))
    # built directly: `Scene.create` would refuse the non-finite valid agents
    scene = Scene(ids=np.arange(n), position=position, velocity=velocity,
                  heading=np.zeros(n), size=np.full((n, 2), np.nan),
                  valid=rng.random(n) < 0.7)
    got, want = scene_state(scene), scene_state_reference(scene)
    assert got.dtype == want.dtype and got.shape == want.shape == (n, 4)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(np.signbit(got), np.signbit(want))  # -0.0 kept


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 30), hinted=st.booleans())
def test_arc_length_equals_the_projection(seed: int, n: int, hinted: bool) -> None:
    rng = np.random.default_rng(seed)
    phi = np.linspace(0.0, np.pi, 12)
    lm = LaneMap.from_polylines(
        [np.c_[50 * np.cos(phi), 50 * np.sin(phi)], [[-50.0, 0.0], [-50.0, -80.0]],
         [[0.0, -5.0], [90.0, -5.0]]],
        successors=[[1], [], []],
    )
    templates, _, _, route = build_route_templates(
        lm, rng.integers(0, 3, n), rng.uniform(0, 300, n), 1)
    points = rng.uniform(-120, 120, (n, 2))
    hint = rng.integers(0, 3, n) if hinted else None
    want = project_on_routes(templates, points, hint, 2, route).s
    np.testing.assert_array_equal(arc_length_on_routes(templates, points, hint, 2, route), want)


def test_filter_lookup_and_best_estimate_equal_numpy() -> None:
    rng = np.random.default_rng(4)
    pf = IDMParticleFilter(40, seed=2)
    ids = rng.permutation(1000)[:30]
    for k in range(12):  # updates with leaders, so the best particles move off the prior
        pf.update(ids, 0.1 * k, rng.uniform(5, 15, 30), rng.uniform(5, 40, 30),
                  rng.uniform(5, 15, 30), rng.random(30) < 0.8)
    query = np.r_[ids[::-2], [5000, -3], ids[:3]]
    n = pf.num_vehicles
    sorted_ids = pf._ids[:n][pf._order]
    pos = np.minimum(np.searchsorted(sorted_ids, query), n - 1)
    want_rows = np.where(sorted_ids[pos] == query, pf._order[pos], -1)
    np.testing.assert_array_equal(pf._rows(query), want_rows)
    theta, count = pf.estimate(query)
    known = want_rows >= 0
    want = np.broadcast_to(pf.prior.mean, (query.size, 6)).copy()
    want[known] = pf._best[want_rows[known]]
    np.testing.assert_array_equal(theta, want)
    np.testing.assert_array_equal(count[known], pf._count[want_rows[known]])
    assert np.all(count[~known] == 0) and np.any(count > 0)
    assert not np.allclose(theta[known], pf.prior.mean)


def test_glk_row_gains_equal_glk_gain() -> None:
    rows = 7
    z = np.zeros(rows, np.int64)
    plan = LanePlan(z, z, np.ones(rows), z, z, np.zeros(rows), np.zeros(rows), z, None, 1)
    for kw in ({}, {"sigma_cv2": [0.3, 0.1, 0.7, 0.2], "sigma_ls2": [1.0, 2.5, 0.4, 3.0]}):
        model = make("glk-cv", **kw)
        gain, noise = model._row_gains(plan)  # type: ignore[attr-defined]
        want_gain, want_noise = glk_gain(model.sigma_cv2, model.sigma_ls2, rows)  # type: ignore[attr-defined]
        np.testing.assert_array_equal(gain, want_gain)
        np.testing.assert_array_equal(noise, want_noise)


def test_rows_no_rollout_writes_are_zero() -> None:
    """Only the rows a rollout writes are left unset before it: padded modes and invalid
    agents stay exact zeros, whatever memory the buffers reuse."""
    lm = LaneMap.from_polylines(
        [[[0.0, 0.0], [50.0, 0.0]], [[50.0, 0.0], [120.0, 0.0]], [[50.0, 0.0], [110.0, 40.0]],
         [[0.0, 4.0], [120.0, 4.0]]],
        successors=[[1, 2], [], [], []],
    )
    n = 6
    position = np.array([[10.0, 0.2], [30.0, 0.0], [20.0, 4.1], [np.nan, 0.0], [60.0, 30.0],
                         [5.0, 2.0]])
    velocity = np.array([[10.0, 0.0], [8.0, 0.0], [12.0, 0.0], [0.0, 0.0], [0.0, 9.0],
                         [9.0, 0.5]])
    valid = np.array([True, True, True, False, True, True])
    scene = Scene(ids=np.arange(n), position=position, velocity=velocity,
                  heading=np.arctan2(velocity[:, 1], velocity[:, 0]),
                  size=np.tile([4.5, 1.8], (n, 1)), valid=valid, time=0.0, lanes=lm)
    for name in ("glk-cv-mm", "glk-cv", "glk-idm-mm", "ls-idm"):
        model = make(name)
        model.observe(scene)
        junk = np.full((n, 8, 60, 4, 4), np.nan)  # freed: the next buffers may reuse it
        del junk
        pred = model.predict(scene, 6.0, 0.1)
        pad = ~pred.valid
        assert np.all(pred.mean[pad] == 0.0) and np.all(pred.cov[pad] == 0.0), name
        assert np.all(np.isfinite(pred.mean)) and np.all(np.isfinite(pred.cov)), name
        assert not pred.valid[3].any() and pred.valid[[0, 1, 2, 4, 5], 0].all(), name
        if name.endswith("-mm"):
            assert pad[valid].any(), name  # some agent has fewer modes than M


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(0, 25))
def test_filter_bookkeeping_kernels_equal_numpy(seed: int, n: int) -> None:
    """`update`'s compiled bookkeeping == the numpy expressions it replaced."""
    from glk_env.predictors import pf_kernels

    rng = np.random.default_rng(seed)
    ids = rng.permutation(3 * n + 1)[:n].astype(np.int64)
    speed, gap, lead = rng.uniform(0, 20, n), rng.uniform(-2, 60, n), rng.uniform(0, 20, n)
    gap[rng.random(n) < 0.2] = np.inf
    lead[rng.random(n) < 0.1] = np.nan
    has = rng.random(n) < 0.7
    got = pf_kernels.sorted_observations(ids, speed, gap, lead, has)
    order = np.argsort(ids, kind="stable")
    ok = has[order] & np.isfinite(gap[order]) & np.isfinite(lead[order])
    want = (ids[order], speed[order], np.where(ok, gap[order], 1e3),
            np.where(ok, lead[order], 0.0), ok)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g, w)

    v = n + 3  # tracked rows
    rows = rng.permutation(v)[:n]
    fresh = rng.random(n) < 0.2
    a_time = rng.uniform(0, 2, v)
    a_lead = rng.random(v) < 0.6
    time, min_dt, forget = 2.0, 0.1 * (1 - 1e-9), 1.5
    dt, due, informative = pf_kernels.due_updates(rows, fresh, time, a_time, a_lead, min_dt,
                                                  forget)
    want_dt = time - a_time[rows]
    want_due = ~fresh & (want_dt > 0) & (want_dt >= min_dt)
    np.testing.assert_array_equal(dt, want_dt)
    np.testing.assert_array_equal(due, want_due)
    np.testing.assert_array_equal(informative, want_due & a_lead[rows] & (want_dt <= forget))

    state = [rng.uniform(0, 5, v), rng.uniform(0, 5, v), rng.uniform(0, 5, v),
             rng.uniform(0, 5, v), rng.random(v) < 0.5, rng.uniform(0, 2.5, v)]
    want_state = [a.copy() for a in state]
    obs = (speed, np.where(has, gap, 1e3), np.where(has, lead, 0.0), has)
    stale = pf_kernels.reanchor(rows, due, time, *obs, *state, v, forget)
    r = rows[due]
    want_state[0][r] = time
    for k in range(4):
        want_state[k + 1][r] = obs[k][due]
    want_state[5][rows] = np.maximum(want_state[5][rows], time)
    for g, w in zip(state, want_state, strict=True):
        np.testing.assert_array_equal(g, w)
    assert stale == bool(np.any(time - want_state[5] > forget))
