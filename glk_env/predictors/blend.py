"""The GLK blend: Theorem 1 / Algorithm 1, the numpy reference and the compiled dispatch.

The reference (readable numpy, one step at a time, the equations beside the code):

- `lane_snap_step`: the lane-snapping map g of eq. ls-cv on the true (curved, piecewise
  linear) route: project, advance s by |v| dt, place the car at d = 0 with speed |v| along
  the route tangent there.
- `glk_jacobian`: grad_g of eq. nabla (the lane approximated locally by a line of slope
  theta_l at the projection point), exactly as printed.
- `blend_step` / `glk_step`: one step of Theorem 1,
      mu_t    = (I - K) A mu_{t-1} + K g(mu_{t-1})
      Sigma_t = M Sigma_{t-1} M^T + Sigma,   M = (I - K) A + K grad_g(mu_{t-1})
  with per-component K_ii = s_cv^2 / (s_cv^2 + s_ls^2),
  Sigma_ii = s_cv^2 s_ls^2 / (s_cv^2 + s_ls^2) (K = I: lane snapping, eq. ls-cv).
- `blend_rollout_reference`: T steps from Sigma_0 = 0.

`blend_rollout` / `glk_rollout` run the compiled kernel
(`glk_env.predictors.rollout_kernels.blend_rows`, the same numbers to ~1e-12) or, with
`backend="numpy"`, the reference.

Standstill convention: eq. nabla divides by |v|. Where |v| <= `STANDSTILL_SPEED` the unit
vector v / |v| is replaced by the lane direction (cos theta_l, sin theta_l): the derivative of
|v| is taken along the lane, so a stopped car's velocity uncertainty feeds along the lane.

Projection: the windowed search around the previous step's segment
(`glk_env.geometry.kernels`): O(window) per step, not O(K).
"""

from __future__ import annotations

import numpy as np

from glk_env.geometry.routes import (
    DEFAULT_WINDOW,
    RouteBatch,
    _rows,
    frenet_to_cartesian,
    project_on_routes,
)
from glk_env.predictors.cv import DEFAULT_SIGMA_CV2, as_variances, cv_transition
from glk_env.predictors.params import BACKENDS
from glk_env.predictors.rollout_kernels import LOCATE_WALK, STANDSTILL_SPEED, blend_rows

__all__ = [
    "BACKENDS",
    "DEFAULT_SIGMA_LS2",
    "PARALLEL_MIN_ROW_STEPS",
    "STANDSTILL_SPEED",
    "blend_rollout",
    "blend_rollout_reference",
    "blend_step",
    "glk_gain",
    "glk_jacobian",
    "glk_rollout",
    "glk_step",
    "lane_snap_step",
]

DEFAULT_SIGMA_LS2 = 1.8  # per step; with sigma_cv2 = 0.2: K = 0.1
# row-steps from which the compiled blend splits rows over numba's threads (below, thread
# start-up costs more than it saves)
PARALLEL_MIN_ROW_STEPS = 100_000


def glk_gain(
    sigma_cv2: float | np.ndarray, sigma_ls2: float | np.ndarray, rows: int
) -> tuple[np.ndarray, np.ndarray]:
    """Theorem 1's diagonal K and Sigma as `[R, 4]` from per-step variances.

    K_ii = s_cv^2 / (s_cv^2 + s_ls^2),  Sigma_ii = s_cv^2 s_ls^2 / (s_cv^2 + s_ls^2).
    """
    cv = as_variances(sigma_cv2, rows, "sigma_cv2")
    ls = as_variances(sigma_ls2, rows, "sigma_ls2")
    total = cv + ls
    return cv / total, cv * ls / total


