"""Compiled rollouts (numba): one kernel per model family, the numpy references as the spec.

| family | kernel | numpy reference |
|---|---|---|
| cv | `cv_rows` | `glk_env.predictors.cv.cv_moments` (closed form) |
| cv-turn | `turn_rows` | `glk_env.predictors.curvature.turn_moments` |
| glk-cv, ls-cv, -mm | `blend_rows` | `glk_env.predictors.blend.blend_rollout_reference` |
| ls-idm, glk-idm | `idm_rows` | `glk_env.predictors.interactive.idm_rollout_reference` |

Every kernel loops over rows and steps and writes mean `[Q, T, 4]` and covariance
`[Q, T, 4, 4]` straight into the output rows `out_row [R]` (a Prediction's `[N, M, T, ...]`
buffers reshaped to `[N M, T, ...]`). The blend kernels are row-outer (rows are independent;
`parallel=True` splits rows over threads); the IDM kernel is time-outer, because a row's speed
at step t depends on its leader's row at step t.

The covariance is kept as its 10 unique entries (order 00 01 02 03 11 12 13 22 23 33) and
updated on 2x2 blocks: with M = [[P, R], [0, Q]] (eq. nabla and A have a zero lower-left
block), M Sigma M^T = [[X P^T + Y R^T, Y Q^T], [., Q S22 Q^T]], X = P S11 + R S12^T,
Y = P S12 + R S22.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from glk_env.geometry.kernels import TIE_TOLERANCE_M2, locate, place, project_point

__all__ = ["LOCATE_WALK", "STANDSTILL_SPEED", "blend_rows", "cv_rows", "idm_rows", "turn_rows"]

STANDSTILL_SPEED = 1e-6  # m/s, below it grad_g uses the lane direction for v / |v|
LOCATE_WALK = 16  # segments walked to find s_t before a full search of the route
_V0_FLOOR = 0.1  # m/s, as glk_env.predictors.idm.V0_FLOOR
_AB_FLOOR = 1e-6  # floor of a_max b, as glk_env.predictors.idm.desired_gap


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _cov_step(sig: tuple, m: tuple, q: tuple) -> tuple:  # type: ignore[type-arg]
    """M Sigma M^T + diag(q) on the 10 unique entries `sig` of Sigma (a tuple: scalars stay
    in registers). `m` = (P, R, Q) row-major 2x2 blocks of M = [[P, R], [0, Q]]."""
    p00, p01, p10, p11, r00, r01, r10, r11, q00, q01, q10, q11 = m
    s00, s01, s02, s03, s11, s12, s13, s22, s23, s33 = sig
    # X = P S11 + R S12^T, Y = P S12 + R S22
    x00 = p00 * s00 + p01 * s01 + r00 * s02 + r01 * s03
    x01 = p00 * s01 + p01 * s11 + r00 * s12 + r01 * s13
    x10 = p10 * s00 + p11 * s01 + r10 * s02 + r11 * s03
    x11 = p10 * s01 + p11 * s11 + r10 * s12 + r11 * s13
    y00 = p00 * s02 + p01 * s12 + r00 * s22 + r01 * s23
    y01 = p00 * s03 + p01 * s13 + r00 * s23 + r01 * s33
    y10 = p10 * s02 + p11 * s12 + r10 * s22 + r11 * s23
    y11 = p10 * s03 + p11 * s13 + r10 * s23 + r11 * s33
    # Z = Q S22
    z00 = q00 * s22 + q01 * s23
    z01 = q00 * s23 + q01 * s33
    z10 = q10 * s22 + q11 * s23
    z11 = q10 * s23 + q11 * s33
    return (
        x00 * p00 + x01 * p01 + y00 * r00 + y01 * r01 + q[0],  # X P^T + Y R^T
        x00 * p10 + x01 * p11 + y00 * r10 + y01 * r11,
        y00 * q00 + y01 * q01,  # Y Q^T
        y00 * q10 + y01 * q11,
        x10 * p10 + x11 * p11 + y10 * r10 + y11 * r11 + q[1],
        y10 * q00 + y11 * q01,
        y10 * q10 + y11 * q11,
        z00 * q00 + z01 * q01 + q[2],  # Q S22 Q^T
        z00 * q10 + z01 * q11,
        z10 * q10 + z11 * q11 + q[3],
    )


_ZERO_SIGMA = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@njit(cache=True, nogil=True, inline="always")
def _write(
    out_mean: np.ndarray, out_cov: np.ndarray, o: int, t: int,
    x: float, y: float, vx: float, vy: float, sig: tuple,  # type: ignore[type-arg]
) -> None:
    """Mean and the full symmetric 4x4 covariance of output row `o`, step `t`."""
    s00, s01, s02, s03, s11, s12, s13, s22, s23, s33 = sig
    out_mean[o, t, 0] = x
    out_mean[o, t, 1] = y
    out_mean[o, t, 2] = vx
    out_mean[o, t, 3] = vy
    c = out_cov
    c[o, t, 0, 0], c[o, t, 0, 1], c[o, t, 0, 2], c[o, t, 0, 3] = s00, s01, s02, s03
    c[o, t, 1, 0], c[o, t, 1, 1], c[o, t, 1, 2], c[o, t, 1, 3] = s01, s11, s12, s13
    c[o, t, 2, 0], c[o, t, 2, 1], c[o, t, 2, 2], c[o, t, 2, 3] = s02, s12, s22, s23
    c[o, t, 3, 0], c[o, t, 3, 1], c[o, t, 3, 2], c[o, t, 3, 3] = s03, s13, s23, s33


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _blend_matrix(
    c: float, s: float, vx: float, vy: float, speed: float, dt: float, k: tuple  # type: ignore[type-arg]
) -> tuple:  # type: ignore[type-arg]
    """M = (I - K) A + K grad_g (eq. nabla) as its (P, R, Q) blocks, K = diag(k [4]).

    grad_g = [[c^2, s c, dt c ex, dt c ey], [s c, s^2, dt s ex, dt s ey],
              [0, 0, c ex, c ey], [0, 0, s ex, s ey]],  (ex, ey) = v / |v|
    ((c, s) = the lane direction at standstill)."""
    if speed > STANDSTILL_SPEED:
        ex, ey = vx / speed, vy / speed
    else:
        ex, ey = c, s
    a0, a1, a2, a3 = 1.0 - k[0], 1.0 - k[1], 1.0 - k[2], 1.0 - k[3]
    return (
        a0 + k[0] * (c * c), k[0] * (s * c), k[1] * (s * c), a1 + k[1] * (s * s),
        a0 * dt + k[0] * (dt * (c * ex)), k[0] * (dt * (c * ey)),
        k[1] * (dt * (s * ex)), a1 * dt + k[1] * (dt * (s * ey)),
        a2 + k[2] * (c * ex), k[2] * (c * ey), k[3] * (s * ex), a3 + k[3] * (s * ey),
    )


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _blend_finish(
    x: float, y: float, vx: float, vy: float, s: float, fp: int,
    ax: np.ndarray, ay: np.ndarray, ux: np.ndarray, uy: np.ndarray, ln: np.ndarray,
    s0: np.ndarray, lo: int, hi: int, dt: float,
    k: tuple, q: tuple, sig: tuple,  # type: ignore[type-arg]
) -> tuple:  # type: ignore[type-arg]
    """One blend step (Theorem 1) after the projection `(s, fp)` of `(x, y)`:
    `(mu_t (4 numbers), segment of s_t, Sigma_t (10 numbers))`; gain `k`, noise `q` 4-tuples.
    (The segment arrays come one by one: unpacking a tuple of arrays costs reference counts
    in every step.)"""
    speed = np.sqrt(vx * vx + vy * vy)  # |v|
    st = s + speed * dt  # s_t = s_{t-1} + |v| dt
    fl = locate(st, s0, ln, lo, hi, fp, LOCATE_WALK)
    gx, gy, tx, ty = place(st, fl, ax, ay, ux, uy, s0)  # g = [T(s_t, 0), |v| u(s_t)]
    gvx, gvy = tx * speed, ty * speed
    cx, cy = vx * dt + x, vy * dt + y  # A mu
    # mu_t = (I - K) A mu + K g(mu) = A mu + K (g - A mu)
    nx = cx + k[0] * (gx - cx)
    ny = cy + k[1] * (gy - cy)
    nvx = vx + k[2] * (gvx - vx)
    nvy = vy + k[3] * (gvy - vy)
    # Sigma_t = M Sigma_{t-1} M^T + Sigma, theta_l at the projection point
    sig = _cov_step(sig, _blend_matrix(ux[fp], uy[fp], vx, vy, speed, dt, k), q)
    return nx, ny, nvx, nvy, fl, sig


@njit(cache=True, nogil=True, inline="always")
def _row4(a: np.ndarray, i: int) -> tuple[float, float, float, float]:
    return a[i, 0], a[i, 1], a[i, 2], a[i, 3]


@njit(cache=True, nogil=True)  # not inlined: parfors cannot analyse its tuple arithmetic
def _blend_row(
    i: int, mu0: np.ndarray, geo: tuple, lo: np.ndarray, hi: np.ndarray,  # type: ignore[type-arg]
    hint: np.ndarray, first_window: int, window: int, dt: float, steps: int,
    gain: np.ndarray, noise: np.ndarray, out_mean: np.ndarray, out_cov: np.ndarray,
    out_row: np.ndarray,
) -> None:
    """T blend steps of row i from Sigma_0 = 0."""
    ax, ay, ux, uy, ln, s0 = geo
    x, y, vx, vy = _row4(mu0, i)
    k, q = _row4(gain, i), _row4(noise, i)
    sig = _ZERO_SIGMA
    f, win, o = hint[i], first_window, out_row[i]
    for t in range(steps):
        # (s_{t-1}, d) = PROJECT(p_{t-1}, route)
        s, _, fp, _ = project_point(
            x, y, ax, ay, ux, uy, ln, s0, lo[i], hi[i], f, win, TIE_TOLERANCE_M2
        )
        win = window
        x, y, vx, vy, f, sig = _blend_finish(
            x, y, vx, vy, s, fp, ax, ay, ux, uy, ln, s0, lo[i], hi[i], dt, k, q, sig
        )
        _write(out_mean, out_cov, o, t, x, y, vx, vy, sig)


@njit(cache=True, nogil=True)
def _blend_serial(mu0, geo, lo, hi, hint, first_window, window, dt, steps, gain, noise,  # type: ignore[no-untyped-def]
                  out_mean, out_cov, out_row):
    for i in range(mu0.shape[0]):
        _blend_row(i, mu0, geo, lo, hi, hint, first_window, window, dt, steps, gain, noise,
                   out_mean, out_cov, out_row)


@njit(cache=True, nogil=True, parallel=True)
def _blend_parallel(mu0, geo, lo, hi, hint, first_window, window, dt, steps, gain, noise,  # type: ignore[no-untyped-def]
                    out_mean, out_cov, out_row):
    for i in prange(mu0.shape[0]):
        _blend_row(i, mu0, geo, lo, hi, hint, first_window, window, dt, steps, gain, noise,
                   out_mean, out_cov, out_row)


def blend_rows(
    mu0: np.ndarray, geo: tuple[np.ndarray, ...], lo: np.ndarray, hi: np.ndarray,
    hint: np.ndarray, first_window: int, window: int, dt: float, steps: int,
    gain: np.ndarray, noise: np.ndarray, out_mean: np.ndarray, out_cov: np.ndarray,
    out_row: np.ndarray, parallel: bool,
) -> None:
    """The blend (Theorem 1; K = I: lane snapping) of rows `mu0 [R, 4]` on flat segment
    ranges `lo .. hi [R]` of `geo = (ax, ay, ux, uy, ln, s0)` from flat hints `[R]`
    (`first_window < 0`: full search at the first step), gain / noise `[R, 4]`, into
    `out_mean [Q, T, 4]`, `out_cov [Q, T, 4, 4]` at rows `out_row [R]`."""
    run = _blend_parallel if parallel else _blend_serial
    run(mu0, geo, lo, hi, hint, first_window, window, dt, steps, gain, noise,
        out_mean, out_cov, out_row)


@njit(cache=True, nogil=True, error_model="numpy")
def cv_rows(
    mu0: np.ndarray, dt: float, steps: int, noise: np.ndarray,
    out_mean: np.ndarray, out_cov: np.ndarray, out_row: np.ndarray,
) -> None:
    """CV (eq. cv_model) in closed form for rows `mu0 [R, 4]`, noise `[R, 4]`, Sigma_0 = 0:
    mu_t = A^t mu_0;  P_t = t q_p + dt^2 q_v (t-1) t (2t-1) / 6,  C_t = dt q_v t (t-1) / 2,
    V_t = t q_v (per axis; see `cv_moments`)."""
    for i in range(mu0.shape[0]):
        o = out_row[i]
        q = noise[i]
        for j in range(steps):
            t = j + 1.0
            x = mu0[i, 0] + (dt * t) * mu0[i, 2]
            y = mu0[i, 1] + (dt * t) * mu0[i, 3]
            tri = (t - 1) * t * (2 * t - 1) / 6.0
            px = t * q[0] + dt * dt * q[2] * tri
            py = t * q[1] + dt * dt * q[3] * tri
            cx = dt * q[2] * (t * (t - 1) / 2.0)
            cy = dt * q[3] * (t * (t - 1) / 2.0)
            sig = (px, 0.0, cx, 0.0, py, 0.0, cy, t * q[2], 0.0, t * q[3])
            _write(out_mean, out_cov, o, j, x, y, mu0[i, 2], mu0[i, 3], sig)


@njit(cache=True, nogil=True)
def turn_rows(
    mu0: np.ndarray, dtheta: np.ndarray, decay: float, dt: float, steps: int,
    noise: np.ndarray, out_mean: np.ndarray, out_cov: np.ndarray, out_row: np.ndarray,
) -> None:
    """cv-turn for rows `mu0 [R, 4]`, yaw increments `dtheta [R]` rad: per step
    delta = d^i dtheta, F = [[I, dt I], [0, Rot(delta)]], mu = F mu,
    Sigma = F Sigma F^T + Sigma_cv (see `turn_moments`)."""
    for r in range(mu0.shape[0]):
        x, y, vx, vy = _row4(mu0, r)
        q = _row4(noise, r)
        sig = _ZERO_SIGMA
        for i in range(steps):
            delta = (decay**i) * dtheta[r]  # theta_{t+i+1} = theta_{t+i} + d^i dtheta
            c, s = np.cos(delta), np.sin(delta)
            x, y = x + dt * vx, y + dt * vy
            vx, vy = c * vx - s * vy, s * vx + c * vy
            sig = _cov_step(sig, (1.0, 0.0, 0.0, 1.0, dt, 0.0, 0.0, dt, c, -s, s, c), q)
            _write(out_mean, out_cov, out_row[r], i, x, y, vx, vy, sig)


@njit(cache=True, nogil=True, error_model="numpy")
def _idm_acceleration(
    v: float, gap: float, v_lead: float, th: np.ndarray, min_gap: float, max_decel: float,
    clip_desired_gap: bool,
) -> float:
    """eq. IDM_a / IDM_s with the floors of `glk_env.predictors.idm.idm_acceleration`;
    `th` = (v0, s0, s1, T, a_max, b); `max(0, s*)` where `clip_desired_gap`."""
    v = max(v, 0.0)
    v_lead = max(v_lead, 0.0)
    s = max(gap, min_gap)
    v0 = max(th[0], _V0_FLOOR)
    # s* = s0 + s1 sqrt(v/v0) + v T + v (v - v_lead) / (2 sqrt(a_max b))
    s_star = th[1] + th[2] * np.sqrt(v / v0) + v * (
        th[3] + (v - v_lead) / (2.0 * np.sqrt(max(th[4] * th[5], _AB_FLOOR)))
    )
    if clip_desired_gap:
        s_star = max(s_star, 0.0)
    ratio = v / v0
    ratio2 = ratio * ratio
    a = th[4] * (1.0 - ratio2 * ratio2 - (s_star / s) ** 2)  # a_max [1 - (v/v0)^4 - (s*/s)^2]
    return max(a, -max_decel)


# inlined into the step loop: as a call it paid a reference count per array argument per step
@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _idm_rescale(
    mu: np.ndarray, use: np.ndarray, progress: np.ndarray, direction: np.ndarray,
    gap0: np.ndarray, lead_row: np.ndarray, lead_speed: np.ndarray, theta: np.ndarray,
    t: int, dt: float, min_gap: float, max_decel: float, clip_desired_gap: bool,
    v: np.ndarray,
) -> None:
    """Rescale the velocity of the IDM rows of `mu [R, 4]` to v_{t+1} = max(v + a dt, 0)."""
    for i in range(mu.shape[0]):
        v[i] = np.hypot(mu[i, 2], mu[i, 3])  # every row's v_t before any is rescaled
    for i in range(mu.shape[0]):
        if use[i]:  # (no `continue`: see CONTRIBUTING, compiled kernels)
            j = lead_row[i]
            # gap(t) = gap_0 + p_l(t) - p_r(t); v_l(t) from the leader's own row
            lead_progress = progress[j] if j >= 0 else lead_speed[i] * (t * dt)
            v_lead = v[j] if j >= 0 else lead_speed[i]
            gap = gap0[i] + lead_progress - progress[i]
            a = _idm_acceleration(v[i], gap, v_lead, theta[i], min_gap, max_decel,
                                  clip_desired_gap)
            v_next = max(v[i] + a * dt, 0.0)  # v_{t+1} = v_t + a dt, no reversing
            if v[i] > STANDSTILL_SPEED:
                scale = v_next / v[i]
                mu[i, 2] *= scale
                mu[i, 3] *= scale
            else:  # stopped: along the route
                mu[i, 2] = direction[i, 0] * v_next
                mu[i, 3] = direction[i, 1] * v_next


@njit(cache=True, nogil=True)
def idm_rows(
    mu0: np.ndarray, geo: tuple, lo: np.ndarray, hi: np.ndarray,  # type: ignore[type-arg]
    hint: np.ndarray, first_window: int, window: int, dt: float, steps: int,
    gain: np.ndarray, noise: np.ndarray, theta: np.ndarray, use: np.ndarray,
    gap0: np.ndarray, lead_row: np.ndarray, lead_speed: np.ndarray,
    min_gap: float, max_decel: float, clip_desired_gap: bool,
    out_mean: np.ndarray, out_cov: np.ndarray, out_row: np.ndarray,
) -> None:
    """The IDM rollout (`idm_rollout_reference`), time-outer: at each step every row is
    projected (its progress p_r(t) and lane direction), the IDM rows' speeds are rescaled
    toward their leaders' rows at the same step, then every row finishes its blend step."""
    ax, ay, ux, uy, ln, s0 = geo
    r = mu0.shape[0]
    mu = mu0.copy()
    sig = np.zeros((r, 10))
    f, fp = np.empty(r, np.int64), np.empty(r, np.int64)
    s_start, s_proj, progress = np.empty(r), np.empty(r), np.zeros(r)
    direction, v = np.empty((r, 2)), np.empty(r)
    for i in range(r):  # s_r(0) and the lane direction at the start
        s_start[i], _, f[i], _ = project_point(mu[i, 0], mu[i, 1], ax, ay, ux, uy, ln, s0,
                                              lo[i], hi[i], hint[i], first_window,
                                              TIE_TOLERANCE_M2)
        direction[i, 0], direction[i, 1] = ux[f[i]], uy[f[i]]
    any_idm = use.any()
    for t in range(steps):
        for i in range(r):
            s_proj[i], _, fp[i], _ = project_point(mu[i, 0], mu[i, 1], ax, ay, ux, uy, ln, s0,
                                                  lo[i], hi[i], f[i], window,
                                                  TIE_TOLERANCE_M2)
            if t > 0:
                progress[i] = s_proj[i] - s_start[i]  # p_r(t) = s_r(t) - s_r(0)
                direction[i, 0], direction[i, 1] = ux[fp[i]], uy[fp[i]]
        if any_idm:
            _idm_rescale(mu, use, progress, direction, gap0, lead_row, lead_speed, theta,
                         t, dt, min_gap, max_decel, clip_desired_gap, v)
        for i in range(r):
            sg = (sig[i, 0], sig[i, 1], sig[i, 2], sig[i, 3], sig[i, 4], sig[i, 5], sig[i, 6],
                  sig[i, 7], sig[i, 8], sig[i, 9])
            x, y, vx, vy, f[i], sg = _blend_finish(
                mu[i, 0], mu[i, 1], mu[i, 2], mu[i, 3], s_proj[i], fp[i], ax, ay, ux, uy, ln,
                s0, lo[i], hi[i], dt, _row4(gain, i), _row4(noise, i), sg,
            )
            mu[i, 0], mu[i, 1], mu[i, 2], mu[i, 3] = x, y, vx, vy
            for j in range(10):
                sig[i, j] = sg[j]
            _write(out_mean, out_cov, out_row[i], t, x, y, vx, vy, sg)
