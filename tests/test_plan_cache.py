"""What is kept and shared gives the results of a fresh computation.

- the route store of a map (`glk_env.geometry.RouteStore`): exact enumeration intervals, one
  store per map object, append-only, starting over when full;
- the `MapIndex` a predictor keeps (one per map object) and the joint call
  `predict_together` (one plan per distinct `PlanParams`);
- the compiled rollout (serial and parallel over rows, any output layout) against the
  step-by-step `glk_step`;
- association on densely sampled lanes (many candidate pieces per agent).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from glk_env.geometry import (
    LaneMap,
    MapIndex,
    RouteBatch,
    RouteStore,
    associate,
    build_route_templates,
    enumerate_routes,
)
from glk_env.geometry.association import DEFAULT_MAX_LATERAL_FRACTION
from glk_env.predictors import make, predict_together, predict_together_timed
from glk_env.predictors.blend import (
    PARALLEL_MIN_ROW_STEPS,
    blend_rollout,
    glk_gain,
    glk_step,
)
from glk_env.scene import Scene

DT = 0.1


def circle(radius: float, n: int, start: float = 0.0, sweep: float = 2 * np.pi) -> np.ndarray:
    th = start + np.linspace(0.0, sweep, n + 1)
    return np.c_[radius * np.cos(th), radius * np.sin(th)]


def fork_map(turn_successor: bool = True) -> LaneMap:
    return LaneMap.from_polylines(
        [[[0, 0], [20, 0]], [[20, 0], [40, 0]], [[20, 0], [35, 10]], [[40, 0], [60, 0]]],
        successors=[[1, 2] if turn_successor else [1], [3], [], []],
    )


def ring_scene(n: int, seed: int, lanes: LaneMap | None = None) -> Scene:
    lm = lanes or LaneMap.from_polylines(
        [circle(30.0 + 4.0 * k, 72) for k in range(4)], successors=[[k] for k in range(4)]
    )
    rng = np.random.default_rng(seed)
    r = 30.0 + 4.0 * rng.integers(0, 4, n) + rng.normal(0.0, 0.5, n)
    a = rng.uniform(0.0, 2 * np.pi, n)
    speed = np.where(rng.random(n) < 0.1, 0.0, rng.uniform(3.0, 30.0, n))
    psi = a + np.pi / 2 + rng.normal(0.0, 0.15, n)
    return Scene.create(
        np.c_[r * np.cos(a), r * np.sin(a)],
        speed[:, None] * np.c_[np.cos(psi), np.sin(psi)],
        heading=psi,
        lanes=lm,
    )


def assert_same_prediction(a, b) -> None:
    for name in ("mean", "cov", "prob", "valid", "lane"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


# ------------------------------------------------------------------------------ route store


@pytest.mark.parametrize("max_routes", [1, 2, 4])
def test_route_store_intervals_are_exact_across_lengths(max_routes):
    lm = fork_map()
    store = RouteStore(lm)
    lengths = np.linspace(0.0, 120.0, 241)
    for length in np.random.default_rng(0).permutation(lengths):
        fresh, lo, hi = RouteStore(lm)._search(0, float(length), max_routes)
        assert lo < length <= hi
        assert enumerate_routes(lm, 0, float(length), max_routes, store=store) == fresh
    # the store holds a few intervals, not one entry per length
    assert len(store.found[(0, max_routes)]) <= 6


def test_route_store_is_per_map():
    with_turn, without = fork_map(True), fork_map(False)
    assert enumerate_routes(with_turn, 0, 100.0) == [(0, 1, 3), (0, 2)]
    assert enumerate_routes(without, 0, 100.0) == [(0, 1, 3)]
    a = build_route_templates(with_turn, np.array([0]), np.array([100.0]), 4)[0]
    b = build_route_templates(without, np.array([0]), np.array([100.0]), 4)[0]
    assert a.num_routes == 2 and b.num_routes == 1
    with pytest.raises(ValueError, match="another lane map"):
        build_route_templates(without, np.array([0]), np.array([1.0]), store=RouteStore(with_turn))


def test_route_store_returns_one_read_only_batch_for_known_routes():
    lm = fork_map()
    store = RouteStore(lm)
    first = build_route_templates(lm, np.array([0, 1, 0]), [45.0, 10.0, 45.0], 3, store=store)
    again = build_route_templates(lm, np.array([0, 1, 0]), [44.0, 11.0, 46.0], 3, store=store)
    assert again[0] is first[0]  # same enumerations -> the same stored batch
    for x, y in zip(first[1:], again[1:], strict=True):
        np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError):
        first[0].vertices[0, 0, 0] = 1.0


def test_a_full_route_store_starts_over_with_the_same_routes(monkeypatch):
    import glk_env.geometry.route_store as rs

    lm = fork_map()
    queries = (np.array([0, 1, 2, 3]), np.array([100.0, 30.0, 5.0, 5.0]))
    want = build_route_templates(lm, *queries, 3)
    monkeypatch.setattr(rs, "_STORE_ROUTES", 3)  # fewer than one call's 5 routes
    store = RouteStore(lm)
    build_route_templates(lm, np.array([1, 2]), np.array([5.0, 5.0]), 3, store=store)
    got = build_route_templates(lm, *queries, 3, store=store)
    np.testing.assert_array_equal(got[1], want[1])
    np.testing.assert_array_equal(got[2], want[2])
    for g, w in zip(got[3], want[3], strict=True):
        assert got[0].lanes[g].tolist() == want[0].lanes[w].tolist()


# ------------------------------------------------------------------------------ map index


@pytest.mark.parametrize("name", ["ls-cv", "glk-cv", "ls-cv-mm", "glk-cv-mm", "glk-idm"])
def test_a_kept_index_gives_the_fresh_index_prediction(name):
    model = make(name)
    for seed in range(3):  # the index fills up with routes from scene to scene
        scene = ring_scene(40, seed=seed)
        kept = model.predict(scene, 3.0, DT)
        fresh = make(name).predict(scene, 3.0, DT)
        assert_same_prediction(kept, fresh)
        plan = model.plan(scene, 3.0, MapIndex.build(scene.lanes))
        np.testing.assert_array_equal(plan.route_index.shape, plan.agent.shape)
        with pytest.raises(ValueError):
            plan.agent[0] = 1  # plans may be shared: read-only


def test_a_predictor_keeps_one_index_per_map_and_refuses_a_foreign_one():
    scene = ring_scene(30, seed=2)
    model = make("glk-cv")
    model.predict(scene, 3.0, DT)
    index = model.map_index(scene.lanes)
    assert model.map_index(scene.lanes) is index
    shifted = LaneMap.from_polylines(
        [circle(31.0 + 4.0 * k, 72) for k in range(4)], successors=[[k] for k in range(4)]
    )
    on_other = dataclasses.replace(scene, lanes=shifted)
    b = model.predict(on_other, 3.0, DT)
    assert model.map_index(shifted) is not index
    assert_same_prediction(b, make("glk-cv").predict(on_other, 3.0, DT))
    assert not np.array_equal(model.predict(scene, 3.0, DT).mean, b.mean)
    with pytest.raises(ValueError, match="another lane map"):
        model.plan(on_other, 3.0, index)
    with pytest.raises(ValueError, match="another lane map"):
        associate(shifted, scene.position, scene.heading, index=index)


def test_idm_observe_and_predict_use_the_models_index():
    scene = ring_scene(20, seed=3)
    model = make("glk-idm")
    model.observe(scene)
    index = model.map_index(scene.lanes)
    assert index.routes.row  # observe looked up its routes in the model's index
    again = make("glk-idm")
    again.observe(scene)
    assert_same_prediction(model.predict(scene, 2.0, DT), again.predict(scene, 2.0, DT))


def test_predict_together_equals_each_models_own_prediction():
    names = ("glk-cv", "ls-cv", "glk-cv-mm", "cv", "glk-idm")
    models = [make(n) for n in names] + [make("glk-cv", remark1=True)]
    solo = [make(n) for n in names] + [make("glk-cv", remark1=True)]
    index = None
    for seed in range(3):
        scene = ring_scene(12, seed=10 + seed)
        for m, s in zip(models, solo, strict=True):
            m.observe(scene)
            s.observe(scene)
        index = MapIndex.reuse(index, scene.lanes)
        got, seconds = predict_together_timed(models, scene, 2.0, DT, index=index)
        assert len(seconds) == len(models) and min(seconds) >= 0.0
        for g, m in zip(got, solo, strict=True):
            assert_same_prediction(g, m.predict(scene, 2.0, DT))
    # no lane map, or an empty scene: every model still predicts
    bare = dataclasses.replace(ring_scene(5, seed=1), lanes=None)
    for g, m in zip(predict_together(models, bare, 1.0, DT), solo, strict=True):
        assert_same_prediction(g, m.predict(bare, 1.0, DT))


# ------------------------------------------------------------------------------ fast steps


def iterated_steps(mu0, routes, steps, cv2, ls2, hint, idx):
    mu, sig, seg = mu0, np.zeros((mu0.shape[0], 4, 4)), hint
    means, covs = [], []
    for _ in range(steps):
        mu, sig, seg = glk_step(mu, sig, routes, DT, cv2, ls2, seg_hint=seg, route_index=idx)
        means.append(mu)
        covs.append(sig)
    return np.stack(means, 1), np.stack(covs, 1)


@pytest.mark.parametrize("rows", [1, 7, 160, PARALLEL_MIN_ROW_STEPS // 15 + 5])
@pytest.mark.parametrize("per_row", [False, True])
@pytest.mark.parametrize("hinted", [False, True])
def test_fused_rollout_matches_iterated_glk_steps(rows, per_row, hinted):
    rng = np.random.default_rng(rows)
    # short segments (fast cars cross several per step) and a second, shorter route
    rb = RouteBatch.from_polylines([circle(30.0, 240, sweep=np.pi), circle(20.0, 30, sweep=2.0)])
    idx = rng.integers(0, 2, rows)
    radius = np.where(idx == 0, 30.0, 20.0) + rng.normal(0, 0.5, rows)
    ang = rng.uniform(0.2, 1.5, rows)
    speed = np.where(rng.random(rows) < 0.2, 0.0, rng.uniform(1, 40, rows))
    psi = ang + np.pi / 2 + rng.normal(0, 0.2, rows)
    mu0 = np.c_[
        radius * np.cos(ang), radius * np.sin(ang), speed * np.cos(psi), speed * np.sin(psi)
    ]
    ls2 = 1.1 * (1.0 + rng.random((rows, 4))) if per_row else 1.1
    hint = None
    if hinted:
        from glk_env.geometry import project_on_routes

        hint = project_on_routes(rb, mu0[:, :2], route_index=idx).seg
    gain, noise = glk_gain(0.3, ls2, rows)
    mean, cov = blend_rollout(mu0, rb, DT, 15, gain, noise, hint, route_index=idx)
    want_mean, want_cov = iterated_steps(mu0, rb, 15, 0.3, ls2, hint, idx)
    np.testing.assert_allclose(mean, want_mean, rtol=0, atol=1e-12)
    np.testing.assert_allclose(cov, want_cov, rtol=1e-12, atol=1e-12)
    # other output layouts and scattered rows give the same numbers
    out_m, out_c = np.zeros((rows, 15, 4)), np.zeros((rows, 15, 4, 4))
    blend_rollout(mu0, rb, DT, 15, gain, noise, hint, out_mean=out_m, out_cov=out_c,
                  route_index=idx)
    np.testing.assert_array_equal(out_m, mean)
    np.testing.assert_array_equal(out_c, cov)
    where = rng.permutation(2 * rows)[:rows]
    big_m, big_c = np.zeros((2 * rows, 15, 4)), np.zeros((2 * rows, 15, 4, 4))
    blend_rollout(mu0, rb, DT, 15, gain, noise, hint, out_mean=big_m, out_cov=big_c,
                  route_index=idx, out_rows=where)
    np.testing.assert_array_equal(big_m[where], mean)
    np.testing.assert_array_equal(big_c[where], cov)
    # time-major outputs with rows in a few runs (agents without a lane in between): the
    # runs are written by slices, the other rows stay untouched
    gaps = np.sort(rng.choice(np.arange(1, rows + 3), size=min(3, rows), replace=False))
    runs = np.delete(np.arange(rows + 3), gaps)[:rows]
    tm_m = np.full((15, rows + 3, 4), np.nan).transpose(1, 0, 2)
    tm_c = np.full((15, rows + 3, 4, 4), np.nan).transpose(1, 0, 2, 3)
    blend_rollout(mu0, rb, DT, 15, gain, noise, hint, out_mean=tm_m, out_cov=tm_c,
                  route_index=idx, out_rows=runs)
    np.testing.assert_array_equal(tm_m[runs], mean)
    np.testing.assert_array_equal(tm_c[runs], cov)
    rest = np.setdiff1d(np.arange(rows + 3), runs)
    assert np.isnan(tm_m[rest]).all() and np.isnan(tm_c[rest]).all()


# ------------------------------------------------------------------------------ association


@pytest.mark.parametrize("spacing", [0.05, 0.5])
def test_dense_lanes_association_matches_brute_force(spacing):
    # more than 16 segment midpoints within the search bound: the dense-lane path
    x = np.arange(0.0, 100.0 + spacing / 2, spacing)
    lines = [np.c_[x, np.full(x.shape, 3.5 * k)] for k in range(4)]
    lm = LaneMap.from_polylines(lines)
    rng = np.random.default_rng(5)
    pos = np.c_[rng.uniform(1, 99, 60), rng.uniform(-2, 13, 60)]
    heading = rng.normal(0, 0.2, 60)
    a = associate(lm, pos, heading, max_candidates=4)
    for i in range(60):
        dist = np.abs(pos[i, 1] - 3.5 * np.arange(4))
        want = set(np.flatnonzero((dist <= DEFAULT_MAX_LATERAL_FRACTION * 3.5)
                                    & (abs(heading[i]) <= np.pi / 4)))
        assert set(a.lane[i][a.valid[i]].tolist()) == want
        for j in np.flatnonzero(a.valid[i]):
            assert a.d[i, j] == pytest.approx(pos[i, 1] - 3.5 * a.lane[i, j], abs=1e-9)
            assert a.s[i, j] == pytest.approx(pos[i, 0], abs=1e-9)