def _velocity_direction(
    vx: np.ndarray, vy: np.ndarray, speed: np.ndarray, c: np.ndarray, s: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """e = v / |v| of eq. nabla, `[R]` each; the lane direction (c, s) at standstill
    (|v| <= STANDSTILL_SPEED), where v / |v| is undefined."""
    moving = speed > STANDSTILL_SPEED
    inv = 1.0 / np.where(moving, speed, 1.0)
    return np.where(moving, vx * inv, c), np.where(moving, vy * inv, s)


def _jacobian_cs(
    c: np.ndarray,
    s: np.ndarray,
    velocity: np.ndarray,
    dt: float,
    out: np.ndarray,
    speed: np.ndarray | None = None,
) -> np.ndarray:
    """eq. nabla from cos/sin of theta_l; `out [R, 4, 4]` must be zero in rows 2-3, cols 0-1."""
    vx, vy = velocity[:, 0], velocity[:, 1]
    if speed is None:
        speed = np.hypot(vx, vy)
    ex, ey = _velocity_direction(vx, vy, speed, c, s)
    j = out
    j[:, 0, 0] = c * c
    j[:, 0, 1] = s * c
    j[:, 1, 0] = j[:, 0, 1]
    j[:, 1, 1] = s * s
    j[:, 2, 2] = c * ex
    j[:, 2, 3] = c * ey
    j[:, 3, 2] = s * ex
    j[:, 3, 3] = s * ey
    np.multiply(j[:, 2:, 2:], dt, out=j[:, :2, 2:])
    return j


def glk_jacobian(theta_l: np.ndarray, velocity: np.ndarray, dt: float) -> np.ndarray:
    """grad_g of eq. nabla, `[R, 4, 4]`, at lane headings `theta_l [R]` rad, velocity `[R, 2]`.

        [[c^2, s c, dt c ex, dt c ey],
         [s c, s^2, dt s ex, dt s ey],
         [0,   0,   c ex,    c ey   ],
         [0,   0,   s ex,    s ey   ]]
    with c = cos theta_l, s = sin theta_l, (ex, ey) = v / |v| = (cos(theta_l + theta_v),
    sin(theta_l + theta_v)); at standstill (|v| <= STANDSTILL_SPEED) (ex, ey) = (c, s).
    """
    th = np.asarray(theta_l, dtype=np.float64).reshape(-1)
    v = np.asarray(velocity, dtype=np.float64).reshape(th.shape[0], 2)
    return _jacobian_cs(np.cos(th), np.sin(th), v, dt, np.zeros((th.shape[0], 4, 4)))


def lane_snap_step(
    mu: np.ndarray,
    routes: RouteBatch,
    dt: float,
    seg_hint: np.ndarray | None = None,
    window: int = DEFAULT_WINDOW,
    route_index: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The lane-snapping map g (eq. ls-cv) for states `mu [R, 4]` on their routes.

        (s, d) = PROJECT(p, route);  s' = s + |v| dt
        g = [T_xy(s', 0), |v| (cos theta(s'), sin theta(s'))]

    Args:
        seg_hint: `[R]` route segment near the state (e.g. the previous step's) or None.
        route_index: `[R]` route row per state when routes are shared (default: row i).

    Returns `(g [R, 4], theta_l [R] rad at the projection point, seg [R])`, where `seg` is the
    route segment holding s' (the hint for the next step).
    """
    mu = np.asarray(mu, dtype=np.float64)
    if mu.shape[0] and routes.seg_length.shape[1] == 0:
        raise ValueError("routes have no segment; build them from lanes with >= 2 vertices")
    proj = project_on_routes(routes, mu[:, 0:2], seg_hint, window, route_index)  # (s, d)
    speed = np.sqrt(mu[:, 2] * mu[:, 2] + mu[:, 3] * mu[:, 3])  # |v|
    s_next = proj.s + speed * dt  # s' = s + |v| dt
    xy, _, seg = frenet_to_cartesian(  # T_(s,d)->(x,y)(s', 0)
        routes, s_next, None, proj.seg, LOCATE_WALK, route_index
    )
    rows = np.arange(mu.shape[0]) if route_index is None else np.asarray(route_index)
    tangent = routes.seg_dir[rows, seg]  # (cos, sin) theta(s')
    g = np.empty_like(mu)
    g[:, 0:2] = xy
    g[:, 2:4] = speed[:, None] * tangent  # |v| along the tangent at s'
    return g, proj.heading, seg


def blend_step(
    mu: np.ndarray,
    sigma: np.ndarray,
    routes: RouteBatch,
    dt: float,
    gain: np.ndarray,
    noise: np.ndarray,
    seg_hint: np.ndarray | None = None,
    window: int = DEFAULT_WINDOW,
    route_index: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One step of Theorem 1 with diagonal gain `K [R, 4]` and noise `Sigma [R, 4]`
    (the readable reference of the compiled `rollout_kernels.blend_rows`).

    K = 1 is LS (mu_t = g(mu)), K from `glk_gain` is GLK. `mu [R, 4]` m, m/s;
    `sigma [R, 4, 4]`. Returns `(mu_t [R, 4], Sigma_t [R, 4, 4], seg [R])`.
    """
    g, theta_l, seg = lane_snap_step(mu, routes, dt, seg_hint, window, route_index)
    a = cv_transition(dt)
    cv = mu @ a.T  # A mu
    mu_t = cv + gain * (g - cv)  # mu_t = (I - K) A mu + K g(mu)
    # M = (I - K) A + K grad_g(mu)   (K diagonal: it scales rows)
    m = gain[:, :, None] * glk_jacobian(theta_l, mu[:, 2:4], dt) + (1.0 - gain)[:, :, None] * a
    sigma_t = m @ sigma @ m.transpose(0, 2, 1)  # Sigma_t = M Sigma_{t-1} M^T + Sigma
    sigma_t[:, np.arange(4), np.arange(4)] += noise
    return mu_t, sigma_t, seg


def glk_step(
    mu: np.ndarray,
    sigma: np.ndarray,
    routes: RouteBatch,
    dt: float,
    sigma_cv2: float | np.ndarray = DEFAULT_SIGMA_CV2,
    sigma_ls2: float | np.ndarray = DEFAULT_SIGMA_LS2,
    seg_hint: np.ndarray | None = None,
    window: int = DEFAULT_WINDOW,
    route_index: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One GLK step (Theorem 1) for R states on their routes.

    Args:
        mu: `[R, 4]` (x, y, vx, vy) m, m/s.  sigma: `[R, 4, 4]`.
        sigma_cv2, sigma_ls2: per-step variances, scalar, `[4]` or `[R, 4]`.
        seg_hint: `[R]` route segment near the state (from the previous step) or None.
        route_index: `[R]` route row per state when routes are shared (default: row i).

    Returns:
        `(mu_t [R, 4], Sigma_t [R, 4, 4], seg [R])`, `seg` the hint for the next step.
    """
    mu = np.asarray(mu, dtype=np.float64)
    sigma = np.asarray(sigma, dtype=np.float64)
    r = mu.shape[0]
    if mu.shape != (r, 4) or sigma.shape != (r, 4, 4):
        raise ValueError(f"mu must be [R, 4] and sigma [R, 4, 4], got {mu.shape}, {sigma.shape}")
    gain, noise = glk_gain(sigma_cv2, sigma_ls2, r)
    if r == 0:
        return np.empty((0, 4)), np.empty((0, 4, 4)), np.zeros(0, np.int64)
    return blend_step(mu, sigma, routes, dt, gain, noise, seg_hint, window, route_index)


def blend_rollout_reference(
    mu0: np.ndarray,
    routes: RouteBatch,
    dt: float,
    steps: int,
    gain: np.ndarray,
    noise: np.ndarray,
    seg_hint: np.ndarray | None = None,
    window: int = DEFAULT_WINDOW,
    route_index: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Algorithm 1 in numpy, one `blend_step` per step from Sigma_0 = 0 (the spec of the
    compiled kernel): mean `[R, T, 4]`, cov `[R, T, 4, 4]`."""
    mu = np.asarray(mu0, dtype=np.float64)
    r = mu.shape[0]
    gain = np.broadcast_to(gain, (r, 4))
    noise = np.broadcast_to(noise, (r, 4))
    mean, cov = np.empty((r, steps, 4)), np.empty((r, steps, 4, 4))
    sigma = np.zeros((r, 4, 4))  # Sigma_0 = 0
    hint = seg_hint
    for t in range(steps if r else 0):
        mu, sigma, hint = blend_step(mu, sigma, routes, dt, gain, noise, hint, window,
                                     route_index)
        mean[:, t], cov[:, t] = mu, sigma
    return mean, cov


def kernel_array(value: np.ndarray, shape: tuple[int, ...], dtype: type = np.float64) -> np.ndarray:
    """A fresh writable C-contiguous copy of `value` broadcast to `shape` (the one array type
    the compiled kernels are built for: readonly or strided inputs would compile again)."""
    a: np.ndarray = np.asarray(value, dtype=dtype)
    if a.shape == shape:
        return np.array(a, order="C")
    out: np.ndarray = np.empty(shape, dtype)
    out[...] = a  # an assignment broadcasts in C; np.broadcast_to cost ~10 us a call
    return out


def rollout_outputs(
    r: int, steps: int, out_mean: np.ndarray | None, out_cov: np.ndarray | None,
    out_rows: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`(rows [R], mean, cov)`: where R rollout rows go (`out_rows`, default 0..R-1) and the
    outputs (`out_*`, default fresh `[R, T, 4]` / `[R, T, 4, 4]`)."""
    rows = kernel_array(np.arange(r) if out_rows is None else out_rows, (r,), np.int64)
    mean = np.empty((r, steps, 4)) if out_mean is None else out_mean
    cov = np.empty((r, steps, 4, 4)) if out_cov is None else out_cov
    return rows, mean, cov


def kernel_outputs(
    mean: np.ndarray, cov: np.ndarray
) -> tuple[np.ndarray, np.ndarray, bool]:
    """`(mean, cov, copied)`: the outputs themselves when C-contiguous, else zeroed contiguous
    stand-ins that the caller copies back (`copied`)."""
    if mean.flags.c_contiguous and cov.flags.c_contiguous:
        return mean, cov, False
    return np.zeros(mean.shape), np.zeros(cov.shape), True


def _packed_rows(
    routes: RouteBatch, r: int, route_index: np.ndarray | None, seg_hint: np.ndarray | None
) -> tuple[tuple[np.ndarray, ...], np.ndarray, np.ndarray, np.ndarray]:
    """`(geo, lo, hi, flat hint)` of R rollout rows for the compiled kernels."""
    if r and routes.seg_length.shape[1] == 0:
        raise ValueError("routes have no segment; build them from lanes with >= 2 vertices")
    rows = _rows(routes, r, route_index)
    pk = routes.packed
    lo = pk.lo[rows]
    hint = lo.copy() if seg_hint is None else lo + kernel_array(seg_hint, (r,), np.int64)
    return (pk.ax, pk.ay, pk.ux, pk.uy, pk.ln, pk.s0), lo, pk.hi[rows], hint


def blend_rollout(
    mu0: np.ndarray,
    routes: RouteBatch,
    dt: float,
    steps: int,
    gain: np.ndarray,
    noise: np.ndarray,
    seg_hint: np.ndarray | None = None,
    window: int = DEFAULT_WINDOW,
    out_mean: np.ndarray | None = None,
    out_cov: np.ndarray | None = None,
    route_index: np.ndarray | None = None,
    out_rows: np.ndarray | None = None,
    backend: str = "numba",
) -> tuple[np.ndarray, np.ndarray]:
    """T steps of the blend with given diagonal gain K and noise Sigma `[R, 4]`, Sigma_0 = 0.

    K = 0 is CV (on the linearisation), K = 1 is LS-CV (mu_t = g(mu_{t-1}),
    Sigma_t = grad_g Sigma grad_g^T + Sigma_ls). Returns mean `[R, T, 4]`, cov `[R, T, 4, 4]`
    (written into `out_*` when given). With `out_rows [R]`, the outputs have more rows
    (`[Q, T, ...]`) and rollout row i is written to row `out_rows[i]`.
    `backend`: "numba" (the compiled kernel) or "numpy" (`blend_rollout_reference`).
    """
    mu = kernel_array(mu0, np.shape(mu0))
    r = mu.shape[0]
    gain, noise = kernel_array(gain, (r, 4)), kernel_array(noise, (r, 4))
    rows_out, mean, cov = rollout_outputs(r, steps, out_mean, out_cov, out_rows)
    if r == 0 or steps == 0:
        return mean, cov
    if backend == "numpy":
        m, c = blend_rollout_reference(mu, routes, dt, steps, gain, noise, seg_hint, window,
                                       route_index)
        mean[rows_out], cov[rows_out] = m, c
        return mean, cov
    geo, lo, hi, hint = _packed_rows(routes, r, route_index, seg_hint)
    km, kc, copied = kernel_outputs(mean, cov)
    blend_rows(mu, geo, lo, hi, hint, -1 if seg_hint is None else int(window), int(window),
               float(dt), int(steps), gain, noise, km, kc, rows_out,
               r * steps >= PARALLEL_MIN_ROW_STEPS)
    if copied:
        mean[rows_out], cov[rows_out] = km[rows_out], kc[rows_out]
    return mean, cov


def glk_rollout(
    mu0: np.ndarray,
    routes: RouteBatch,
    dt: float,
    steps: int,
    sigma_cv2: float | np.ndarray = DEFAULT_SIGMA_CV2,
    sigma_ls2: float | np.ndarray = DEFAULT_SIGMA_LS2,
    seg_hint: np.ndarray | None = None,
    window: int = DEFAULT_WINDOW,
    out_mean: np.ndarray | None = None,
    out_cov: np.ndarray | None = None,
    route_index: np.ndarray | None = None,
    backend: str = "numba",
) -> tuple[np.ndarray, np.ndarray]:
    """Algorithm 1 for R states `mu0 [R, 4]` on their routes.

    Returns mean `[R, T, 4]` and cov `[R, T, 4, 4]` (Sigma_0 = 0).
    """
    gain, noise = glk_gain(sigma_cv2, sigma_ls2, np.asarray(mu0).shape[0])
    return blend_rollout(mu0, routes, dt, steps, gain, noise, seg_hint, window, out_mean,
                         out_cov, route_index, backend=backend)
