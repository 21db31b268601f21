"""Route probabilities from cues (issue 15 part 3) on hand-made forks.

FORK3: an approach lane (x < 0) splitting at the origin into straight on, a left and a
mirrored right quarter circle of radius 20 m. GENTLE_SHARP: a lane splitting into a gentle
(R = 80 m) and a sharp (R = 12 m) left curve.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from glk_env.geometry.lane_map import LaneMap
from glk_env.geometry.map_index import MapIndex
from glk_env.predictors import make
from glk_env.predictors.route_cues import (
    CUES,
    RouteCues,
    _robust,
    route_loglik,
    route_loglik_reference,
    yaw_rate,
)
from glk_env.scene import AgentHistory, Scene

R = 20.0


def _arc(radius: float, sign: float, n: int = 40, tail: float = 40.0) -> np.ndarray:
    """A quarter circle from the origin heading +x, turning left (sign 1) or right (-1),
    then straight on for `tail` m."""
    phi = np.linspace(0.0, np.pi / 2, n)
    arc = np.stack([radius * np.sin(phi), sign * radius * (1 - np.cos(phi))], 1)
    end = arc[-1] + np.array([0.0, sign * tail])
    return np.vstack([arc, end])


def _fork3(rot: float = 0.0, shift: tuple[float, float] = (0.0, 0.0)) -> LaneMap:
    c, s = np.cos(rot), np.sin(rot)
    m = np.array([[c, -s], [s, c]])

    def tf(p: np.ndarray) -> np.ndarray:
        return np.asarray(p, dtype=float) @ m.T + np.asarray(shift)

    lines = [np.stack([np.linspace(-60, 0, 13), np.zeros(13)], 1),
             np.stack([np.linspace(0, 60, 13), np.zeros(13)], 1), _arc(R, 1.0), _arc(R, -1.0)]
    return LaneMap.from_polylines([tf(p) for p in lines], successors=[[1, 2, 3], [], [], []])


FORK3 = _fork3()
GENTLE_SHARP = LaneMap.from_polylines(
    [np.stack([np.linspace(-60, 0, 13), np.zeros(13)], 1), _arc(80.0, 1.0, 80),
     _arc(12.0, 1.0, 30)],
    successors=[[1, 2], [], []],
)


def _scene(x: float, y: float, speed: float, heading: float, omega: float | None,
           lanes: LaneMap, rot: float = 0.0, shift: tuple[float, float] = (0.0, 0.0),
           steps: int = 11, dt: float = 0.1) -> Scene:
    """One car at (x, y) with the given speed and heading, and a history over which the
    heading turned at `omega` rad/s (None: no history). `rot`, `shift` move the whole scene."""
    c, s = np.cos(rot), np.sin(rot)
    p = np.array([c * x - s * y, s * x + c * y]) + np.asarray(shift)
    h = heading + rot
    hist = None
    if omega is not None:
        t = (np.arange(steps) - (steps - 1)) * dt
        head = h + omega * t
        back = p[None] + speed * t[:, None] * np.array([[np.cos(h), np.sin(h)]])
        hist = AgentHistory(position=back[None], velocity=speed * np.stack(
            [np.cos(head), np.sin(head)], 1)[None], heading=head[None],
            valid=np.ones((1, steps), bool), dt=dt)
    return Scene.create(p[None], speed * np.array([[np.cos(h), np.sin(h)]]),
                        heading=np.array([h]), lanes=lanes, history=hist)


def _probs(scene: Scene, **params: object) -> dict[int, float]:
    """Mode probability per last lane of the route (the branch), from ls-cv-mm's plan."""
    plan = make("ls-cv-mm", **params).plan(scene, 6.0)
    routes = plan.route_batch()
    out: dict[int, float] = {}
    for k in range(plan.agent.shape[0]):
        lanes = routes.lanes[plan.route_index[k]]
        branch = int(lanes[lanes >= 0][-1])
        out[branch] = out.get(branch, 0.0) + float(plan.prob[k])
    return out


