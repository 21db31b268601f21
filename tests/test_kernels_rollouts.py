"""Compiled rollouts (`glk_env.predictors.rollout_kernels`) == their numpy references.

Hypothesis builds scenes with segment joints, forks (routes sharing a prefix), closed loops,
standstill, driving against the lane, points far off any lane and coordinates offset by
1e6 m; every model family's kernel must equal its reference within 1e-9.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from glk_env.geometry import LaneMap, RouteBatch
from glk_env.predictors import make
from glk_env.predictors.blend import blend_rollout, glk_gain
from glk_env.predictors.curvature import turn_rollout
from glk_env.predictors.cv import cv_rollout
from glk_env.predictors.idm import IDMParams
from glk_env.predictors.interactive import idm_rollout
from glk_env.scene import AgentHistory, Scene

DT = 0.1
ATOL = 1e-9


def close(a, b) -> None:
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=ATOL)


@st.composite
def route_scene(draw):
    """`(routes, mu0 [R, 4], route_index [R], hint [R] or None)`."""
    rng = np.random.default_rng(draw(st.integers(0, 2**20)))
    offset = draw(st.sampled_from([0.0, 1e6]))
    kind = draw(st.sampled_from(["joints", "fork", "loop"]))
    n = draw(st.integers(3, 12))
    seg = rng.uniform(0.3, 15.0, n)
    turn = np.cumsum(rng.normal(0.0, 0.4, n))
    base = np.r_[[[0.0, 0.0]], np.cumsum(seg[:, None] * np.c_[np.cos(turn), np.sin(turn)], 0)]
    lines = [base]
    if kind == "fork":  # a second route sharing the first half
        k = n // 2 + 1
        branch = base[k - 1] + np.cumsum(rng.uniform(1, 10, (4, 1)) * [[0.6, -0.8]], 0)
        lines.append(np.r_[base[:k], branch])
    elif kind == "loop":
        th = np.linspace(0.0, 2 * np.pi, n + 2)
        lines.append(np.c_[20 * np.cos(th), 20 * np.sin(th)])  # closes on its first vertex
    routes = RouteBatch.from_polylines([line + offset for line in lines])
    r = draw(st.integers(1, 6))
    idx = rng.integers(0, routes.num_routes, r)
    pick = rng.integers(0, routes.vertices.shape[1], r)
    pos = routes.vertices[idx, pick] + rng.normal(0, 1.0, (r, 2))
    far = rng.random(r) < 0.2
    pos[far] += rng.uniform(50, 500, (int(far.sum()), 2))  # far off any lane
    speed = rng.uniform(0, 35, r)
    speed[rng.random(r) < 0.25] = 0.0  # standstill
    psi = routes.seg_heading[idx, np.minimum(pick, routes.seg_heading.shape[1] - 1)]
    psi = psi + rng.normal(0, 0.3, r) + np.where(rng.random(r) < 0.2, np.pi, 0.0)  # against
    mu0 = np.c_[pos, speed * np.cos(psi), speed * np.sin(psi)]
    hint = None if draw(st.booleans()) else rng.integers(0, routes.num_segments[idx])
    return routes, mu0, idx, hint


@settings(max_examples=60, deadline=None)
@given(scene=route_scene(), k=st.sampled_from(["glk", "ls", "per-row"]),
       steps=st.integers(1, 40))
def test_blend_kernel_equals_reference(scene, k, steps):
    routes, mu0, idx, hint = scene
    r = mu0.shape[0]
    if k == "glk":
        gain, noise = glk_gain(0.2, 1.8, r)
    elif k == "ls":  # lane snapping: K = I
        gain, noise = np.ones((r, 4)), np.full((r, 4), 0.2)
    else:  # per-row, per-component K (Remark 1, -mm rows)
        gain, noise = glk_gain(np.r_[0.2, 0.3, 0.1, 0.4], 1.0 + np.arange(r * 4).reshape(r, 4), r)
    got = blend_rollout(mu0, routes, DT, steps, gain, noise, hint, route_index=idx)
    want = blend_rollout(mu0, routes, DT, steps, gain, noise, hint, route_index=idx,
                         backend="numpy")
    close(got[0], want[0])
    close(got[1], want[1])


@settings(max_examples=40, deadline=None)
@given(scene=route_scene(), data=st.data())
def test_idm_kernel_equals_reference(scene, data):
    routes, mu0, idx, hint = scene
    routes = routes.take(idx)  # one route per row
    r = mu0.shape[0]
    rng = np.random.default_rng(data.draw(st.integers(0, 2**16)))
    gain, noise = (glk_gain(0.2, 1.8, r) if data.draw(st.booleans())
                   else (np.ones((r, 4)), np.full((r, 4), 0.2)))
    use = rng.random(r) < 0.8
    lead_row = np.where(rng.random(r) < 0.6, rng.integers(0, r, r), -1)  # rows and row-less
    gap0 = rng.uniform(-1.0, 60.0, r)  # overlapping boxes too
    params = IDMParams(v0=rng.uniform(1, 30, r), s0=rng.uniform(0, 4, r),
                       s1=rng.uniform(0, 2, r), T=rng.uniform(0.5, 2, r),
                       a_max=rng.uniform(0.5, 3, r), b=rng.uniform(0.5, 3, r))
    steps = data.draw(st.integers(1, 40))
    args = (mu0, routes, DT, steps, gain, noise, params, use, gap0, lead_row,
            rng.uniform(0, 20, r), hint)
    got = idm_rollout(*args)
    want = idm_rollout(*args, backend="numpy")
    close(got[0], want[0])
    close(got[1], want[1])


@settings(max_examples=30, deadline=None)
@given(scene=route_scene(), data=st.data())
def test_idm_kernel_on_shared_routes_equals_reference(scene, data):
    """`route_index` (rows on shared route templates, as a LanePlan's) == the numpy
    reference on one gathered route per row."""
    routes, mu0, idx, hint = scene
    r = mu0.shape[0]
    rng = np.random.default_rng(data.draw(st.integers(0, 2**16)))
    gain, noise = glk_gain(0.2, 1.8, r)
    use = rng.random(r) < 0.8
    lead_row = np.where(rng.random(r) < 0.6, rng.integers(0, r, r), -1)
    gap0 = rng.uniform(-1.0, 60.0, r)
    params = IDMParams(v0=rng.uniform(1, 30, r), s0=rng.uniform(0, 4, r),
                       s1=rng.uniform(0, 2, r), T=rng.uniform(0.5, 2, r),
                       a_max=rng.uniform(0.5, 3, r), b=rng.uniform(0.5, 3, r))
    steps = data.draw(st.integers(1, 40))
    rest = (DT, steps, gain, noise, params, use, gap0, lead_row, rng.uniform(0, 20, r), hint)
    got = idm_rollout(mu0, routes, *rest, route_index=idx)
    want = idm_rollout(mu0, routes.take(idx), *rest, backend="numpy")
    close(got[0], want[0])
    close(got[1], want[1])
    again = idm_rollout(mu0, routes, *rest, route_index=idx, backend="numpy")
    close(again[0], want[0])


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**16), offset=st.sampled_from([0.0, 1e6]),
       steps=st.integers(1, 60))
def test_cv_and_turn_kernels_equal_references(seed, offset, steps):
    rng = np.random.default_rng(seed)
    r = int(rng.integers(1, 8))
    state = np.c_[rng.normal(offset, 10, (r, 2)), rng.normal(0, 10, (r, 2))]
    state[rng.random(r) < 0.3, 2:] = 0.0  # standstill
    q = rng.uniform(0.05, 1.0, (r, 4))
    dtheta = np.where(rng.random(r) < 0.3, 0.0, rng.normal(0, 0.1, r))
    rows = rng.permutation(2 * r)[:r]
    for run in ("cv", "turn"):
        out = [(np.zeros((2 * r, steps, 4)), np.zeros((2 * r, steps, 4, 4))) for _ in range(2)]
        for (mean, cov), backend in zip(out, ("numba", "numpy"), strict=True):
            if run == "cv":
                cv_rollout(state, DT, steps, q, mean, cov, rows, backend)
            else:
                turn_rollout(state, dtheta, DT, steps, 0.9, q, mean, cov, rows, backend)
        close(out[0][0], out[1][0])
        close(out[0][1], out[1][1])


def fork_and_loop_map() -> LaneMap:
    th = np.linspace(0, 2 * np.pi, 40)
    return LaneMap.from_polylines(
        [[[0, 0], [30, 0]], [[30, 0], [60, 0]], [[30, 0], [50, 15]],
         [[0, 3.5], [60, 3.5]], np.c_[100 + 20 * np.cos(th), 20 * np.sin(th)]],
        successors=[[1, 2], [], [], [], [4]],
    )


def queue(seed: int) -> Scene:
    rng = np.random.default_rng(seed)
    n = 14
    x = np.r_[np.sort(rng.uniform(0, 55, 8)), rng.uniform(85, 115, 3), rng.uniform(0, 60, 3)]
    y = np.r_[rng.normal(0, 0.3, 8), rng.uniform(-20, 20, 3), np.full(3, 3.5)]
    speed = rng.uniform(0, 15, n)
    speed[rng.random(n) < 0.2] = 0.0
    psi = rng.normal(0, 0.1, n)
    psi[9] += np.pi  # against the lane
    pos = np.c_[x, y]
    vel = speed[:, None] * np.c_[np.cos(psi), np.sin(psi)]
    hist = AgentHistory(  # a yaw rate for cv-turn
        position=np.stack([pos - 0.1 * vel, pos], 1), velocity=np.stack([vel, vel], 1),
        heading=np.stack([psi - rng.normal(0, 0.05, n), psi], 1),
        valid=np.ones((n, 2), bool), dt=0.1,
    )
    return Scene.create(pos, vel, heading=psi, time=0.1 * seed, lanes=fork_and_loop_map(),
                        history=hist)


@pytest.mark.parametrize("name", ["cv", "cv-turn", "ls-cv", "glk-cv", "ls-cv-mm", "glk-cv-mm",
                                  "ls-idm", "glk-idm", "ls-idm-mm", "glk-idm-mm"])
def test_every_model_numba_equals_numpy(name):
    extra = {"min_observations": 0} if "idm" in name else {}
    fast, ref = make(name, **extra), make(name, backend="numpy", **extra)
    for seed in range(3):
        scene = queue(seed)
        for model in (fast, ref):
            model.observe(scene)
        a, b = fast.predict(scene, 4.0, DT), ref.predict(scene, 4.0, DT)
        close(a.mean, b.mean)
        close(a.cov, b.cov)
        np.testing.assert_array_equal(a.valid, b.valid)
        np.testing.assert_array_equal(a.lane, b.lane)
    if "idm" in name:  # the leaders made a difference: the IDM path ran
        plain = make(name.replace("idm", "cv")).predict(scene, 4.0, DT)
        assert np.abs(a.mean - plain.mean).max() > 1.0


def test_backend_is_validated():
    for name in ("cv", "cv-turn", "glk-cv", "ls-cv-mm", "glk-idm"):
        with pytest.raises(ValueError, match="backend"):
            make(name, backend="torch")


@st.composite
def mixed_scene(draw):
    """A Scene on `fork_and_loop_map` (optionally offset by 1e6 m): agents on the lanes, some
    far off any lane and some against their lane (both on the CV fallback), some stopped; at
    least one agent of each kind (on a lane / on the fallback)."""
    rng = np.random.default_rng(draw(st.integers(0, 2**20)))
    offset = draw(st.sampled_from([0.0, 1e6]))
    n = draw(st.integers(2, 10))
    lanes = LaneMap.from_polylines(
        [line + offset for line in fork_and_loop_map().centerlines()],
        successors=[[1, 2], [], [], [], [4]])
    x = rng.uniform(0, 60, n)
    y = rng.choice([0.0, 3.5], n) + rng.normal(0, 0.4, n)
    psi = rng.normal(0, 0.15, n)
    kind = rng.integers(0, 3, n)  # 0 on a lane, 1 far off, 2 against the lane
    kind[0], kind[1] = 0, draw(st.sampled_from([1, 2]))
    pos = np.c_[x, y]
    pos[kind == 1] += rng.uniform(200, 500, (int((kind == 1).sum()), 2))
    psi[kind == 2] += np.pi
    speed = np.where(rng.random(n) < 0.2, 0.0, rng.uniform(0, 20, n))
    vel = speed[:, None] * np.c_[np.cos(psi), np.sin(psi)]
    return Scene.create(pos + offset, vel, heading=psi, lanes=lanes)


FALLBACK_MODELS = ["glk-cv", "glk-cv-mm", "glk-idm", "glk-idm-mm"]


@settings(max_examples=30, deadline=None)
@given(scene=mixed_scene(), name=st.sampled_from(FALLBACK_MODELS),
       fallback=st.sampled_from([0.03, 7.0, [0.01, 0.01, 2.0, 2.0]]))
def test_fallback_variance_numba_equals_numpy(scene, name, fallback):
    """`sigma_fallback2`: both backends agree; the fallback rows are CV with that variance, the
    lane rows do not see it, and a sigma_cv2 given without it is shared with the fallback (the
    meaning before the option)."""
    extra = {"min_observations": 0} if "idm" in name else {}
    fast = make(name, sigma_fallback2=fallback, **extra)
    ref = make(name, sigma_fallback2=fallback, backend="numpy", **extra)
    shared = make(name, **extra)
    cv2 = shared.sigma_cv2
    old = make(name, sigma_cv2=cv2, **extra)  # as before the option: the fallback takes cv2
    same = make(name, sigma_cv2=cv2, sigma_fallback2=cv2, **extra)
    a, b = fast.predict(scene, 3.0, DT), ref.predict(scene, 3.0, DT)
    close(a.mean, b.mean)
    close(a.cov, b.cov)
    np.testing.assert_array_equal(a.lane, b.lane)
    off = a.lane[:, 0] < 0
    assert off.any() and (~off).any()  # the scene has both kinds of agent
    cv = make("cv", sigma_cv2=fallback).predict(scene, 3.0, DT)
    close(a.mean[off, 0], cv.mean[off, 0])
    close(a.cov[off, 0], cv.cov[off, 0])
    base = shared.predict(scene, 3.0, DT)
    np.testing.assert_array_equal(a.mean, base.mean)
    np.testing.assert_array_equal(a.cov[~off], base.cov[~off])
    assert not np.allclose(a.cov[off, 0], base.cov[off, 0])  # the option changed the fallback
    np.testing.assert_array_equal(same.predict(scene, 3.0, DT).cov,
                                  old.predict(scene, 3.0, DT).cov)


def test_fallback_variance_is_validated_by_name():
    for bad in (0.0, -1.0, float("nan"), [1.0, 2.0], "x", True):
        with pytest.raises(ValueError, match="sigma_fallback2"):
            make("glk-cv", sigma_fallback2=bad)
    for name in ("ls-cv", "ls-cv-mm", "ls-idm"):  # K = I: sigma_cv2 already is the fallback's
        with pytest.raises(TypeError, match="sigma_fallback2"):
            make(name, sigma_fallback2=0.1)
