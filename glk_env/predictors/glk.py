"""Gaussian Lane Keeping (GLK-CV): Theorem 1 / Algorithm 1, batched over routes.

Pure step functions (reused by the IDM variants, which rescale the velocity part of mu to the
IDM speed before each call):

- `lane_snap_step`: the lane-snapping map g of eq. ls-cv on the true (curved, piecewise
  linear) route: project, advance s by |v| dt, place the car at d = 0 with speed |v| along
  the route tangent there.
- `glk_jacobian`: grad_g of eq. nabla (the lane approximated locally by a line of slope
  theta_l at the projection point), exactly as printed.
- `glk_step`: one step of Theorem 1,
      mu_t    = (I - K) A mu_{t-1} + K g(mu_{t-1})
      Sigma_t = M Sigma_{t-1} M^T + Sigma,   M = (I - K) A + K grad_g(mu_{t-1})
  with per-component K_ii = s_cv^2 / (s_cv^2 + s_ls^2),
  Sigma_ii = s_cv^2 s_ls^2 / (s_cv^2 + s_ls^2).
- `glk_rollout` / `blend_rollout`: T steps from Sigma_0 = 0.

Standstill convention: eq. nabla divides by |v|. Where |v| < `STANDSTILL_SPEED` the unit
vector v / |v| is replaced by the lane direction (cos theta_l, sin theta_l): the derivative of
|v| is taken along the lane, so a stopped car's velocity uncertainty feeds along the lane.

Batching: one loop over time steps, never over agents. Per step the projection searches a
window of route segments around the previous step's segment (O(window), not O(K)); outputs
are written in place into time-major buffers. Two step kernels (`blend_rollout`), the same
numbers: below `_SOA_MIN_ROWS` rows (a cost in numpy calls, not data) `_lean_step` fetches a
segment's data with one gather of packed rows and builds the covariance after the mean loop
(M_t depends on the mean path only through theta_l and v: all M_t at once, then three calls
per step); from there on `_wide_step` works on contiguous `[R]` planes and, with a scalar K,
updates the covariance as M = A blockdiag(P, Q) on 2x2 blocks (`_cov_step_scalar_soa`).

Caches (results identical with `share_plan=False`): the association and `LanePlan` of the
last scene are memoised and shared by every lane-following model with the same plan
parameters (`_SceneMemo`); few-row models that predicted the previous scene on the same plan
are rolled out together, one step loop for all (`_shared_rollout`); route enumerations,
polylines and a route store are kept per `LaneMap` (`glk_env.geometry.routes._MapRoutes`).

Defaults (per prediction step; the paper gives no values): sigma_cv2 = 0.2, sigma_ls2 = 1.8, so
K = 0.1 per step (at dt = 0.1 s the lateral offset to the lane decays like 0.9^t: ~35 % left
after 1 s, ~4 % after 3 s) and Sigma = 0.18 per step.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from glk_env.geometry.association import (
    DEFAULT_MAX_HEADING,
    Association,
    associate,
)
from glk_env.geometry.projection import lane_segment_offsets
from glk_env.geometry.routes import (
    DEFAULT_WINDOW,
    TIE_TOLERANCE_M2,
    RouteBatch,
    _flat,
    _locate,
    _place,
    _project_window,
    _rows,
    build_route_templates,
    clamped_sq_distance,
)
from glk_env.predictors.base import Prediction, Predictor, register, time_grid
from glk_env.predictors.cv import (
    DEFAULT_SIGMA_CV2,
    as_variances,
    cv_moments,
    cv_transition,
    empty_prediction,
    scene_state,
)
from glk_env.scene import Scene

__all__ = [
    "DEFAULT_HEADING_THRESHOLD",
    "DEFAULT_SIGMA_LS2",
    "STANDSTILL_SPEED",
    "GaussianLaneKeeping",
    "LaneFollowingPredictor",
    "LanePlan",
    "blend_rollout",
    "glk_gain",
    "glk_jacobian",
    "glk_rollout",
    "glk_step",
    "lane_snap_step",
    "scene_association",
]

DEFAULT_SIGMA_LS2 = 1.8  # per step; with sigma_cv2 = 0.2: K = 0.1
DEFAULT_HEADING_THRESHOLD = np.pi / 6  # rad, beyond it lane keeping is invalid -> CV
STANDSTILL_SPEED = 1e-6  # m/s, below it grad_g uses the lane direction for v / |v|
DEFAULT_ROUTE_MARGIN = 20.0  # m of route beyond s + |v| horizon
_LOCATE_WALK = 16  # segments walked to find s_t before a full search of the route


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
    moving = speed > STANDSTILL_SPEED
    inv = 1.0 / np.where(moving, speed, 1.0)
    ex = np.where(moving, vx * inv, c)  # v / |v|, the lane direction at standstill
    ey = np.where(moving, vy * inv, s)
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


class _Track:
    """Per-rollout constants of the route queries: rows, flat bases, last segments."""

    def __init__(self, routes: RouteBatch, n: int, route_index: np.ndarray | None) -> None:
        self.routes = routes
        self.rows = _rows(routes, n, route_index)
        self.flat = _flat(routes)
        self.base = self.rows * self.flat.kseg
        self.last = self.flat.last[self.rows]
        if n and self.flat.kseg == 0:
            raise ValueError("routes have no segment; build them from lanes with >= 2 vertices")


def _snap(
    mu: np.ndarray,
    track: _Track,
    dt: float,
    seg_hint: np.ndarray | None,
    window: int,
    out: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """g(mu) into `out [R, 4]`; returns (out, cos theta_l, sin theta_l, seg of s', speed)."""
    fl = track.flat
    if seg_hint is None:
        hint, win = np.zeros(mu.shape[0], np.int64), fl.kseg
    else:
        hint, win = seg_hint, window
    # (s_{t-1}, d) = PROJECT(p_{t-1}, l)
    s, _, _, seg, c, sn = _project_window(fl, track.base, track.last, mu[:, 0:2], hint, win)
    vx, vy = mu[:, 2], mu[:, 3]
    speed = np.sqrt(vx * vx + vy * vy)  # |v| (sqrt is much cheaper than hypot here)
    s += speed * dt  # s_t = s_{t-1} + |v| dt
    # walk up to _LOCATE_WALK segments from the projection (short segments, fast cars)
    seg, f = _locate(track.routes, fl, track.rows, track.base, track.last, s, seg, _LOCATE_WALK)
    x, y, ux, uy = _place(fl, f, s)  # T_(s,d)->(x,y)(s_t, 0)
    out[:, 0] = x
    out[:, 1] = y
    np.multiply(ux, speed, out=out[:, 2])  # |v| along the tangent at s_t
    np.multiply(uy, speed, out=out[:, 3])
    return out, c, sn, seg, speed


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
    track = _Track(routes, mu.shape[0], route_index)
    hint = None if seg_hint is None else np.asarray(seg_hint, dtype=np.int64).reshape(-1)
    g, c, s, seg, _ = _snap(mu, track, dt, hint, window, np.empty_like(mu))
    return g, np.arctan2(s, c), seg


class _Work:
    """Preallocated per-rollout buffers."""

    def __init__(self, r: int, dt: float, gain: np.ndarray, noise: np.ndarray) -> None:
        self.g = np.empty((r, 4))
        self.cv = np.empty((r, 4))
        self.jac = np.zeros((r, 4, 4))
        self.tmp = np.empty((r, 4, 4))
        self.mt = np.empty((r, 4, 4))
        self.zero = np.zeros(r)
        self.soa: np.ndarray | None = None  # [10, R] covariance state of the SoA path
        shared = noise.shape[0] == 0 or bool(np.all(noise == noise[:1]))
        q = noise[:1] if shared else noise
        self.noise = np.zeros((q.shape[0], 4, 4))
        self.noise[:, np.arange(4), np.arange(4)] = q
        self.noise_rows = noise  # [R, 4] (the SoA path adds it per component)
        a = cv_transition(dt)
        uniform = bool(np.all(gain == gain.flat[0])) if gain.size else True
        # K diagonal scales rows: M = (I - K) A + K grad_g. A uniform K is a scalar.
        self.k_scalar = float(gain.flat[0]) if (uniform and gain.size) else None
        if self.k_scalar is not None:
            self.one_minus_k_a = (1.0 - self.k_scalar) * a[None]
        else:
            self.k_rows = np.ascontiguousarray(gain[:, :, None])
            self.one_minus_k_a = a[None] * (1.0 - gain)[:, :, None]


_SOA_MIN_ROWS = 150  # from here on `_wide_step` (SoA covariance); below, `_lean_step` (fewer calls)
# The SoA state holds the unique entries of the symmetric Sigma as `[10, R]`, in the order
# 00 01 02 03 11 12 13 22 23 33.


def _cov_step_scalar_soa(
    sig: np.ndarray,
    c: np.ndarray,
    s: np.ndarray,
    ex: np.ndarray,
    ey: np.ndarray,
    k: float,
    dt: float,
    noise: np.ndarray,
) -> np.ndarray:
    """Sigma_t = M Sigma M^T + Sigma for a scalar gain k, on the `[10, R]` unique entries.

    With a scalar K, M = (1-k) A + k grad_g factors as M = A D, D = blockdiag(P, Q),
    P = (1-k) I + k u u^T, Q = (1-k) I + k u e^T (u = (c, s) the lane direction,
    e = v / |v|), because grad_g = A blockdiag(u u^T, u e^T) (eq. nabla: its top-right block
    is dt times its bottom-right block). So M Sigma M^T = A (D Sigma D^T) A^T, done with 2x2
    blocks on [R] arrays: the same numbers as the matmul path, in about a third of the time.
    """
    s00, s01, s02, s03, s11, s12, s13, s22, s23, s33 = sig
    a = 1.0 - k
    kc, ks = k * c, k * s
    p00, p01, p11 = kc * c + a, kc * s, ks * s + a
    q00, q01, q10, q11 = kc * ex + a, kc * ey, ks * ex, ks * ey + a
    # Y11 = P Sigma11 P^T
    t00, t01 = p00 * s00 + p01 * s01, p00 * s01 + p01 * s11
    t10, t11 = p01 * s00 + p11 * s01, p01 * s01 + p11 * s11
    y00, y01, y11 = t00 * p00 + t01 * p01, t00 * p01 + t01 * p11, t10 * p01 + t11 * p11
    # Y12 = P Sigma12 Q^T
    u00, u01 = p00 * s02 + p01 * s12, p00 * s03 + p01 * s13
    u10, u11 = p01 * s02 + p11 * s12, p01 * s03 + p11 * s13
    w00, w01 = u00 * q00 + u01 * q01, u00 * q10 + u01 * q11
    w10, w11 = u10 * q00 + u11 * q01, u10 * q10 + u11 * q11
    # Y22 = Q Sigma22 Q^T
    v00, v01 = q00 * s22 + q01 * s23, q00 * s23 + q01 * s33
    v10, v11 = q10 * s22 + q11 * s23, q10 * s23 + q11 * s33
    z00, z01, z11 = v00 * q00 + v01 * q01, v00 * q10 + v01 * q11, v10 * q10 + v11 * q11
    # A Y A^T + Sigma, A = [[I, dt I], [0, I]]
    dt2 = dt * dt
    out = np.empty_like(sig)
    out[0] = y00 + 2.0 * dt * w00 + dt2 * z00 + noise[:, 0]
    out[1] = y01 + dt * (w01 + w10) + dt2 * z01
    out[2] = w00 + dt * z00
    out[3] = w01 + dt * z01
    out[4] = y11 + 2.0 * dt * w11 + dt2 * z11 + noise[:, 1]
    out[5] = w10 + dt * z01
    out[6] = w11 + dt * z11
    out[7] = z00 + noise[:, 2]
    out[8] = z01
    out[9] = z11 + noise[:, 3]
    return out


_SOA_FULL = np.array([0, 1, 2, 3, 1, 4, 5, 6, 2, 5, 7, 8, 3, 6, 8, 9])  # 4x4 <- 10 unique


def _soa_to_matrix(sig: np.ndarray, out: np.ndarray) -> None:
    """Write the `[10, R]` unique entries into a contiguous `[R, 4, 4]` block."""
    out.reshape(-1, 16)[:] = sig[_SOA_FULL].T


def _blend_matrix_scalar(
    c: np.ndarray,
    s: np.ndarray,
    vx: np.ndarray,
    vy: np.ndarray,
    speed: np.ndarray,
    dt: float,
    k: float,
    work: _Work,
) -> tuple[np.ndarray, np.ndarray]:
    """M = (1 - k) A + k grad_g and M^T, both contiguous `[R, 4, 4]`, for a scalar gain k.

    The same entries as `_jacobian_cs` blended with A, written in one pass per matrix.
    """
    a = 1.0 - k
    moving = speed > STANDSTILL_SPEED
    inv = 1.0 / np.where(moving, speed, 1.0)
    ex = np.where(moving, vx * inv, c)  # v / |v|, the lane direction at standstill
    ey = np.where(moving, vy * inv, s)
    kc, ks = k * c, k * s
    m00 = kc * c + a  # (1-k) + k cos^2
    m01 = kc * s  # k sin cos
    m11 = ks * s + a
    m22 = kc * ex + a  # (1-k) + k c ex
    m23 = kc * ey
    m32 = ks * ex
    m33 = ks * ey + a
    m02, m03, m12, m13 = dt * m22, dt * m23, dt * m32, dt * m33  # row 0-1: dt x rows 2-3
    z = work.zero
    np.stack(
        [m00, m01, m02, m03, m01, m11, m12, m13, z, z, m22, m23, z, z, m32, m33],
        axis=1,
        out=work.jac.reshape(-1, 16),
    )
    np.stack(
        [m00, m01, z, z, m01, m11, z, z, m02, m12, m22, m32, m03, m13, m23, m33],
        axis=1,
        out=work.mt.reshape(-1, 16),
    )
    return work.jac, work.mt


def _blend(
    mu: np.ndarray,
    sigma: np.ndarray,
    track: _Track,
    dt: float,
    gain: np.ndarray,
    noise: np.ndarray,
    seg_hint: np.ndarray | None,
    window: int,
    out_mu: np.ndarray,
    out_sigma: np.ndarray,
    work: _Work,
) -> np.ndarray:
    g, c, s, seg, speed = _snap(mu, track, dt, seg_hint, window, work.g)
    # mu_cv = A mu
    cv = work.cv
    cv[:] = mu
    cv[:, 0:2] += dt * mu[:, 2:4]
    # mu_t = (I - K) A mu + K g(mu) = A mu + K (g - A mu)
    np.subtract(g, cv, out=g)
    g *= gain
    np.add(cv, g, out=out_mu)
    if work.soa is not None:
        # Sigma_t = M Sigma_{t-1} M^T + Sigma via M = A blockdiag(P, Q) (scalar K)
        vx, vy = mu[:, 2], mu[:, 3]
        moving = speed > STANDSTILL_SPEED
        inv = 1.0 / np.where(moving, speed, 1.0)
        ex = np.where(moving, vx * inv, c)  # v / |v|, the lane direction at standstill
        ey = np.where(moving, vy * inv, s)
        assert work.k_scalar is not None
        work.soa = _cov_step_scalar_soa(work.soa, c, s, ex, ey, work.k_scalar, dt, noise)
        _soa_to_matrix(work.soa, out_sigma)
        return seg
    # M = (I - K) A + K grad_g(mu)
    if work.k_scalar is not None:
        m, mt = _blend_matrix_scalar(c, s, mu[:, 2], mu[:, 3], speed, dt, work.k_scalar, work)
    else:
        m = _blend_matrix(c, s, mu, dt, speed, work)
        mt = work.mt
        mt[:] = m.transpose(0, 2, 1)  # a contiguous M^T: matmul on strided views is slower
    _cov_update(m, mt, sigma, work, out_sigma)
    return seg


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
    out_mu, out_sigma = np.empty((r, 4)), np.empty((r, 4, 4))
    if r == 0:
        return out_mu, out_sigma, np.zeros(0, np.int64)
    track = _Track(routes, r, route_index)
    hint = None if seg_hint is None else np.asarray(seg_hint, dtype=np.int64).reshape(r)
    seg = _blend(
        mu,
        sigma,
        track,
        dt,
        gain,
        noise,
        hint,
        window,
        out_mu,
        out_sigma,
        _Work(r, dt, gain, noise),
    )
    return out_mu, out_sigma, seg


class _Lean:
    """Constants and buffers of the fused rollout step (`_lean_step`).

    The same arithmetic as `_blend` (`_snap`, `_project_window`, `_locate`, `_place`), with
    every per-segment value fetched by one gather from the route's packed arrays
    (`_Flat.packs`) and flat segment indices carried between steps, so a step is about half
    the numpy calls (small batches are bound by the calls, not by the data).
    """

    # `[T, R, 2]` theta_l and v per step, allocated by the caller only when the covariance
    # is deferred (`_deferred_blend_matrices`); absent otherwise.
    lane_dir: np.ndarray
    velocity: np.ndarray

    def __init__(
        self,
        routes: RouteBatch,
        r: int,
        route_index: np.ndarray | None,
        window: int,
        dt: float,
        gain: np.ndarray,
        noise: np.ndarray,
    ) -> None:
        self.track = _Track(routes, r, route_index)
        fl = self.track.flat
        self.cand_pack, self.sel_pack = fl.packs()
        self.wide = r >= _SOA_MIN_ROWS
        if self.wide:
            self.cand_t, self.sel_t = fl.planes()
            self.lastf = self.track.base + self.track.last
            self.offs_col = np.arange(-1, int(window))[:, None]
            self.arange = np.arange(r)
        self.base_col = self.track.base[:, None]
        self.lastf_col = (self.track.base + self.track.last)[:, None]
        self.window = int(window)
        self.dt = float(dt)
        self.r = r
        self._rows: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.work = _Work(r, dt, gain, noise)
        self.gain = gain
        # one K per row (the same for the four components): the P, Q form of M applies
        uniform_rows = r == 0 or bool(np.all(gain == gain[:, :1]))
        self.row_k: np.ndarray | None = gain[:, 0].copy() if uniform_rows else None

    def rows(self, lo: int, hi: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Candidate offsets `lo .. hi - 1` and the flat row starts / ends for W of them."""
        w = hi - lo
        hit = self._rows.get(w)
        if hit is None:
            row_w = np.arange(0, self.r * w, w)
            hit = (np.arange(lo, hi), row_w, row_w + (w - 1))
            self._rows[w] = hit
        return hit


def _lean_step(
    lean: _Lean,
    t: int,
    mu: np.ndarray,
    fhint: np.ndarray,
    full: bool,
    out_mu: np.ndarray,
) -> np.ndarray:
    """Step t of the blend (see `_blend`); `fhint [R]` flat segment near mu; returns the next.

    Written for few numpy calls: methods (`take`, `argmin`) instead of fancy indexing and
    functions, `count_nonzero` for "any", standstill handled only when it occurs.
    """
    f, chosen, s = _lean_project(lean, mu, fhint, full)
    return _lean_finish(lean, t, mu, f, chosen, s, out_mu)


def _lean_project(
    lean: _Lean, mu: np.ndarray, fhint: np.ndarray, full: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """PROJECT(p, route) of `mu`'s positions: `(flat segment [R], its data [9, R], s [R])`."""
    track = lean.track
    # (s_{t-1}, d) = PROJECT(p_{t-1}, l): candidates hint-1 .. hint+window-1 on the route
    offs, row_w, row_last = lean.rows(-1, track.flat.kseg if full else lean.window)
    cand = fhint[:, None] + offs
    np.maximum(cand, lean.base_col, out=cand)
    np.minimum(cand, lean.lastf_col, out=cand)
    # ax, ay, ux, uy, length `[R, W]` each: one gather of pack rows
    ax, ay, ux, uy, ln = lean.cand_pack.take(cand, 0).transpose(2, 0, 1)
    _, _, along, ex = clamped_sq_distance(mu, ax, ay, ux, uy, ln)
    # a tie with the next candidate goes to the later segment (see `_project_window`)
    sel = ex.argmin(1)
    sel += row_w
    flat_d2 = ex.ravel()
    nxt = np.minimum(sel + 1, row_last)
    sel += flat_d2.take(nxt) <= flat_d2.take(sel) + TIE_TOLERANCE_M2
    np.minimum(sel, nxt, out=sel)
    f = cand.ravel().take(sel)
    chosen = lean.sel_pack.take(f, 0).T  # [9, R] ax, ay, ux, uy, s0, lo, hi, s1x, s0x
    foot = np.maximum(along.ravel().take(sel), chosen[5])  # clipped; the ends extrapolate
    np.minimum(foot, chosen[6], out=foot)
    return f, chosen, chosen[4] + foot


def _lean_finish(
    lean: _Lean,
    t: int,
    mu: np.ndarray,
    f: np.ndarray,
    chosen: np.ndarray,
    s_proj: np.ndarray,
    out_mu: np.ndarray,
) -> np.ndarray:
    """The rest of `_lean_step` after the projection `(f, chosen, s_proj)` of mu."""
    track, dt, work = lean.track, lean.dt, lean.work
    vx, vy = mu[:, 2], mu[:, 3]
    speed = np.sqrt(vx * vx + vy * vy)  # |v|
    s = s_proj + speed * dt  # s_t = s_{t-1} + |v| dt
    fwd = s >= chosen[7]
    back = s < chosen[8]
    place = chosen
    moves = 0
    while np.count_nonzero(fwd) or np.count_nonzero(back):
        # s_t left the segment: walk one segment at a time (as `_locate`, which takes
        # over, with its full search, for a long walk)
        if moves == _LOCATE_WALK:
            _, f = _locate(
                track.routes, track.flat, track.rows, track.base, track.last, s,
                f - track.base, _LOCATE_WALK,
            )
            place = lean.sel_pack.take(f, 0).T
            break
        f = f + fwd
        f -= back
        place = lean.sel_pack.take(f, 0).T
        fwd = s >= place[7]
        back = s < place[8]
        moves += 1
    # g(mu) = [T_(s,d)->(x,y)(s_t, 0), |v| (cos, sin) theta(s_t)]
    g = work.g
    tangent = place[2:4].T
    ds = s - place[4]
    np.multiply(ds[:, None], tangent, g[:, 0:2])
    g[:, 0:2] += place[0:2].T
    np.multiply(tangent, speed[:, None], g[:, 2:4])
    # mu_t = (I - K) A mu + K g(mu) = A mu + K (g - A mu)
    cv = work.cv
    np.multiply(mu[:, 2:4], dt, cv[:, 0:2])
    cv[:, 0:2] += mu[:, 0:2]
    cv[:, 2:4] = mu[:, 2:4]
    g -= cv
    g *= lean.gain
    np.add(cv, g, out_mu)
    # the covariance runs after the mean loop (`_deferred_blend_matrices`)
    lean.lane_dir[t] = chosen[2:4].T  # (cos, sin) theta_l at the projection point
    lean.velocity[t] = mu[:, 2:4]
    return f


def _wide_step(
    lean: _Lean,
    mu: np.ndarray,
    sigma: np.ndarray,
    fhint: np.ndarray,
    full: bool,
    out_mu: np.ndarray,
    out_sigma: np.ndarray,
) -> np.ndarray:
    """`_lean_step` for many rows: candidates as `[W, R]` planes and 1-D arithmetic on
    `[R]` columns (numpy is slow on a short inner axis), covariance in the loop."""
    f, chosen, s = _wide_project(lean, mu, fhint, full)
    return _wide_finish(lean, mu, sigma, f, chosen, s, out_mu, out_sigma)


def _wide_project(
    lean: _Lean, mu: np.ndarray, fhint: np.ndarray, full: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`_lean_project` for many rows."""
    track = lean.track
    r = lean.r
    w = track.flat.kseg + 1 if full else lean.window + 1
    offs = lean.offs_col if not full else np.arange(-1, w - 1)[:, None]
    # (s_{t-1}, d) = PROJECT(p_{t-1}, l): candidates hint-1 .. hint+window-1 on the route
    cand = fhint + offs  # [W, R]
    np.maximum(cand, track.base, out=cand)
    np.minimum(cand, lean.lastf, out=cand)
    ax, ay, ux, uy, ln = lean.cand_t.take(cand, axis=1)
    rx = mu[:, 0] - ax
    ry = mu[:, 1] - ay
    along = rx * ux
    along += ry * uy
    tc = np.maximum(along, 0.0)
    np.minimum(tc, ln, out=tc)
    ex = rx - tc * ux
    ey = ry - tc * uy
    ex *= ex
    ey *= ey
    ex += ey  # squared clamped distance [W, R]
    if w <= 8:  # first minimum over the few candidates, row by row
        best = ex[0]
        j = np.zeros(r, np.int64)
        for i in range(1, w):
            better = ex[i] < best
            best = np.where(better, ex[i], best)
            j = np.where(better, i, j)
    else:
        j = ex.argmin(0)
    # a tie with the next candidate goes to the later segment (see `_project_window`)
    ar = lean.arange
    flat_d2 = ex.ravel()
    sel = j * r
    sel += ar
    nxt = np.minimum(j + 1, w - 1)
    nxt *= r
    nxt += ar
    sel += r * (flat_d2.take(nxt) <= flat_d2.take(sel) + TIE_TOLERANCE_M2)
    np.minimum(sel, nxt, out=sel)
    f = cand.ravel().take(sel)
    chosen = lean.sel_t.take(f, axis=1)  # [9, R] ax, ay, ux, uy, s0, lo, hi, s1x, s0x
    foot = np.maximum(along.ravel().take(sel), chosen[5])  # clipped; the ends extrapolate
    np.minimum(foot, chosen[6], out=foot)
    return f, chosen, chosen[4] + foot


def _wide_finish(
    lean: _Lean,
    mu: np.ndarray,
    sigma: np.ndarray,
    f: np.ndarray,
    chosen: np.ndarray,
    s_proj: np.ndarray,
    out_mu: np.ndarray,
    out_sigma: np.ndarray,
) -> np.ndarray:
    """The rest of `_wide_step` after the projection `(f, chosen, s_proj)` of mu."""
    track, dt, work = lean.track, lean.dt, lean.work
    px, py, vx, vy = mu[:, 0], mu[:, 1], mu[:, 2], mu[:, 3]
    speed = np.sqrt(vx * vx + vy * vy)  # |v|
    s = s_proj + speed * dt  # s_t = s_{t-1} + |v| dt
    fwd = s >= chosen[7]
    back = s < chosen[8]
    if np.count_nonzero(fwd) or np.count_nonzero(back):
        # s_t left the segment: one step (the usual case), else walk on as `_locate`
        f = f + fwd
        f -= back
        lim = lean.sel_t[7:9].take(f, axis=1)
        more = s >= lim[0]
        more |= s < lim[1]
        if np.count_nonzero(more):  # only the rows that moved two segments or more
            todo = np.flatnonzero(more)
            b = track.base[todo]
            _, f[todo] = _locate(
                track.routes, track.flat, track.rows[todo], b, track.last[todo], s[todo],
                f[todo] - b, _LOCATE_WALK,
            )
        place = lean.sel_t[0:5].take(f, axis=1)
    else:
        place = chosen
    # g(mu) = [T_(s,d)->(x,y)(s_t, 0), |v| (cos, sin) theta(s_t)], and per component
    # mu_t = (I - K) A mu + K g(mu) = A mu + K (g - A mu)
    ds = s - place[4]
    gain = lean.gain
    for col, a_mu, g_c in (
        (0, px + vx * dt, place[0] + ds * place[2]),
        (1, py + vy * dt, place[1] + ds * place[3]),
        (2, vx, place[2] * speed),
        (3, vy, place[3] * speed),
    ):
        g_c -= a_mu
        g_c *= gain[:, col]
        np.add(a_mu, g_c, out=out_mu[:, col])
    c, sn = chosen[2], chosen[3]  # (cos, sin) theta_l at the projection point
    k = work.k_scalar
    if work.soa is not None:
        assert k is not None
        # e = v / |v|, the lane direction at standstill
        moving = speed > STANDSTILL_SPEED
        inv = 1.0 / np.where(moving, speed, 1.0)
        e_x = np.where(moving, vx * inv, c)
        e_y = np.where(moving, vy * inv, sn)
        # Sigma_t = M Sigma_{t-1} M^T + Sigma via M = A blockdiag(P, Q) (scalar K)
        work.soa = _cov_step_scalar_soa(work.soa, c, sn, e_x, e_y, k, dt, work.noise_rows)
        _soa_to_matrix(work.soa, out_sigma)
        return f
    m = _blend_matrix(c, sn, mu, dt, speed, work)
    mt = work.mt
    mt[:] = m.transpose(0, 2, 1)  # a contiguous M^T: matmul on strided views is slower
    _cov_update(m, mt, sigma, work, out_sigma)
    return f


def _blend_matrix(
    c: np.ndarray, s: np.ndarray, mu: np.ndarray, dt: float, speed: np.ndarray, work: _Work
) -> np.ndarray:
    """`[R, 4, 4]` M = (I - K) A + K grad_g(mu), written into `work.jac`."""
    m = _jacobian_cs(c, s, mu[:, 2:4], dt, work.jac, speed)
    m *= work.k_rows
    m += work.one_minus_k_a
    return m


def _cov_update(
    m: np.ndarray, mt: np.ndarray, sigma: np.ndarray, work: _Work, out_sigma: np.ndarray
) -> None:
    """Sigma_t = M Sigma_{t-1} M^T + Sigma, in place into `out_sigma` (`mt` = contiguous M^T)."""
    np.matmul(m, sigma, out=work.tmp)
    np.matmul(work.tmp, mt, out=out_sigma)
    out_sigma += work.noise  # + Sigma (diagonal)


def _deferred_blend_matrices(lean: _Lean, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """M_t = (I - K) A + K grad_g(mu_{t-1}) and M_t^T for all steps, `[T, R, 4, 4]` each.

    M depends on the mean path only through theta_l and v at each step, so it is built
    for all steps at once after the mean loop (the same entries as `_blend`).
    """
    work, dt = lean.work, lean.dt
    r = lean.r
    u = lean.lane_dir[:steps].reshape(-1, 2)
    v = lean.velocity[:steps].reshape(-1, 2)
    vx, vy = v[:, 0], v[:, 1]
    speed = np.sqrt(vx * vx + vy * vy)
    m = np.zeros((steps * r, 4, 4))
    if lean.row_k is not None:
        # M = A blockdiag(P, Q): P = (1-k) I + k u u^T, Q = (1-k) I + k u e^T (eq. nabla),
        # e = v / |v| (the lane direction at standstill); k per row (a scalar K per row:
        # the same numbers for a row whatever the other rows' gains)
        moving = speed > STANDSTILL_SPEED
        inv = 1.0 / np.where(moving, speed, 1.0)
        e = np.where(moving[:, None], v * inv[:, None], u)
        k = np.tile(lean.row_k, steps)[:, None]
        a_eye = np.tile(1.0 - lean.row_k, steps)[:, None, None] * np.eye(2)
        ku = (k * u)[:, :, None]
        p_blk, q_blk = m[:, 0:2, 0:2], m[:, 2:4, 2:4]
        np.multiply(ku, u[:, None, :], out=p_blk)
        p_blk[:, 1, 0] = p_blk[:, 0, 1]  # k c s, symmetric as in `_blend_matrix_scalar`
        p_blk += a_eye
        np.multiply(ku, e[:, None, :], out=q_blk)
        q_blk += a_eye
        np.multiply(q_blk, dt, out=m[:, 0:2, 2:4])
        m4 = m.reshape(steps, r, 4, 4)
    else:
        _jacobian_cs(u[:, 0], u[:, 1], v, dt, m, speed)
        m4 = m.reshape(steps, r, 4, 4)
        m4 *= work.k_rows
        m4 += work.one_minus_k_a
    return m4, np.ascontiguousarray(m4.transpose(0, 1, 3, 2))


def _deferred_covariances(lean: _Lean, steps: int, out: np.ndarray) -> None:
    """Sigma_t = M_t Sigma_{t-1} M_t^T + Sigma, Sigma_0 = 0, into time-major `out [T, R, 4, 4]`
    (after a mean loop of `_lean_step` / `_lean_finish`)."""
    m, mt = _deferred_blend_matrices(lean, steps)
    sig = np.zeros((lean.r, 4, 4))
    tmp = lean.work.tmp
    for t in range(steps):
        np.matmul(m[t], sig, out=tmp)
        sig = out[t]
        np.matmul(tmp, mt[t], out=sig)
        sig += lean.work.noise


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
) -> tuple[np.ndarray, np.ndarray]:
    """T steps of the blend with given diagonal gain K and noise Sigma `[R, 4]`, Sigma_0 = 0.

    K = 0 is CV (on the linearisation), K = 1 is LS-CV (mu_t = g(mu_{t-1}),
    Sigma_t = grad_g Sigma grad_g^T + Sigma_ls). Returns mean `[R, T, 4]`, cov `[R, T, 4, 4]`
    (written into `out_*` when given; any views of those shapes). With `out_rows [R]`, the
    outputs have more rows (`[Q, T, ...]`) and rollout row i is written to row `out_rows[i]`.
    """
    mu = np.asarray(mu0, dtype=np.float64)
    r = mu.shape[0]
    gain = np.ascontiguousarray(np.broadcast_to(gain, (r, 4)))
    noise = np.broadcast_to(noise, (r, 4))
    # default outputs are time-major views (see `empty_prediction`)
    mean = np.empty((steps, r, 4)).transpose(1, 0, 2) if out_mean is None else out_mean
    cov = np.empty((steps, r, 4, 4)).transpose(1, 0, 2, 3) if out_cov is None else out_cov
    if r == 0 or steps == 0:
        return mean, cov
    lean = _Lean(routes, r, route_index, window, dt, gain, noise)
    work = lean.work
    if work.k_scalar is not None and lean.wide:
        work.soa = np.zeros((10, r))  # Sigma_0 = 0
    deferred = not lean.wide  # few rows: the covariance after the mean loop
    if deferred:
        lean.lane_dir = np.empty((steps, r, 2))
        lean.velocity = np.empty((steps, r, 2))
    full = seg_hint is None  # the first step searches the whole route
    seg0 = np.zeros(r, np.int64) if full else np.asarray(seg_hint, dtype=np.int64).reshape(r)
    fhint = lean.track.base + seg0
    mu_prev = np.ascontiguousarray(mu)
    sig_prev = np.zeros((r, 4, 4))
    time_major = mean[:, 0].flags.c_contiguous and cov[:, 0].flags.c_contiguous
    rows_out = None
    if out_rows is not None:
        if out_mean is None or out_cov is None:
            raise ValueError("out_rows needs out_mean and out_cov")
        rows_out = np.asarray(out_rows, dtype=np.int64).reshape(r)
        time_major = False
    sig_next, mu_next = np.empty((r, 4, 4)), np.empty((r, 4))
    for t in range(steps):
        if time_major:
            # each step writes its contiguous block in place and the next step reads it
            # back as its prior (batched matmul on strided views is much slower)
            out_mu, out_sigma = mean[:, t], cov[:, t]
        else:
            out_mu, out_sigma = mu_next, sig_next
        if deferred:
            fhint = _lean_step(lean, t, mu_prev, fhint, full, out_mu)
        else:
            fhint = _wide_step(lean, mu_prev, sig_prev, fhint, full, out_mu, out_sigma)
        full = False
        if time_major:
            mu_prev, sig_prev = out_mu, out_sigma
            continue
        if rows_out is not None:
            mean[rows_out, t] = mu_next  # a scatter inside one contiguous time block
            if not deferred:
                cov[rows_out, t] = sig_next
        else:
            mean[:, t] = mu_next
            if not deferred:
                cov[:, t] = sig_next
        if t == 0:
            mu_prev = np.empty((r, 4))  # never overwrite the caller's mu0
        mu_prev, mu_next = mu_next, mu_prev
        sig_prev, sig_next = sig_next, sig_prev
    if deferred:
        # Sigma_t = M_t Sigma_{t-1} M_t^T + Sigma, Sigma_0 = 0
        m, mt = _deferred_blend_matrices(lean, steps)
        sig = np.zeros((r, 4, 4))
        tmp = work.tmp
        for t in range(steps):
            np.matmul(m[t], sig, out=tmp)
            if time_major:
                out_sigma = cov[:, t]
                np.matmul(tmp, mt[t], out=out_sigma)
                out_sigma += work.noise
                sig = out_sigma
                continue
            sig = sig_next if sig is not sig_next else sig_prev
            np.matmul(tmp, mt[t], out=sig)
            sig += work.noise
            if rows_out is not None:
                cov[rows_out, t] = sig
            else:
                cov[:, t] = sig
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
) -> tuple[np.ndarray, np.ndarray]:
    """Algorithm 1 for R states `mu0 [R, 4]` on their routes.

    Returns mean `[R, T, 4]` and cov `[R, T, 4, 4]` (Sigma_0 = 0).
    """
    gain, noise = glk_gain(sigma_cv2, sigma_ls2, np.asarray(mu0).shape[0])
    return blend_rollout(
        mu0, routes, dt, steps, gain, noise, seg_hint, window, out_mean, out_cov, route_index
    )


# ------------------------------------------------------------------------------ predictors


def _check(name: str, value: float, lo: float = 0.0, hi: float = np.inf) -> float:
    v = float(value)
    if not (np.isfinite(v) and lo < v <= hi):
        raise ValueError(f"{name} must be in ({lo}, {hi}], got {value!r}")
    return v


@dataclass(frozen=True)
class LanePlan:
    """Which (agent, mode) rows follow which route; R rows, agent-major, best mode first.

    Attributes:
        agent: `[R]` agent index in the scene.  mode: `[R]` mode index of the row.
        prob: `[R]` mode probability (sums to 1 over an agent's rows).
        lane: `[R]` first lane of the route.  hint: `[R]` route segment of the agent now.
        d0: `[R]` m initial lateral offset.  dh0: `[R]` rad initial heading difference.
        route_index: `[R]` row of `routes` (routes are shared between agents).
        routes: the distinct routes.
        num_modes: M, the largest mode count of any agent (>= 1).
    Agents of the scene without a row (no usable lane) are CV fallbacks.
    """

    agent: np.ndarray
    mode: np.ndarray
    prob: np.ndarray
    lane: np.ndarray
    hint: np.ndarray
    d0: np.ndarray
    dh0: np.ndarray
    route_index: np.ndarray
    routes: RouteBatch | None
    num_modes: int

    @staticmethod
    def empty() -> LanePlan:
        z = np.zeros(0, np.int64)
        f = np.zeros(0)
        return LanePlan(z, z.copy(), f, z.copy(), z.copy(), f.copy(), f.copy(), z.copy(), None, 1)

    def route_batch(self) -> RouteBatch:
        """`routes`, which only the empty plan (no rows) lacks."""
        if self.routes is None:
            raise ValueError(f"LanePlan with {self.agent.shape[0]} rows has no routes")
        return self.routes


class _SceneMemo:
    """Association and plans of the most recent scene, shared by every lane-following
    predictor that sees it (the wrapper predicts one scene with several models per step).

    An entry is used only for the very same `Scene` object (a weak reference, so ids are
    never confused) whose inputs are unchanged (positions, headings, validity compared with
    copies taken when the entry was made) and the same `LaneMap` object; keys hold every
    parameter the result depends on. Cached arrays are read-only.
    """

    def __init__(self) -> None:
        self.ref: weakref.ref[Scene] | None = None
        self.lanes: object = None
        self.inputs: tuple[np.ndarray, ...] = ()
        self.assoc: dict[tuple[object, ...], Association] = {}
        self.plans: dict[tuple[object, ...], LanePlan] = {}
        self.rollouts: dict[tuple[object, ...], tuple[np.ndarray, np.ndarray]] = {}
        self.serial = 0  # scenes seen

    def _inputs(self, scene: Scene) -> tuple[np.ndarray, ...]:
        return (scene.position, scene.velocity, scene.heading, scene.valid)

    def bind(self, scene: Scene) -> _SceneMemo:
        """The memo for `scene`, emptied first when it holds another scene."""
        same = self.ref is not None and self.ref() is scene and self.lanes is scene.lanes
        if same:
            for old, new in zip(self.inputs, self._inputs(scene), strict=True):
                if old.shape != new.shape or not np.array_equal(
                    old, new, equal_nan=old.dtype.kind == "f"
                ):
                    same = False
                    break
        if not same:
            self.ref = weakref.ref(scene)
            self.lanes = scene.lanes
            self.inputs = tuple(np.array(a, copy=True) for a in self._inputs(scene))
            self.assoc = {}
            self.plans = {}
            self.rollouts = {}
            self.serial += 1
        return self


_MEMO = _SceneMemo()


def _freeze(*arrays: np.ndarray) -> None:
    for a in arrays:
        a.flags.writeable = False


def scene_association(
    scene: Scene,
    max_lateral: float | None,
    max_heading: float,
    max_candidates: int,
    share: bool = True,
) -> Association:
    """`associate` of the scene's agents (`[N, C]` fields; invalid agents at the origin with
    heading 0, as `scene_state`), memoised for the last scene when `share` (`_SceneMemo`).

    Needs `scene.lanes` (ValueError without); thresholds as `associate` (m, rad).
    """
    lanes = scene.lanes
    if lanes is None:
        raise ValueError("scene_association: the scene has no lane map (scene.lanes is None)")

    def compute() -> Association:
        return associate(
            lanes,
            scene_state(scene)[:, 0:2],
            np.where(scene.valid, np.nan_to_num(scene.heading), 0.0),
            max_lateral=max_lateral,
            max_heading=max_heading,
            max_candidates=max_candidates,
        )

    if not share:
        return compute()
    memo = _MEMO.bind(scene)
    key = (max_lateral, max_heading, max_candidates)
    hit = memo.assoc.get(key)
    if hit is None:
        hit = compute()
        _freeze(*(getattr(hit, f) for f in hit.__dataclass_fields__))
        memo.assoc[key] = hit
    return hit


class LaneFollowingPredictor(Predictor):
    """Shared machinery of `ls-cv`, `glk-cv` and their `-mm` variants.

    Per agent: associate lanes (`glk_env.geometry.associate`), keep candidates whose heading
    difference is within `heading_threshold`, build routes through successors, and roll out
    the blend (`blend="glk"`: Theorem 1; `blend="ls"`: K = I). Agents without a usable lane
    (no map, no lane within `max_lateral`, heading beyond the threshold) get a CV mode with
    `lane = -1`.

    Multi-modal (`max_modes > 1`): one mode per (usable associated lane, route through its
    forks), best lane first, at most `max_modes`; M = the largest number of modes any agent
    has. Mode probability: p(lane) ~ exp(-score / 2) (score of the association, a Gaussian
    negative log-likelihood of d and the heading difference), split equally among the routes
    of that lane; normalised over the agent's kept modes.

    Remark 1 (`remark1=True`): per mode sigma_ls2 * (1 + (d0 / remark1_lateral_scale)^2 +
    (dtheta0 / remark1_heading_scale)^2) with the initial offset d0 (m) and heading
    difference dtheta0 (rad), so the lane is trusted less when the car is far from or angled to it.
    """

    def __init__(
        self,
        *,
        blend: str = "glk",
        sigma_cv2: float | np.ndarray = DEFAULT_SIGMA_CV2,
        sigma_ls2: float | np.ndarray = DEFAULT_SIGMA_LS2,
        heading_threshold: float = DEFAULT_HEADING_THRESHOLD,
        max_modes: int = 1,
        max_routes_per_lane: int = 3,
        max_lateral: float | None = None,
        max_heading: float = DEFAULT_MAX_HEADING,
        remark1: bool = False,
        remark1_lateral_scale: float = 1.0,
        remark1_heading_scale: float = 0.2,
        route_margin: float = DEFAULT_ROUTE_MARGIN,
        window: int = DEFAULT_WINDOW,
        share_plan: bool = True,
    ) -> None:
        if blend not in ("glk", "ls"):
            raise ValueError(f"blend must be 'glk' or 'ls', got {blend!r}")
        self.blend = blend
        self.sigma_cv2 = as_variances(sigma_cv2, 1, "sigma_cv2")[0].copy()
        self.sigma_ls2 = as_variances(sigma_ls2, 1, "sigma_ls2")[0].copy()
        self.heading_threshold = _check("heading_threshold", heading_threshold, 0.0, np.pi)
        if int(max_modes) < 1:
            raise ValueError(f"max_modes must be >= 1, got {max_modes!r}")
        if int(max_routes_per_lane) < 1:
            raise ValueError(f"max_routes_per_lane must be >= 1, got {max_routes_per_lane!r}")
        if int(window) < 1:
            raise ValueError(f"window must be >= 1, got {window!r}")
        self.max_modes = int(max_modes)
        self.max_routes_per_lane = int(max_routes_per_lane)
        self.max_lateral = None if max_lateral is None else _check("max_lateral", max_lateral)
        self.max_heading = _check("max_heading", max_heading, 0.0, np.pi)
        self.remark1 = bool(remark1)
        self.remark1_lateral_scale = _check("remark1_lateral_scale", remark1_lateral_scale)
        self.remark1_heading_scale = _check("remark1_heading_scale", remark1_heading_scale)
        self.route_margin = _check("route_margin", route_margin)
        self.window = int(window)
        self.share_plan = bool(share_plan)

    def _plan_key(self, horizon_s: float) -> tuple[object, ...]:
        return (
            float(horizon_s),
            self.max_lateral,
            self.max_heading,
            self.heading_threshold,
            self.max_modes,
            self.max_routes_per_lane,
            self.route_margin,
        )

    def plan(self, scene: Scene, horizon_s: float) -> LanePlan:
        """Associate lanes, apply the heading threshold and build routes (no rollout).

        With `share_plan` (default) the result is memoised for the last scene and shared
        with every lane-following predictor of the same plan parameters (read-only arrays).
        """
        if not self.share_plan:
            return self._make_plan(scene, horizon_s)
        memo = _MEMO.bind(scene)
        key = self._plan_key(horizon_s)
        hit = memo.plans.get(key)
        if hit is None:
            hit = self._make_plan(scene, horizon_s)
            _freeze(*(getattr(hit, f) for f in hit.__dataclass_fields__ if f not in
                      ("routes", "num_modes")))
            memo.plans[key] = hit
        return hit

    def _make_plan(self, scene: Scene, horizon_s: float) -> LanePlan:
        n = scene.num_agents
        lm = scene.lanes
        state = scene_state(scene)
        if lm is None or lm.num_segments == 0 or n == 0:
            return LanePlan.empty()
        multimodal = self.max_modes > 1
        assoc = scene_association(
            scene,
            self.max_lateral,
            self.max_heading,
            max(self.max_modes, 4),
            self.share_plan,
        )
        usable = (
            assoc.valid
            & (np.abs(assoc.heading_diff) <= self.heading_threshold)
            & scene.valid[:, None]
        )
        if multimodal:
            cand_agent, cand_col = np.nonzero(usable)  # agent-major, best lane first
        else:
            has = usable.any(axis=1)
            cand_agent = np.flatnonzero(has)
            cand_col = np.argmax(usable, axis=1)[has]
        if cand_agent.size == 0:
            return LanePlan.empty()
        lane_c = assoc.lane[cand_agent, cand_col]
        s_c = assoc.s[cand_agent, cand_col]
        speed = np.hypot(state[cand_agent, 2], state[cand_agent, 3])
        need = np.maximum(s_c, 0.0) + speed * horizon_s + self.route_margin
        routes, rq, _, row_route = build_route_templates(
            lm, lane_c, need, self.max_routes_per_lane if multimodal else 1,
            shared=self.share_plan,
        )
        agent = cand_agent[rq]
        # mode index = rank of the row among its agent's rows (rows are agent-major)
        counts = np.bincount(agent, minlength=n)
        starts = np.cumsum(counts) - counts
        mode = np.arange(agent.shape[0]) - starts[agent]
        keep = mode < self.max_modes
        score = assoc.score[cand_agent, cand_col]
        best = np.full(n, np.inf)
        np.minimum.at(best, cand_agent, score)
        routes_per_cand = np.bincount(rq, minlength=cand_agent.shape[0])
        # p(mode) ~ exp(-(score - best) / 2) / (routes of that lane)
        weight = np.exp(-0.5 * (score - best[cand_agent]))[rq] / routes_per_cand[rq]
        rows = np.flatnonzero(keep)
        agent, mode, weight = agent[rows], mode[rows], weight[rows]
        cand = rq[rows]
        total = np.bincount(agent, weights=weight, minlength=n)
        seg_off = lane_segment_offsets(lm)
        return LanePlan(
            agent=agent,
            mode=mode,
            prob=weight / total[agent],
            lane=lane_c[cand],
            hint=assoc.seg[cand_agent, cand_col][cand] - seg_off[lane_c[cand]],
            d0=assoc.d[cand_agent, cand_col][cand],
            dh0=assoc.heading_diff[cand_agent, cand_col][cand],
            route_index=row_route[rows],
            routes=routes,
            num_modes=int(mode.max()) + 1 if mode.size else 1,
        )

    def predict(self, scene: Scene, horizon_s: float, dt: float) -> Prediction:
        times = time_grid(horizon_s, dt)
        steps = times.shape[0]
        n = scene.num_agents
        state = scene_state(scene)
        plan = self.plan(scene, horizon_s)
        agent = plan.agent
        m = plan.num_modes
        pred = empty_prediction(scene, times, m, self.name or self.blend)

        lane_agent = np.zeros(n, bool)
        lane_agent[agent] = True
        fallback = np.flatnonzero(scene.valid & ~lane_agent)
        if fallback.size:
            if fallback.size == n and m == 1:
                cv_moments(state, dt, steps, self.sigma_cv2, pred.mean[:, 0], pred.cov[:, 0])
            else:
                mean_f, cov_f = cv_moments(state[fallback], dt, steps, self.sigma_cv2)
                pred.mean[fallback, 0] = mean_f
                pred.cov[fallback, 0] = cov_f
            pred.prob[fallback, 0] = 1.0
            pred.valid[fallback, 0] = True

        if agent.size:
            mode = plan.mode
            r = agent.shape[0]
            # Rows land at (agent, mode) of the time-major output buffers: [T, N*M, ...] views.
            steps_n_m = (steps, n * m)
            flat_mean = pred.mean.transpose(2, 0, 1, 3).reshape(*steps_n_m, 4)
            flat_cov = pred.cov.transpose(2, 0, 1, 3, 4).reshape(*steps_n_m, 4, 4)
            direct = m == 1 and r == n  # every agent follows a lane: write in place
            out_rows = None if direct else agent * m + mode
            done = self.share_plan and self._shared_rollout(
                scene, state, plan, horizon_s, dt, steps, flat_mean, flat_cov, out_rows
            )
            if not done:
                gain, noise = self._row_gains(plan)
                blend_rollout(
                    state[agent],
                    plan.route_batch(),
                    dt,
                    steps,
                    gain,
                    noise,
                    plan.hint,
                    self.window,
                    out_mean=flat_mean.transpose(1, 0, 2),
                    out_cov=flat_cov.transpose(1, 0, 2, 3),
                    route_index=plan.route_index,
                    out_rows=out_rows,
                )
            pred.prob[agent, mode] = plan.prob
            pred.valid[agent, mode] = True
            pred.lane[agent, mode] = plan.lane
        return pred

    def _row_gains(self, plan: LanePlan) -> tuple[np.ndarray, np.ndarray]:
        """Blend gain K and noise Sigma `[R, 4]` of the plan's rows."""
        r = plan.agent.shape[0]
        if self.blend == "glk":
            ls2 = np.broadcast_to(self.sigma_ls2, (r, 4))
            if self.remark1:
                # Remark 1: sigma_ls2 (1 + (d0/l)^2 + (dtheta0/h)^2)
                grow = (
                    1.0
                    + (plan.d0 / self.remark1_lateral_scale) ** 2
                    + (plan.dh0 / self.remark1_heading_scale) ** 2
                )
                ls2 = ls2 * grow[:, None]
            return glk_gain(self.sigma_cv2, ls2, r)
        return np.ones((r, 4)), np.broadcast_to(self.sigma_ls2, (r, 4))

    def _blend_key(self) -> tuple[object, ...]:
        """Everything `_row_gains` and the rollout depend on besides the plan."""
        scales = (self.remark1_lateral_scale, self.remark1_heading_scale) if self.remark1 else ()
        return (self.blend, self.sigma_cv2.tobytes(), self.sigma_ls2.tobytes(), scales)

    def _shared_rollout(
        self,
        scene: Scene,
        state: np.ndarray,
        plan: LanePlan,
        horizon_s: float,
        dt: float,
        steps: int,
        flat_mean: np.ndarray,
        flat_cov: np.ndarray,
        out_rows: np.ndarray | None,
    ) -> bool:
        """Few rows: roll out together with the lane-following models that predicted the
        previous scene on the same plan (one step loop instead of one per model; each
        row's numbers do not depend on the others), or take this model's rows from such a
        joint rollout. False when this model must roll out alone."""
        memo = _MEMO.bind(scene)
        rkey = (self._plan_key(horizon_s), float(dt), steps, self.window)
        mine = self._blend_key()
        hit = memo.rollouts.pop((rkey, mine), None)
        if rkey not in _PEERS and len(_PEERS) >= 64:
            _PEERS.clear()  # many horizons / steps in turn: start over
        peers = _PEERS.setdefault(rkey, {})
        peers[mine] = (memo.serial, weakref.ref(self))
        if hit is None:
            r = plan.agent.shape[0]
            others = []
            for key, (serial, ref) in list(peers.items()):
                other = ref()
                if other is None or serial < memo.serial - 1:
                    del peers[key]
                elif key != mine and serial == memo.serial - 1 and other.window == self.window:
                    others.append((key, other))  # predicted the previous scene, not this one
            if not others or (1 + len(others)) * r >= _SOA_MIN_ROWS:
                return False
            gains = [self._row_gains(plan), *(o._row_gains(plan) for _, o in others)]
            gain = np.concatenate([g for g, _ in gains])
            if not np.all(gain == gain[:, :1]):
                return False  # per-component gains: no shared P, Q form, roll out alone
            noise = np.concatenate([np.broadcast_to(q, (r, 4)) for _, q in gains])
            copies = 1 + len(others)
            mean, cov = blend_rollout(
                np.tile(state[plan.agent], (copies, 1)),
                plan.route_batch(),
                dt,
                steps,
                gain,
                noise,
                np.tile(plan.hint, copies),
                self.window,
                route_index=np.tile(plan.route_index, copies),
            )
            mean_t, cov_t = mean.transpose(1, 0, 2), cov.transpose(1, 0, 2, 3)  # [T, R, ...]
            for i, (key, _) in enumerate(others, start=1):
                memo.rollouts[(rkey, key)] = (mean_t[:, i * r : (i + 1) * r],
                                              cov_t[:, i * r : (i + 1) * r])
            hit = (mean_t[:, :r], cov_t[:, :r])
        if out_rows is None:
            flat_mean[:] = hit[0]
            flat_cov[:] = hit[1]
        else:
            flat_mean[:, out_rows] = hit[0]
            flat_cov[:, out_rows] = hit[1]
        return True


# rollout key -> {blend key: (scene serial of its last prediction, the model)}
_PEERS: dict[tuple[object, ...], dict[tuple[object, ...], tuple[int, weakref.ref]]] = {}


class GaussianLaneKeeping(LaneFollowingPredictor):
    """`glk-cv`: Algorithm 1 with a CV fallback (see `LaneFollowingPredictor` for options)."""

    def __init__(self, **params: object) -> None:
        params.setdefault("blend", "glk")
        super().__init__(**params)  # type: ignore[arg-type]


@register("glk-cv")
def _make_glk(**params: object) -> Predictor:
    if "blend" in params or "max_modes" in params:
        raise TypeError("glk-cv fixes blend and max_modes; use glk-cv-mm for modes")
    return GaussianLaneKeeping(max_modes=1, **params)
