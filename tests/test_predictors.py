"""Predictors: closed forms (CV, GLK on a straight lane), limits, Jacobian, degenerate input."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from glk_env.geometry import LaneMap, RouteBatch, point_on_routes, project_onto_map
from glk_env.predictors import available, make
from glk_env.predictors.curvature import turn_moments
from glk_env.predictors.cv import cv_moments, cv_transition
from glk_env.predictors.glk import (
    glk_gain,
    glk_jacobian,
    glk_rollout,
    glk_step,
    lane_snap_step,
)
from glk_env.scene import AgentHistory, Scene

NAMES = ["cv", "cv-turn", "ls-cv", "glk-cv", "ls-cv-mm", "glk-cv-mm"]
DT = 0.1


def circle(radius: float, n: int, start: float = 0.0, sweep: float = 2 * np.pi) -> np.ndarray:
    th = start + np.linspace(0.0, sweep, n + 1)
    return np.c_[radius * np.cos(th), radius * np.sin(th)]


STRAIGHT = LaneMap.from_polylines([[[-100.0, 0.0], [0.0, 0.0], [400.0, 0.0]]])
RING = LaneMap.from_polylines([circle(50.0, 360)], successors=[[0]])
PARALLEL = LaneMap.from_polylines([[[0, 0], [500, 0]], [[0, 3.5], [500, 3.5]]])
FORK = LaneMap.from_polylines(
    [[[0, 0], [20, 0]], [[20, 0], [200, 0]], [[20, 0], [120, 80]]],
    successors=[[1, 2], [], []],
)


def check_prediction(pred, n: int, steps: int) -> None:
    pred.validate()
    assert pred.mean.shape[0] == n and pred.mean.shape[2] == steps
    for name in ("mean", "cov", "prob"):
        assert np.all(np.isfinite(getattr(pred, name))), name
    np.testing.assert_allclose(pred.cov, np.swapaxes(pred.cov, -1, -2), atol=1e-9)
    if pred.cov.size:
        eig = np.linalg.eigvalsh(pred.cov)
        assert eig.min() >= -1e-9 * max(1.0, float(eig.max()))
    sums = pred.prob.sum(axis=1)
    has = pred.valid.any(axis=1)
    np.testing.assert_allclose(sums[has], 1.0, atol=1e-12)
    assert np.all(pred.prob[~pred.valid] == 0)
    assert np.all(pred.lane >= -1)


# -------------------------------------------------------------------------------- registry


def test_registry_names():
    assert set(NAMES) <= set(available())
    with pytest.raises(ValueError, match="unknown predictor 'nope'"):
        make("nope")
    with pytest.raises(TypeError, match="glk-cv"):
        make("glk-cv", bogus=1.0)
    with pytest.raises(ValueError, match="sigma_cv2"):
        make("glk-cv", sigma_cv2=-1.0)
    with pytest.raises(ValueError, match="heading_threshold"):
        make("glk-cv", heading_threshold=0.0)
    with pytest.raises(ValueError, match="decay"):
        make("cv-turn", decay=2.0)
    assert make("glk-cv").name == "glk-cv"


@pytest.mark.parametrize(
    ("name", "params", "message"),
    [
        ("glk-cv-mm", {"max_modes": 2.7}, "max_modes must be an integer >= 1, got 2.7"),
        ("glk-cv-mm", {"max_modes": "3"}, "max_modes must be an integer >= 1, got '3'"),
        ("ls-cv-mm", {"max_routes_per_lane": 0}, "max_routes_per_lane must be an integer >= 1"),
        ("glk-cv", {"window": True}, "window must be an integer >= 1, got True"),
        ("glk-cv", {"remark1": "no"}, "remark1 must be True or False, got 'no'"),
        ("glk-cv", {"route_margin": "x"}, r"route_margin must be a number in \(0.0, inf\]"),
        ("cv-turn", {"eps": "x"}, r"eps must be a number in \[0.0, inf\], got 'x'"),
        ("glk-idm", {"num_particles": 1.5}, "num_particles must be an integer >= 1, got 1.5"),
        ("glk-idm", {"min_observations": -1}, "min_observations must be an integer >= 0"),
    ],
)
def test_parameters_are_not_coerced(name, params, message):
    with pytest.raises(ValueError, match=message):
        make(name, **params)
    assert make("glk-cv-mm", max_modes=3.0).max_modes == 3  # an integral float is an integer


# --------------------------------------------------------------------------------------- CV


def test_cv_exact_mean_and_recursive_covariance():
    state = np.array([[1.0, 2.0, 3.0, -4.0], [0.0, 0.0, 0.0, 0.0]])
    q = np.array([0.1, 0.2, 0.3, 0.4])
    mean, cov = cv_moments(state, 0.5, 12, q)
    t = 0.5 * np.arange(1, 13)
    np.testing.assert_allclose(mean[0, :, 0], 1 + 3 * t)
    np.testing.assert_allclose(mean[0, :, 1], 2 - 4 * t)
    np.testing.assert_allclose(mean[0, :, 2:], np.broadcast_to([3.0, -4.0], (12, 2)))
    a, sig = cv_transition(0.5), np.zeros((4, 4))
    for k in range(12):
        sig = a @ sig @ a.T + np.diag(q)  # Sigma_t = A Sigma A^T + Sigma_cv
        np.testing.assert_allclose(cov[0, k], sig, rtol=1e-12)
        np.testing.assert_allclose(cov[1, k], sig, rtol=1e-12)


def test_cv_predictor_matches_moments():
    scene = Scene.create([[0.0, 0.0], [5.0, 5.0]], [[10.0, 0.0], [0.0, -1.0]], lanes=STRAIGHT)
    pred = make("cv").predict(scene, 2.0, 0.5)
    mean, cov = cv_moments(scene.state, 0.5, 4, 0.2)
    np.testing.assert_allclose(pred.mean[:, 0], mean)
    np.testing.assert_allclose(pred.cov[:, 0], cov)
    assert pred.lane.tolist() == [[-1], [-1]]
    np.testing.assert_allclose(pred.times, [0.5, 1.0, 1.5, 2.0])


# ---------------------------------------------------------------------------------- cv-turn


def turning_scene(omega: float) -> Scene:
    hist_dt = 0.1
    heading = np.array([[0.0, omega * hist_dt]])
    v = 10.0 * np.c_[np.cos(heading[0, -1]), np.sin(heading[0, -1])]
    hist = AgentHistory(
        position=np.zeros((1, 2, 2)),
        velocity=np.repeat(v[:, None], 2, axis=1),
        heading=heading,
        valid=np.ones((1, 2), bool),
        dt=hist_dt,
    )
    return Scene.create(np.zeros((1, 2)), v, heading=heading[:, -1], history=hist)


def test_cv_turn_constant_yaw_rate_and_decay():
    scene = turning_scene(0.5)
    pred = make("cv-turn", decay=1.0).predict(scene, 2.0, DT)
    v = pred.mean[0, 0, :, 2:]
    np.testing.assert_allclose(np.hypot(v[:, 0], v[:, 1]), 10.0, rtol=1e-12)
    ang = np.unwrap(np.arctan2(v[:, 1], v[:, 0]))
    np.testing.assert_allclose(ang, 0.05 + 0.05 * np.arange(1, 21), atol=1e-12)
    only_first = make("cv-turn", decay=0.0).predict(scene, 2.0, DT)
    ang0 = np.arctan2(only_first.mean[0, 0, :, 3], only_first.mean[0, 0, :, 2])
    np.testing.assert_allclose(ang0, 0.1, atol=1e-12)


def test_cv_turn_without_history_is_cv():
    scene = Scene.create([[1.0, 1.0]], [[3.0, 1.0]])
    a = make("cv-turn").predict(scene, 1.0, DT)
    b = make("cv").predict(scene, 1.0, DT)
    np.testing.assert_allclose(a.mean, b.mean, atol=1e-12)
    np.testing.assert_allclose(a.cov, b.cov, atol=1e-12)
    m, c = turn_moments(scene.state, np.zeros(1), DT, 5)
    np.testing.assert_allclose(m, cv_moments(scene.state, DT, 5)[0], atol=1e-12)
    np.testing.assert_allclose(c, cv_moments(scene.state, DT, 5)[1], atol=1e-12)


# ----------------------------------------------------------------------------------- LS-CV


def test_ls_cv_stays_on_centre_line_at_constant_arc_speed():
    ang = np.array([0.3, 2.0, 4.0])
    pos = np.c_[51.0 * np.cos(ang), 51.0 * np.sin(ang)]
    vel = 12.0 * np.c_[-np.sin(ang + 0.1), np.cos(ang + 0.1)]
    scene = Scene.create(pos, vel, lanes=RING)
    pred = make("ls-cv").predict(scene, 6.0, DT)
    assert pred.lane.tolist() == [[0], [0], [0]]
    s0 = project_onto_map(RING, pos).s
    route = RouteBatch.from_polylines([np.concatenate([circle(50.0, 360)[:-1]] * 3)])
    for i in range(3):
        want, _ = point_on_routes(
            route.take(np.zeros(60, int)), s0[i] + 12.0 * DT * np.arange(1, 61)
        )
        np.testing.assert_allclose(pred.mean[i, 0, :, :2], want, atol=1e-8)
    speed = np.hypot(pred.mean[..., 2], pred.mean[..., 3])
    np.testing.assert_allclose(speed, 12.0, rtol=1e-12)


# ------------------------------------------------------------------------------------ GLK


def glk_straight_reference(state, k, steps, dt):
    """Theorem 1 on the x axis by hand: g = (x + |v| dt, 0, |v|, 0)."""
    x, y, vx, vy = state
    out = []
    for _ in range(steps):
        v = np.hypot(vx, vy)
        x, y, vx, vy = (
            (1 - k) * (x + vx * dt) + k * (x + v * dt),
            (1 - k) * (y + vy * dt),
            (1 - k) * vx + k * v,
            (1 - k) * vy,
        )
        out.append((x, y, vx, vy))
    return np.array(out)


@pytest.mark.parametrize(
    "state",
    [(0.0, 1.5, 10.0, 0.0), (5.0, -1.0, 9.0, 2.0), (0.0, 0.5, 0.0, 0.0)],
    ids=["parallel", "angled", "stopped"],
)
def test_glk_straight_lane_closed_form(state):
    scene = Scene.create([state[:2]], [state[2:]], heading=[0.1], lanes=STRAIGHT)
    pred = make("glk-cv", sigma_cv2=0.2, sigma_ls2=0.6).predict(scene, 3.0, DT)
    want = glk_straight_reference(state, 0.25, 30, DT)
    np.testing.assert_allclose(pred.mean[0, 0], want, atol=1e-9)
    assert pred.lane[0, 0] == 0


def test_glk_limits_are_cv_and_ls_cv():
    ang = np.array([0.5, 1.5])
    pos = np.c_[50.8 * np.cos(ang), 50.8 * np.sin(ang)]
    vel = 10.0 * np.c_[-np.sin(ang - 0.2), np.cos(ang - 0.2)]
    scene = Scene.create(pos, vel, lanes=RING)
    cv = make("cv", sigma_cv2=1.0).predict(scene, 4.0, DT)
    ls = make("ls-cv", sigma_ls2=1.0).predict(scene, 4.0, DT)
    to_cv = make("glk-cv", sigma_cv2=1.0, sigma_ls2=1e12).predict(scene, 4.0, DT)
    to_ls = make("glk-cv", sigma_cv2=1e12, sigma_ls2=1.0).predict(scene, 4.0, DT)
    np.testing.assert_allclose(to_cv.mean, cv.mean, atol=1e-6)
    np.testing.assert_allclose(to_cv.cov, cv.cov, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(to_ls.mean, ls.mean, atol=1e-6)
    np.testing.assert_allclose(to_ls.cov, ls.cov, rtol=1e-6, atol=1e-6)
    assert not np.allclose(cv.mean, ls.mean, atol=1.0)


def test_glk_covariance_symmetric_psd_growing():
    scene = Scene.create([[0.0, 50.5], [10, 49.0]], [[-10.0, 0.0], [-8.0, 1.0]], lanes=RING)
    for name in NAMES:
        pred = make(name).predict(scene, 6.0, DT)
        check_prediction(pred, 2, 60)
        trace = np.trace(pred.cov[:, 0], axis1=-2, axis2=-1)
        assert np.all(np.diff(trace, axis=-1) > 0), name


def test_glk_gain_per_component():
    k, q = glk_gain([1.0, 1.0, 2.0, 2.0], 3.0, 2)
    np.testing.assert_allclose(k, [[0.25, 0.25, 0.4, 0.4]] * 2)
    np.testing.assert_allclose(q, [[0.75, 0.75, 1.2, 1.2]] * 2)
    with pytest.raises(ValueError, match="sigma_ls2"):
        glk_gain(1.0, [1.0, 2.0], 2)


def test_jacobian_matches_equation_nabla():
    th, v, dt = np.array([0.7]), np.array([[3.0, 4.0]]), 0.2
    j = glk_jacobian(th, v, dt)[0]
    c, s, ex, ey = np.cos(0.7), np.sin(0.7), 0.6, 0.8
    want = np.array(
        [
            [c * c, s * c, dt * c * ex, dt * c * ey],
            [s * c, s * s, dt * s * ex, dt * s * ey],
            [0, 0, c * ex, c * ey],
            [0, 0, s * ex, s * ey],
        ]
    )
    np.testing.assert_allclose(j, want, atol=1e-15)
    stopped = glk_jacobian(th, np.zeros((1, 2)), dt)[0]
    np.testing.assert_allclose(stopped[2:, 2:], [[c * c, c * s], [s * c, s * s]])
    assert np.all(np.isfinite(stopped))


@settings(max_examples=30, deadline=None)
@given(
    theta=st.floats(-np.pi, np.pi),
    px=st.floats(-5, 5),
    py=st.floats(-5, 5),
    speed=st.floats(0.5, 30),
    psi=st.floats(-np.pi, np.pi),
)
def test_jacobian_is_finite_difference_of_local_line_g(theta, px, py, speed, psi):
    dt = 0.1
    u = np.array([np.cos(theta), np.sin(theta)])
    n = np.array([-u[1], u[0]])
    a = np.array([0.3, -0.2])  # a point of the lane line

    def g_line(x):
        p, v = x[:2], x[2:]
        d = n @ (p - a)
        foot = p - d * n  # (p_x + d sin, p_y - d cos)
        vn = np.hypot(v[0], v[1])
        return np.concatenate([foot + vn * dt * u, vn * u])

    x0 = np.array([px, py, speed * np.cos(psi), speed * np.sin(psi)])
    h = 1e-6
    fd = np.stack([(g_line(x0 + h * e) - g_line(x0 - h * e)) / (2 * h) for e in np.eye(4)], 1)
    np.testing.assert_allclose(glk_jacobian(np.array([theta]), x0[None, 2:], dt)[0], fd, atol=1e-6)


def test_rollout_equals_iterated_steps_and_shared_routes():
    rb = RouteBatch.from_polylines([circle(30.0, 120, sweep=np.pi)])
    mu0 = np.array([[30.5, 1.0, -1.0, 9.0], [29.0, 5.0, -2.0, 8.0]])
    routes = rb.take(np.zeros(2, int))
    mean, cov = glk_rollout(mu0, routes, DT, 10)
    shared_mean, shared_cov = glk_rollout(mu0, rb, DT, 10, route_index=np.zeros(2, int))
    np.testing.assert_allclose(shared_mean, mean)
    np.testing.assert_allclose(shared_cov, cov)
    mu, sig, seg = mu0, np.zeros((2, 4, 4)), None
    for t in range(10):
        mu, sig, seg = glk_step(mu, sig, routes, DT, seg_hint=seg)
        np.testing.assert_allclose(mu, mean[:, t], atol=1e-12)
        np.testing.assert_allclose(sig, cov[:, t], atol=1e-12)
    g, theta_l, _ = lane_snap_step(mu0, routes, DT)
    np.testing.assert_allclose(np.hypot(g[:, 0], g[:, 1]), 30.0, rtol=1e-3)
    np.testing.assert_allclose(np.hypot(g[:, 2], g[:, 3]), np.hypot(mu0[:, 2], mu0[:, 3]))
    assert np.all(np.abs(theta_l - np.pi / 2) < 0.3)


def test_heading_threshold_falls_back_to_cv():
    scene = Scene.create([[10.0, 0.5]], [[10 * np.cos(0.6), 10 * np.sin(0.6)]], lanes=STRAIGHT)
    glk = make("glk-cv").predict(scene, 2.0, DT)
    cv = make("cv").predict(scene, 2.0, DT)
    assert glk.lane[0, 0] == -1
    np.testing.assert_allclose(glk.mean, cv.mean)
    assert make("glk-cv", heading_threshold=0.7).predict(scene, 2.0, DT).lane[0, 0] == 0


def test_remark1_trusts_the_lane_less_when_far():
    scene = Scene.create([[0.0, 1.5]], [[10.0, 0.0]], heading=[0.0], lanes=STRAIGHT)
    base = make("glk-cv", sigma_cv2=0.2, sigma_ls2=0.6).predict(scene, 2.0, DT)
    grown = make("glk-cv", sigma_cv2=0.2, sigma_ls2=0.6, remark1=True).predict(scene, 2.0, DT)
    k = 0.2 / (0.2 + 0.6 * (1 + 1.5**2))  # Remark 1: sigma_ls2 (1 + (d0 / 1 m)^2)
    np.testing.assert_allclose(grown.mean[0, 0, :, 1], 1.5 * (1 - k) ** np.arange(1, 21))
    np.testing.assert_allclose(base.mean[0, 0, :, 1], 1.5 * 0.75 ** np.arange(1, 21))


# ----------------------------------------------------------------------------- multi-modal


def test_multimodal_fork_and_parallel_lanes():
    scene = Scene.create([[10.0, 0.0], [100.0, 1.0]], [[10.0, 0.0], [10.0, 0.0]], lanes=FORK)
    pred = make("ls-cv-mm").predict(scene, 6.0, DT)
    check_prediction(pred, 2, 60)
    assert pred.num_modes == 2
    assert pred.lane[0].tolist() == [0, 0]
    np.testing.assert_allclose(pred.prob[0], [0.5, 0.5])
    end = pred.mean[0, :, -1, :2]
    assert end[0, 1] == pytest.approx(0.0, abs=1e-9)  # straight on
    assert end[1, 1] > 20.0  # took the left branch
    assert pred.valid[1].tolist() == [True, False] and pred.lane[1, 0] == 1
    # a gate wider than the default (half a lane) so that the neighbour lane is a mode too
    two = make("glk-cv-mm", max_lateral=2.625).predict(
        Scene.create([[50.0, 1.0]], [[10.0, 0.0]], lanes=PARALLEL), 2.0, DT
    )
    assert two.lane[0].tolist() == [0, 1]
    ratio = np.exp(-0.5 * (1.0**2 - 2.5**2))  # p ~ exp(-score / 2)
    np.testing.assert_allclose(two.prob[0], [ratio / (1 + ratio), 1 / (1 + ratio)])
    one = make("glk-cv-mm", max_modes=1).predict(scene, 1.0, DT)
    assert one.num_modes == 1 and np.all(one.prob == 1.0)


# ----------------------------------------------------------------------------- degenerate


@pytest.mark.parametrize("name", NAMES)
def test_degenerate_scenes_stay_finite(name):
    model = make(name)
    empty = model.predict(Scene.empty(lanes=RING), 1.0, DT)
    assert empty.mean.shape == (0, 1, 10, 4)
    no_lanes = model.predict(Scene.create([[0.0, 0.0]], [[1.0, 0.0]]), 1.0, DT)
    check_prediction(no_lanes, 1, 10)
    assert no_lanes.lane[0, 0] == -1
    dots = LaneMap.from_polylines([[[0.0, 0.0]], [[5.0, 5.0]]], successors=[[1], [0]])
    check_prediction(
        model.predict(Scene.create([[0.0, 0.0]], [[1.0, 0.0]], lanes=dots), 1, DT), 1, 10
    )
    stopped = Scene.create(
        [[50.3, 0.0], [0.0, 0.0], [np.nan, np.nan]],
        [[0.0, 0.0], [0.0, 0.0], [np.nan, np.nan]],
        heading=[np.pi / 2, 0.0, np.nan],
        valid=[True, True, False],
        lanes=RING,
    )
    pred = model.predict(stopped, 2.0, DT)
    check_prediction(pred, 3, 20)
    assert not pred.valid[2].any() and np.all(pred.mean[2] == 0)
    np.testing.assert_allclose(pred.mean[:2, 0, :, 2:], 0.0, atol=1e-12)


RANDOM_MAP = LaneMap.from_polylines(
    [circle(30.0, 60), circle(33.5, 70), [[-60, 0], [60, 0]], [[60, 3.5], [-60, 3.5]], [[5, 5]]],
    successors=[[0], [1], [], [], []],
)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 100_000), n=st.integers(0, 12), name=st.sampled_from(NAMES))
def test_random_scenes_properties(seed, n, name):
    rng = np.random.default_rng(seed)
    r = rng.choice([30.0, 33.5, 0.0], n)
    a = rng.uniform(0, 2 * np.pi, n)
    pos = np.where(
        r[:, None] > 0, np.c_[r * np.cos(a), r * np.sin(a)], rng.uniform(-40, 40, (n, 2))
    )
    pos += rng.normal(0, 1.0, (n, 2))
    speed = np.where(rng.random(n) < 0.2, 0.0, rng.uniform(0, 30, n))
    psi = np.where(r > 0, a + np.pi / 2, 0.0) + rng.normal(0, 0.4, n)
    scene = Scene.create(
        pos, speed[:, None] * np.c_[np.cos(psi), np.sin(psi)], heading=psi, lanes=RANDOM_MAP
    )
    pred = make(name).predict(scene, 1.0, DT)
    check_prediction(pred, n, 10)
    assert np.all(pred.lane < RANDOM_MAP.num_lanes)
    assert np.all(pred.valid[:, 0])


def test_batched_glk_equals_per_agent_reference_loop():
    """The benchmark's per-agent loop of Algorithm 1 and the batched predictor agree."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_predictors.py"
    spec = importlib.util.spec_from_file_location("bench_predictors", path)
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    lm = bench.curved_map()
    scene = bench.curved_scene(6, lm, seed=4)
    pred = make("glk-cv").predict(scene, 3.0, DT)
    assert np.all(pred.lane[:, 0] >= 0)
    for i in range(6):
        line = np.concatenate([lm.centerline(int(pred.lane[i, 0]))[:-1]] * 3)
        mean, cov = bench.reference_glk_loop(scene.position[i], scene.velocity[i], line, DT, 30)
        np.testing.assert_allclose(pred.mean[i, 0], mean, atol=1e-9)
        np.testing.assert_allclose(pred.cov[i, 0], cov, atol=1e-9)