ONLY = {c: RouteCues(cues=(c,)) for c in ("yaw", "lateral", "speed")}


def test_yawing_left_gets_the_left_route():
    # 4 m past the fork, between the straight and the left lane, yawing as the left arc asks
    scene = _scene(4.0, 0.2, 8.0, 0.1, 8.0 / R, FORK3)
    p = _probs(scene, route_cues=ONLY["yaw"])
    assert p[2] > p[1] and p[2] > p[3]
    straight = _probs(_scene(4.0, 0.2, 8.0, 0.1, 0.0, FORK3), route_cues=ONLY["yaw"])
    assert straight[1] > straight[2]
    assert _probs(scene)[2] > _probs(scene)[1]  # the defaults agree


def test_lateral_velocity_toward_a_branch():
    left = _probs(_scene(-8.0, 0.0, 8.0, 0.25, None, FORK3), route_cues=ONLY["lateral"])
    assert left[2] > left[1] > left[3]
    right = _probs(_scene(-8.0, 0.0, 8.0, -0.25, None, FORK3), route_cues=ONLY["lateral"])
    assert right[3] > right[1] > right[2]
    on = _probs(_scene(-8.0, 0.0, 8.0, 0.0, 0.0, FORK3), route_cues=RouteCues(cues=CUES))
    assert on[1] > on[2]
    assert on[2] == pytest.approx(on[3], abs=1e-12)  # mirror-symmetric: equal


def test_a_fast_car_gets_the_gentler_curve():
    fast = _probs(_scene(-10.0, 0.0, 15.0, 0.0, 0.0, GENTLE_SHARP), route_cues=ONLY["speed"])
    assert fast[1] > 0.7 and fast[1] > fast[2]
    slow = _probs(_scene(-10.0, 0.0, 2.0, 0.0, 0.0, GENTLE_SHARP), route_cues=ONLY["speed"])
    assert abs(slow[1] - slow[2]) < 0.05  # 2 m/s in a 12 m curve: 0.33 m/s^2, nearly equal
    assert fast[1] - fast[2] > slow[1] - slow[2]


@pytest.mark.parametrize("scene", [
    _scene(-8.0, 0.0, 0.0, 0.0, 0.0, FORK3),       # standstill
    _scene(-8.0, 0.0, 0.0, 0.3, None, FORK3),      # standstill, no history, angled
])
def test_standstill_reduces_to_the_equal_split(scene: Scene):
    cues, equal = _probs(scene), _probs(scene, route_model="equal")
    assert cues.keys() == equal.keys()
    for k in cues:
        assert cues[k] == pytest.approx(equal[k], abs=1e-12)


def test_no_history_and_a_single_route_stay_finite():
    scene = _scene(-8.0, 0.0, 8.0, 0.0, None, FORK3)  # no yaw rate: the yaw cue is off
    every = RouteCues(cues=CUES)
    no_yaw = _probs(scene, route_cues=RouteCues(cues=("lateral", "speed")))
    assert _probs(scene, route_cues=every) == pytest.approx(no_yaw, abs=1e-12)
    assert _probs(scene) == pytest.approx(_probs(scene, route_model="equal"), abs=1e-12)
    single = LaneMap.from_polylines([np.stack([np.linspace(-60, 60, 25), np.zeros(25)], 1)])
    p = make("glk-cv-mm").predict(_scene(-8.0, 0.3, 8.0, 0.2, 0.5, single), 6.0, 0.1)
    assert p.prob[0].tolist() == [1.0] and np.all(np.isfinite(p.mean))


