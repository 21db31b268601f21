"""The GLK blend: Theorem 1 / Algorithm 1 as batched step kernels over routes.

Pure step functions (used by `glk-cv`, `ls-cv` and their `-mm` variants through
`glk_env.predictors.glk`, and by the IDM variants, which rescale the velocity part of mu to
the IDM speed before each call):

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
"""

from __future__ import annotations

import numpy as np

from glk_env.geometry.routes import (
    DEFAULT_WINDOW,
    TIE_TOLERANCE_M2,
    RouteBatch,
    _flat,
    _locate,
    _place,
    _project_window,
    _rows,
    clamped_sq_distance,
)
from glk_env.predictors.cv import DEFAULT_SIGMA_CV2, as_variances, cv_transition

__all__ = [
    "DEFAULT_SIGMA_LS2",
    "STANDSTILL_SPEED",
    "blend_rollout",
    "glk_gain",
    "glk_jacobian",
    "glk_rollout",
    "glk_step",
    "lane_snap_step",
]

DEFAULT_SIGMA_LS2 = 1.8  # per step; with sigma_cv2 = 0.2: K = 0.1
STANDSTILL_SPEED = 1e-6  # m/s, below it grad_g uses the lane direction for v / |v|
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
    ex, ey = _velocity_direction(vx, vy, speed, c, s)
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
    seg_hint: np.ndarray | None,
    window: int,
    out_mu: np.ndarray,
    out_sigma: np.ndarray,
    work: _Work,
) -> np.ndarray:
    """One blend step of `glk_step` (noise and covariance state in `work`)."""
    g, c, s, seg, speed = _snap(mu, track, dt, seg_hint, window, work.g)
    # mu_cv = A mu
    cv = work.cv
    cv[:] = mu
    cv[:, 0:2] += dt * mu[:, 2:4]
    # mu_t = (I - K) A mu + K g(mu) = A mu + K (g - A mu)
    np.subtract(g, cv, out=g)
    g *= gain
    np.add(cv, g, out=out_mu)
    _covariance_step(work, mu, sigma, c, s, speed, dt, out_sigma)
    return seg


def _covariance_step(
    work: _Work,
    mu: np.ndarray,
    sigma: np.ndarray,
    c: np.ndarray,
    s: np.ndarray,
    speed: np.ndarray,
    dt: float,
    out_sigma: np.ndarray | None,
) -> None:
    """Sigma_t = M Sigma_{t-1} M^T + Sigma, M = (I - K) A + K grad_g(mu), into `out_sigma`
    (which may be None on the SoA path only: then just `work.soa` is updated).

    `(c, s)` is the lane direction at the projection of `mu [R, 4]`, `speed [R]` its |v|.
    With the SoA state (`work.soa`, scalar K) the update runs on its `[10, R]` unique entries
    via M = A blockdiag(P, Q); otherwise on `[R, 4, 4]` matrices (`sigma` the prior).
    """
    if work.soa is not None:
        assert work.k_scalar is not None
        ex, ey = _velocity_direction(mu[:, 2], mu[:, 3], speed, c, s)
        work.soa = _cov_step_scalar_soa(
            work.soa, c, s, ex, ey, work.k_scalar, dt, work.noise_rows
        )
        if out_sigma is not None:  # None: the caller writes the SoA state where it belongs
            _soa_to_matrix(work.soa, out_sigma)
        return
    assert out_sigma is not None
    if work.k_scalar is not None:
        m, mt = _blend_matrix_scalar(c, s, mu[:, 2], mu[:, 3], speed, dt, work.k_scalar, work)
    else:
        m = _blend_matrix(c, s, mu, dt, speed, work)
        mt = work.mt
        mt[:] = m.transpose(0, 2, 1)  # a contiguous M^T: matmul on strided views is slower
    _cov_update(m, mt, sigma, work, out_sigma)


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
        mu, sigma, track, dt, gain, hint, window, out_mu, out_sigma, _Work(r, dt, gain, noise)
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
    _, _, along, ex = clamped_sq_distance(mu[:, 0:1], mu[:, 1:2], ax, ay, ux, uy, ln)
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
    out_sigma: np.ndarray | None,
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
    _, _, along, ex = clamped_sq_distance(mu[:, 0], mu[:, 1], ax, ay, ux, uy, ln)  # [W, R]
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
    out_sigma: np.ndarray | None,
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
    # (cos, sin) theta_l at the projection point
    _covariance_step(work, mu, sigma, chosen[2], chosen[3], speed, dt, out_sigma)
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


_MAX_RUNS = 32  # more runs of consecutive output rows than this: one scatter instead


def _row_runs(rows: np.ndarray, cov: np.ndarray) -> list[tuple[int, int, int]] | None:
    """`rows [R]` as runs `(first output row, first rollout row, length)` of consecutive rows,
    or None when there are more than `_MAX_RUNS` or the output's time blocks are not
    contiguous (`cov [Q, T, 4, 4]`)."""
    if rows.size == 0 or not cov[:, 0].flags.c_contiguous:
        return None
    cut = np.flatnonzero(np.diff(rows) != 1) + 1
    if cut.size >= _MAX_RUNS:
        return None
    starts = np.concatenate([[0], cut])
    ends = np.concatenate([cut, [rows.size]])
    return [(int(rows[a]), int(a), int(b - a)) for a, b in zip(starts, ends, strict=True)]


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
    # rows_out as a few contiguous runs: slice copies instead of a scatter, and the SoA
    # state written straight into its rows (one pass over the output instead of two)
    runs = _row_runs(rows_out, cov) if rows_out is not None else None
    soa_direct = runs is not None and work.soa is not None
    sig_next, mu_next = np.empty((r, 4, 4)), np.empty((r, 4))
    for t in range(steps):
        if time_major:
            # each step writes its contiguous block in place and the next step reads it
            # back as its prior (batched matmul on strided views is much slower)
            out_mu, out_sigma = mean[:, t], cov[:, t]
        else:
            out_mu, out_sigma = mu_next, (None if soa_direct else sig_next)
        if deferred:
            fhint = _lean_step(lean, t, mu_prev, fhint, full, out_mu)
        else:
            fhint = _wide_step(lean, mu_prev, sig_prev, fhint, full, out_mu, out_sigma)
        full = False
        if time_major:
            mu_prev, sig_prev = out_mu, out_sigma
            continue
        if runs is not None:
            for dst, src, n in runs:
                mean[dst : dst + n, t] = mu_next[src : src + n]
                if soa_direct:
                    assert work.soa is not None
                    _soa_to_matrix(work.soa[:, src : src + n], cov[dst : dst + n, t])
                elif not deferred:
                    cov[dst : dst + n, t] = sig_next[src : src + n]
        elif rows_out is not None:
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