def test_per_component_variances_closed_form():
    """K_p = 0.2 / (0.2 + 0.6) = 0.25 on positions, K_v = 0.4 / (0.4 + 0.6) = 0.4 on velocities."""
    x, y, vx, vy = 0.0, 1.0, 9.0, 1.0
    scene = Scene.create([[x, y]], [[vx, vy]], lanes=STRAIGHT)
    pred = make("glk-cv", sigma_cv2=[0.2, 0.2, 0.4, 0.4], sigma_ls2=0.6).predict(scene, 1.0, DT)
    kp, kv = 0.25, 0.4
    for t in range(10):
        v = np.hypot(vx, vy)
        x, y, vx, vy = (
            (1 - kp) * (x + vx * DT) + kp * (x + v * DT),
            (1 - kp) * (y + vy * DT),
            (1 - kv) * vx + kv * v,
            (1 - kv) * vy,
        )
        np.testing.assert_allclose(pred.mean[0, 0, t], [x, y, vx, vy], atol=1e-9)


def test_per_row_gains_match_scalar_rollouts():
    rb = RouteBatch.from_polylines([circle(25.0, 90, sweep=np.pi)])
    mu0 = np.array([[25.5, 1.0, -1.0, 9.0], [24.0, 3.0, -2.0, 7.0]])
    idx = np.zeros(2, int)
    cv2 = np.array([[0.2] * 4, [0.3, 0.3, 0.5, 0.5]])
    mean, cov = glk_rollout(mu0, rb, DT, 15, cv2, 1.0, route_index=idx)
    for i in range(2):
        m1, c1 = glk_rollout(mu0[i : i + 1], rb, DT, 15, cv2[i], 1.0, route_index=idx[:1])
        np.testing.assert_allclose(mean[i], m1[0], atol=1e-12)
        np.testing.assert_allclose(cov[i], c1[0], atol=1e-12)