def test_unimodal_models_take_the_most_probable_route():
    # nearer the straight lane (the best association) but yawing as the left arc asks
    scene = _scene(4.0, 0.05, 8.0, 0.05, 8.0 / R, FORK3)
    for model in ("ls-cv", "glk-cv", "ls-idm", "glk-idm"):
        plan = make(model).plan(scene, 6.0)
        lanes = plan.route_batch().lanes[plan.route_index[0]]
        assert plan.prob.tolist() == [1.0]
        assert int(lanes[lanes >= 0][-1]) == 2, model  # the left arc
        old = make(model, route_model="equal").plan(scene, 6.0)
        assert int(old.route_batch().lanes[old.route_index[0], 0]) == 1  # the straight lane
    mm = make("ls-cv-mm").predict(scene, 6.0, 0.1)
    one = make("ls-cv").predict(scene, 6.0, 0.1)
    np.testing.assert_allclose(one.mean[0, 0], mm.mean[0, int(np.argmax(mm.prob[0]))])


def test_modes_are_ordered_most_probable_first():
    plan = make("ls-cv-mm", route_cues=ONLY["lateral"]).plan(
        _scene(-8.0, 0.0, 8.0, 0.25, None, FORK3), 6.0)
    assert plan.mode.tolist() == [0, 1, 2]
    assert np.all(np.diff(plan.prob) <= 0)


def _in_vertex_wedge(p: np.ndarray, lanes: LaneMap, tol: float = 1e-9) -> bool:
    """Whether some lane's nearest point to `p` is one of its interior vertices."""
    for k in range(lanes.num_lanes):
        line = lanes.centerline(k)
        a, b = line[:-1], line[1:]
        u = b - a
        t = np.clip(np.einsum("ij,ij->i", p - a, u) / np.einsum("ij,ij->i", u, u), 0.0, 1.0)
        foot = a + t[:, None] * u
        dist = np.hypot(*(p - foot).T)
        near = dist <= dist.min() + tol
        interior = np.linalg.norm(foot[near][:, None] - line[1:-1][None], axis=2) <= tol
        if interior.any():
            return True
    return False


@settings(max_examples=40, deadline=None)
@given(x=st.floats(-30.0, 10.0), y=st.floats(-1.5, 1.5), speed=st.floats(0.0, 20.0),
       heading=st.floats(-0.4, 0.4), omega=st.one_of(st.none(), st.floats(-0.8, 0.8)),
       rot=st.floats(-np.pi, np.pi), dx=st.floats(-500, 500), dy=st.floats(-500, 500))
def test_probabilities_sum_to_one_and_are_invariant(x, y, speed, heading, omega, rot, dx, dy):
    # At x = 0 exactly the car projects onto the fork joint, where each route's polyline
    # kinks: a tie between two segments that rounding of the moved coordinates decides
    # (lateral cue off by ~2e-5). Any x off the joint by 1e-9 m is invariant to 1e-15.
    assume(abs(x) > 1e-6)
    # Likewise in the outer wedge of a lane's interior vertex: there every point's arc length
    # is the vertex's, so the speed cue's curvature windows (s + k * 2.5 m) can end exactly
    # on later vertices of the arcs, where `locate` is decided by rounding (seen at
    # x = 1.6875, y = -1, speed 6). Association's own wedge tie is fixed and tested
    # (test_association_kernel); this one is left out here.
    assume(not _in_vertex_wedge(np.array([x, y]), FORK3))
    every = RouteCues(cues=CUES)
    base = make("ls-cv-mm", route_cues=every).plan(
        _scene(x, y, speed, heading, omega, FORK3), 6.0)
    moved = make("ls-cv-mm", route_cues=every).plan(
        _scene(x, y, speed, heading, omega, _fork3(rot, (dx, dy)), rot, (dx, dy)), 6.0)
    if base.agent.size == 0:
        return
    assert np.all(base.prob >= 0) and base.prob.sum() == pytest.approx(1.0, abs=1e-12)
    lanes_b = base.route_batch().lanes[base.route_index].tolist()
    lanes_m = moved.route_batch().lanes[moved.route_index].tolist()
    pb = dict(zip(map(tuple, lanes_b), base.prob.tolist(), strict=True))
    pm = dict(zip(map(tuple, lanes_m), moved.prob.tolist(), strict=True))
    assert pb.keys() == pm.keys()
    for k in pb:
        assert pb[k] == pytest.approx(pm[k], abs=1e-6)


