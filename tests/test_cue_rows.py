"""The compiled route cues of a plan (`glk_env.predictors.cue_rows`) against their numpy
reference: the yaw-rate fit on random histories, and every cue on the rows real plans make
(forks, scenes far from the origin, missing history steps, standstill)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import glk_env.predictors.lane_plan as lane_plan
from glk_env.geometry.lane_map import LaneMap
from glk_env.geometry.map_index import MapIndex
from glk_env.predictors import make
from glk_env.predictors.cue_rows import plan_cue_loglik, yaw_rate_rows
from glk_env.predictors.route_cues import CUES, RouteCues, yaw_rate, yaw_window_steps
from glk_env.scene import AgentHistory, Scene


def _history(rng: np.random.Generator, n: int, h: int, dt: float) -> AgentHistory:
    heading = rng.uniform(-4.0, 4.0, (n, 1)) + np.cumsum(rng.normal(0, 0.3, (n, h)), axis=1)
    return AgentHistory(position=rng.normal(0, 10, (n, h, 2)),
                        velocity=rng.normal(0, 5, (n, h, 2)), heading=heading,
                        valid=rng.random((n, h)) > 0.25, dt=dt)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**16), n=st.integers(1, 12), h=st.integers(2, 15),
       dt=st.sampled_from([0.04, 0.1, 0.25]), window=st.floats(0.05, 2.0))
def test_yaw_rate_kernel_equals_reference(seed, n, h, dt, window):
    rng = np.random.default_rng(seed)
    hist = _history(rng, n, h, dt)
    valid = rng.random(n) > 0.2
    omega, known = yaw_rate(hist, valid, window)
    fast, fast_known = yaw_rate_rows(hist.heading, hist.valid, valid,
                                     yaw_window_steps(h, dt, window), dt)
    np.testing.assert_array_equal(fast_known, known)
    np.testing.assert_allclose(fast, omega, rtol=1e-12, atol=1e-12)


def test_yaw_rate_kernel_closed_form_across_the_wrap():
    t = (np.arange(6) - 5) * 0.1
    heading = np.stack([np.pi - 0.05 + 0.4 * t, -0.3 * t]) % (2 * np.pi)  # the first wraps
    omega, known = yaw_rate_rows(heading, np.ones((2, 6), bool), np.ones(2, bool), 6, 0.1)
    np.testing.assert_allclose(omega, [0.4, -0.3], atol=1e-12)
    assert known.tolist() == [True, True]


def _fork(shift: float) -> LaneMap:
    phi = np.linspace(0.0, np.pi / 2, 30)
    left = np.stack([20 * np.sin(phi), 20 * (1 - np.cos(phi))], 1)
    lines = [np.stack([np.linspace(-80, 0, 17), np.zeros(17)], 1),
             np.stack([np.linspace(0, 80, 17), np.zeros(17)], 1), left, left * [1, -1]]
    return LaneMap.from_polylines([p + shift for p in lines], successors=[[1, 2, 3], [], [], []])


def _scene(rng: np.random.Generator, n: int, shift: float, lanes: LaneMap) -> Scene:
    pos = np.stack([rng.uniform(-60, 30, n), rng.normal(0, 1.5, n)], 1) + shift
    heading = rng.normal(0, 0.2, n)
    speed = np.where(rng.random(n) < 0.2, 0.0, rng.uniform(0, 20, n))  # some stand still
    pos[0], heading[0], speed[0] = (-10.0 + shift, 0.3 + shift), 0.05, 8.0  # on the approach
    hist = _history(rng, n, 11, 0.1)
    hist.heading[:] = heading[:, None] + np.cumsum(rng.normal(0, 0.02, (n, 11)), axis=1)[:, ::-1]
    return Scene.create(pos, speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], 1),
                        heading=heading, lanes=lanes, history=hist)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**16), n=st.integers(1, 25), shift=st.sampled_from([0.0, 1e6]),
       cues=st.sampled_from([("yaw",), CUES]), model=st.sampled_from(["glk-cv", "glk-cv-mm"]))
def test_plan_cues_compiled_equal_reference(seed, n, shift, cues, model, monkeypatch_module):
    """Every call the plans make gives the same log-likelihoods on both backends."""
    calls: list[int] = []

    def both(*args, **kw):
        fast = plan_cue_loglik(*args, **kw)
        ref = plan_cue_loglik(*args, backend="numpy")
        np.testing.assert_allclose(fast, ref, rtol=1e-10, atol=1e-10)
        calls.append(fast.size)
        return fast

    monkeypatch_module.setattr(lane_plan, "plan_cue_loglik", both)
    lanes = _fork(shift)
    scene = _scene(np.random.default_rng(seed), n, shift, lanes)
    make(model, route_cues=RouteCues(cues=cues)).plan(scene, 3.0, MapIndex(lanes))
    assert calls and sum(calls) >= 1


@pytest.fixture(scope="module")
def monkeypatch_module():
    with pytest.MonkeyPatch.context() as mp:
        yield mp


def test_no_history_gives_no_yaw_cue():
    lanes = _fork(0.0)
    scene = _scene(np.random.default_rng(0), 5, 0.0, lanes)
    bare = Scene.create(scene.position, scene.velocity, heading=scene.heading, lanes=lanes)
    assoc = lane_plan.scene_association(bare, None, np.pi / 2, 4)
    rows = np.flatnonzero(assoc.valid[:, 0])
    routes = MapIndex(lanes).routes.table_rows(assoc.lane[rows, 0], np.full(rows.size, 50.0),
                                               3)
    out = plan_cue_loglik(bare, RouteCues(cues=("yaw",)), assoc, routes[0], rows[routes[1]],
                          np.zeros(routes[1].size, np.int64), routes[3])
    np.testing.assert_array_equal(out, 0.0)