def test_lane_plan_rows():
    scene = Scene.create([[10.0, 0.0], [10.0, 30.0]], [[10.0, 0.0], [10.0, 0.0]], lanes=FORK)
    plan = make("glk-cv-mm").plan(scene, 6.0)
    assert plan.agent.tolist() == [0, 0]  # agent 1 is 30 m away: CV fallback, no row
    assert plan.mode.tolist() == [0, 1]
    assert plan.num_modes == 2 and plan.routes is not None
    np.testing.assert_allclose(plan.prob, [0.5, 0.5])
    assert plan.hint.tolist() == [0, 0]
    assert plan.routes.lanes[plan.route_index, :2].tolist() == [[0, 1], [0, 2]]
    assert make("glk-cv").plan(Scene.empty(lanes=FORK), 6.0).agent.size == 0


def test_block_covariance_kernel_matches_matmul_steps():
    """The compiled rollout's 2x2-block covariance update equals M Sigma M^T + Sigma."""
    rng = np.random.default_rng(7)
    r = 166
    rb = RouteBatch.from_polylines([circle(30.0, 120, sweep=np.pi)])
    ang = rng.uniform(0.3, 1.5, r)
    rad = 30.0 + rng.normal(0, 0.5, r)
    speed = np.where(rng.random(r) < 0.2, 0.0, rng.uniform(1, 20, r))
    psi = ang + np.pi / 2 + rng.normal(0, 0.2, r)
    mu0 = np.c_[rad * np.cos(ang), rad * np.sin(ang), speed * np.cos(psi), speed * np.sin(psi)]
    idx = np.zeros(r, int)
    mean, cov = glk_rollout(mu0, rb, DT, 12, 0.3, 1.1, route_index=idx)
    mu, sig, seg = mu0, np.zeros((r, 4, 4)), None
    for t in range(12):
        mu, sig, seg = glk_step(mu, sig, rb, DT, 0.3, 1.1, seg_hint=seg, route_index=idx)
        np.testing.assert_allclose(mean[:, t], mu, atol=1e-12)
        np.testing.assert_allclose(cov[:, t], sig, rtol=1e-12, atol=1e-12)


def test_lane_snap_rollout_is_k_equal_identity():
    from glk_env.predictors.lane_snap import lane_snap_rollout

    rb = RouteBatch.from_polylines([circle(40.0, 200, sweep=np.pi)])
    mu0 = np.array([[40.5, 2.0, -0.5, 10.0]])
    mean, cov = lane_snap_rollout(mu0, rb, DT, 8, 0.2)
    on = np.hypot(mean[0, :, 0], mean[0, :, 1])
    sag = 40.0 * (1 - np.cos(np.pi / 400))  # chord sag of the 200-segment half circle
    assert np.all((on <= 40.0 + 1e-9) & (on >= 40.0 - sag - 1e-9))  # on the centre line
    big_cv, big_cov = glk_rollout(mu0, rb, DT, 8, 1e12, 0.2)
    np.testing.assert_allclose(big_cv, mean, atol=1e-6)
    np.testing.assert_allclose(big_cov, cov, rtol=1e-6, atol=1e-9)
