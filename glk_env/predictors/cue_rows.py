"""The route cues of a lane plan's (agent, route) rows in one compiled call.

`plan_cue_loglik` is what `glk_env.predictors.lane_plan` needs per scene: each row's summed
cue log-likelihood (`glk_env.predictors.route_cues`), read from the association at the
row's (agent, column) and the agent's state, the yaw rate fitted from the history. Its
reference is the numpy composition

    omega, known = yaw_rate(history, valid, window)           (least-squares heading slope)
    route_loglik(cues, routes, row_route, s[a, c], d[a, c], |v_a|, psi_a, omega_a, known_a)

(`backend="numpy"`); the compiled path gathers and fits inside the kernels, which saves the
~30 numpy calls per scene that dominated a plan of tens of agents. The two are held equal by
`tests/test_cue_rows.py`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from glk_env.geometry.association import Association
from glk_env.geometry.routes import RouteBatch
from glk_env.predictors.params import BACKENDS, check_choice
from glk_env.predictors.route_cues import (
    RouteCues,
    loglik_rows,
    route_loglik,
    yaw_rate,
    yaw_window_steps,
)
from glk_env.scene import Scene

__all__ = ["plan_cue_loglik", "yaw_rate_rows"]


@njit(cache=True, nogil=True, error_model="numpy")
def yaw_rate_rows(heading: np.ndarray, hvalid: np.ndarray, valid: np.ndarray, k: int,
                  dt: float) -> tuple[np.ndarray, np.ndarray]:
    """`yaw_rate` on the last `k` history steps (`heading`, `hvalid` `[N, H]`, `valid [N]`,
    `dt` s): per agent, with `w_j` = step j valid, `u_j = wrap(theta_j - theta_newest)`,

        omega = sum w (t - t_bar)(u - u_bar) / sum w (t - t_bar)^2,

    known when the newest step is valid, >= 2 steps are and the denominator is > 0."""
    n, h = heading.shape
    omega = np.zeros(n)
    known = np.zeros(n, np.bool_)
    two_pi = 2.0 * np.pi
    for i in range(n):
        newest = heading[i, h - 1] if hvalid[i, h - 1] else 0.0
        count = st = su = 0.0
        for j in range(k):
            col = h - k + j
            w = 1.0 if hvalid[i, col] and valid[i] else 0.0
            head = heading[i, col] if hvalid[i, col] else 0.0
            count += w
            st += w * ((j - (k - 1)) * dt)
            su += w * ((head - newest + np.pi) % two_pi - np.pi)
        safe = max(count, 1.0)
        t_bar, u_bar = st / safe, su / safe
        sxx = sxy = 0.0
        for j in range(k):
            col = h - k + j
            w = 1.0 if hvalid[i, col] and valid[i] else 0.0
            head = heading[i, col] if hvalid[i, col] else 0.0
            dt_j = (j - (k - 1)) * dt - t_bar
            sxx += w * dt_j**2
            sxy += w * dt_j * (((head - newest + np.pi) % two_pi - np.pi) - u_bar)
        last_ok = hvalid[i, h - 1] and valid[i]
        if last_ok and count >= 2 and sxx > 0:
            known[i] = True
            omega[i] = sxy / sxx
    return omega, known


@njit(cache=True, nogil=True)
def _gather_rows(row_agent: np.ndarray, row_col: np.ndarray, s: np.ndarray, d: np.ndarray,
                 velocity: np.ndarray, heading: np.ndarray, omega: np.ndarray,
                 known: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                             np.ndarray, np.ndarray]:
    """Per row: the association's `s`, `d` at (agent, column), the agent's speed |v|,
    heading, yaw rate and whether it is known."""
    q = row_agent.shape[0]
    s_, d_, v_, h_, w_ = np.empty(q), np.empty(q), np.empty(q), np.empty(q), np.empty(q)
    ok = np.empty(q, np.bool_)
    for r in range(q):
        a, c = row_agent[r], row_col[r]
        s_[r], d_[r] = s[a, c], d[a, c]
        v_[r] = math.hypot(velocity[a, 0], velocity[a, 1])
        h_[r], w_[r], ok[r] = heading[a], omega[a], known[a]
    return s_, d_, v_, h_, w_, ok


def plan_cue_loglik(
    scene: Scene, cues: RouteCues, assoc: Association, routes: RouteBatch,
    row_agent: np.ndarray, row_col: np.ndarray, row_route: np.ndarray,
    backend: str = "numba",
) -> np.ndarray:
    """`[R]` the cues' log-likelihood of each (agent `row_agent`, association column
    `row_col`, route `row_route` of `routes`) row: the agent's arc length on the route is
    its lane's (a route starts at its first lane's start), the yaw rate comes from
    `scene.history` (the past only). `backend="numpy"`: the reference composition."""
    check_choice("backend", backend, BACKENDS)
    hist = scene.history
    q = row_agent.shape[0]
    if backend == "numpy" or q == 0 or not cues.cues or routes.seg_length.shape[1] == 0:
        omega, known = yaw_rate(hist, scene.valid, cues.yaw_window_s)
        speed = np.hypot(scene.velocity[:, 0], scene.velocity[:, 1])
        return route_loglik(cues, routes, row_route, assoc.s[row_agent, row_col],
                            assoc.d[row_agent, row_col], speed[row_agent],
                            scene.heading[row_agent], omega[row_agent], known[row_agent],
                            backend=backend)
    n = scene.num_agents
    if hist is None or hist.num_steps < 2 or n == 0:
        omega, known = np.zeros(n), np.zeros(n, bool)
    else:
        omega, known = yaw_rate_rows(hist.heading, hist.valid, scene.valid,
                                     yaw_window_steps(hist.num_steps, hist.dt, cues.yaw_window_s),
                                     float(hist.dt))
    s_, d_, v_, h_, w_, ok = _gather_rows(row_agent, row_col, assoc.s, assoc.d,
                                          scene.velocity, scene.heading, omega, known)
    pk = routes.packed
    out = np.empty(q)
    tb, ta, min_window, tl, brake, tv, window, floor = cues.kernel_args()
    loglik_rows(np.ascontiguousarray(row_route, dtype=np.int64), s_, d_, v_, h_, w_, ok,
                 pk.ax, pk.ay, pk.ux, pk.uy, pk.ln, pk.s0, pk.heading, routes.cum_turn,
                 pk.lo, pk.hi, cues.weights(), tb, ta, min_window, tl, brake, tv, window,
                 floor, out)
    return out