@settings(max_examples=40, deadline=None)
@given(s0=st.lists(st.floats(-70.0, 80.0), min_size=1, max_size=6), data=st.data())
def test_kernel_equals_the_numpy_reference(s0, data):
    index = MapIndex.of(FORK3, None)
    routes, _, _, row = index.routes.table_rows(np.array([0]), np.array([150.0]), 3)
    q = len(s0)
    rows = np.array(data.draw(st.lists(st.sampled_from(row.tolist()), min_size=q, max_size=q)))
    floats = st.lists(st.floats(-1.0, 1.0), min_size=q, max_size=q)
    d, heading, omega = (np.array(data.draw(floats)) for _ in range(3))
    speed = np.array(data.draw(st.lists(st.floats(0.0, 25.0), min_size=q, max_size=q)))
    known = np.array(data.draw(st.lists(st.booleans(), min_size=q, max_size=q)))
    for cues in (RouteCues(cues=CUES), RouteCues(cues=CUES, floor=0.0, yaw_lookahead_s=1.0),
                 ONLY["speed"]):
        args = (cues, routes, rows, np.array(s0), d, speed, heading, omega, known)
        fast = route_loglik(*args)
        np.testing.assert_allclose(fast, route_loglik_reference(*args), rtol=1e-12,
                                   atol=1e-12)
        # the numpy composition of the row kernels: the same formulas, but LLVM may fuse a
        # multiply-add that numpy rounds twice (seen: 2e-16 apart), so not bit for bit
        np.testing.assert_allclose(fast, route_loglik(*args, backend="numpy"), rtol=1e-12,
                                   atol=1e-15)
        assert np.all(np.isfinite(fast)) and np.all(fast <= 1e-12)


def test_yaw_rate_is_the_least_squares_slope():
    t = (np.arange(11) - 10) * 0.1
    head = np.stack([3.0 + 0.4 * t, -0.2 * t]) % (2 * np.pi)  # the first wraps past pi
    hist = AgentHistory(position=np.zeros((2, 11, 2)), velocity=np.zeros((2, 11, 2)),
                        heading=head, valid=np.ones((2, 11), bool), dt=0.1)
    omega, known = yaw_rate(hist, np.ones(2, bool), 0.5)
    np.testing.assert_allclose(omega, [0.4, -0.2], atol=1e-12)
    assert known.tolist() == [True, True]
    hist.valid[1, -1] = False  # the newest step missing: unknown
    omega, known = yaw_rate(hist, np.ones(2, bool), 0.5)
    assert known.tolist() == [True, False] and omega[1] == 0.0
    omega, known = yaw_rate(None, np.ones(3, bool), 0.5)
    assert known.tolist() == [False] * 3 and omega.tolist() == [0.0] * 3


def test_robust_likelihood_closed_form():
    z2 = np.array([0.0, 1.0, 4.0, 1e6])
    np.testing.assert_allclose(_robust(z2, 0.0), -0.5 * z2)
    np.testing.assert_allclose(_robust(z2, 0.2), np.log(0.2 + 0.8 * np.exp(-0.5 * z2)))
    assert _robust(z2, 0.2)[-1] == pytest.approx(np.log(0.2))  # bounded below
    np.testing.assert_array_equal(_robust(z2, 1.0), 0.0)


def test_bad_parameters_name_themselves():
    with pytest.raises(ValueError, match="route_model"):
        make("ls-cv-mm", route_model="straightest")
    with pytest.raises(ValueError, match=r"route_cues\.cues"):
        RouteCues(cues=("yaw", "blinker"))
    with pytest.raises(ValueError, match=r"route_cues\.yaw_scale"):
        RouteCues(yaw_scale=0.0)
    with pytest.raises(ValueError, match=r"route_cues\.floor"):
        RouteCues(floor=1.5)
    with pytest.raises(ValueError, match="route_cues must be"):
        make("glk-cv", route_cues={"yaw_scale": 1.0})
    assert RouteCues(cues="speed,yaw").cues == ("yaw", "speed")
