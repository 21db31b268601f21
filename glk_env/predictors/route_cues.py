"""Route likelihoods from cues observed at the issue time (issue 15 part 3).

The routes of one lane (straight / left / right at a fork) share their geometry up to the
fork, so the lane association (d and heading at the projection) cannot tell them apart. Three
cues can, each a Gaussian log-likelihood of the agent's state given that it follows route r;
everything is read at the issue instant t or before it (the yaw rate from `Scene.history`):

- **yaw** (rad/s): the measured yaw rate `omega` against the yaw rate route r asks for at the
  agent's speed, `omega_r = v * T_r(s0 - L b, s0 + L a) / L` with `T_r(s_1, s_2)` the route's
  heading change between two arc lengths (`RouteBatch.cum_turn`), the window
  `L = max(v (tau_b + tau_a), L_min)` split as `b = tau_b / (tau_b + tau_a)`,
  `a = 1 - b`: it looks `yaw_lookback_s` back (the measured yaw lags: the causal velocity
  estimate by ~0.3 s, the fit below by half its window) and `yaw_lookahead_s` ahead.
  `log L = -(omega - omega_r)^2 / (2 sigma_w^2)`. No cue for an agent without a yaw rate.
- **lateral** (m/s): the lateral velocity relative to the route tangent at the projection,
  `v_lat = v sin(psi - theta_r(s0))`, against the one that reaches route r's centre line a
  look-ahead `L_l = max(v tau_l, L_min)` ahead, `e = v (sin(psi - theta_r(s0)) - (Y_r - d) / L_l)`,
  where `Y_r = n_r(s0) . (P_r(s0 + L_l) - P_r(s0))` is how far the route bends sideways over
  `L_l` (`n_r` the left normal) and d the car's offset. `log L = -e^2 / (2 sigma_lat^2)`.
  It assumes the driver already heads for the chord to a point `tau_l` ahead, so it also
  penalises a car that follows a curve along its tangent.
- **speed** (m/s^2): the lateral acceleration route r would ask for, if the car braked at
  `b` from now on, `a_r = max_k |kappa_r(s_k)| max(v^2 - 2 b (s_k - s0), 0)` over points
  `s_k = s0 + k w / 2` up to `s0 + v tau_v`, with the curvature smoothed over `w`,
  `kappa_r(s) = T_r(s - w/2, s + w/2) / w`. Drivers keep their lateral acceleration small:
  `log L = -a_r^2 / (2 sigma_a^2)` (a half-normal), so a fast car is less likely on the
  sharper curve and a slow one barely prefers either.

Combined with the association prior (`glk_env.predictors.lane_plan`):

    p(r) ~ exp(-score(lane_r) / 2) / n_routes(lane_r) * exp(sum_c log L_c(r))

normalised over the agent's kept modes. At standstill every cue is 0 for every route
(`omega_r`, `v_lat`, `Y_r`, `a_r` all vanish with v), so the probabilities are the
association's equal split; so are they for a single route, and for mirror-symmetric forks
observed straight on. All three are invariant to a rotation or translation of the scene
(differences of headings, distances along and across the route).

Every cue's Gaussian is made robust, `log L = log(eps + (1 - eps) exp(-z^2 / 2))` with
`eps = floor = 0.2`: a cue can lower a route's odds by at most 1 / eps = 5, so one
misleading cue cannot rule a route out (the mixture NLL pays for that). Defaults
(docs/models.md): only `yaw` is on (`DEFAULT_CUES`); `sigma_w = 0.15 rad/s`,
`tau_b = 1 s`, `tau_a = 0`, `L_min = 5 m` (the window lies behind the car, as the measured
yaw rate lags: ~0.35 s of causal velocity estimate plus half the 0.5 s fit), the yaw rate
fitted over `yaw_window_s = 0.5 s` of history; `sigma_lat = 0.5 m/s`, `tau_l = 3 s`;
`sigma_a = 2.5 m/s^2`, `b = 2 m/s^2`, `tau_v = 3 s`, `w = 5 m`.
`route_loglik` runs the compiled kernel (`loglik_rows`); `backend="numpy"` the
readable reference `route_loglik_reference` (equal to ~1e-12, tested).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from glk_env.geometry import kernels
from glk_env.geometry.routes import RouteBatch, frenet_to_cartesian, locate_on_routes
from glk_env.predictors.params import BACKENDS, check_choice, check_number
from glk_env.scene import AgentHistory, wrap_angle

__all__ = [
    "CUES",
    "DEFAULT_CUES",
    "ROUTE_MODELS",
    "RouteCues",
    "loglik_rows",
    "route_loglik",
    "route_loglik_reference",
    "yaw_rate",
    "yaw_window_steps",
]

CUES: tuple[str, ...] = ("yaw", "lateral", "speed")
ROUTE_MODELS: tuple[str, ...] = ("cues", "equal")
"""`"cues"` (default): the routes ranked by the cues; `"equal"`: the split before issue 15
(a lane's routes share its probability equally, one-mode models take the straightest)."""

_SCALES = ("yaw_scale", "lateral_scale", "accel_scale")
DEFAULT_CUES: tuple[str, ...] = ("yaw",)
"""The cues on by default: on the shipped recordings `lateral` and `speed` made the most
probable mode worse (docs/models.md, "Route probabilities"); they stay options."""


@dataclass(frozen=True)
class RouteCues:
    """Which cues rank the routes, and their scales (module docstring for the equations).

    Attributes:
        cues: the cues used, a subset of `CUES` (() = none: the association's split).
        yaw_scale: sigma_w, rad/s.  yaw_window_s: history fitted for the yaw rate, s.
        yaw_lookback_s, yaw_lookahead_s: tau_b, tau_a, s.  min_window_m: L_min, m.
        lateral_scale: sigma_lat, m/s.  lateral_lookahead_s: tau_l, s.
        accel_scale: sigma_a, m/s^2.  brake_decel: b, m/s^2.  speed_lookahead_s: tau_v, s.
        curvature_window_m: w, m.
        floor: epsilon in [0, 1], the weight of the uninformative part of every cue's
            likelihood (`log L = log(eps + (1 - eps) exp(-z^2 / 2))`).
    """

    cues: tuple[str, ...] = DEFAULT_CUES
    yaw_scale: float = 0.15
    yaw_window_s: float = 0.5
    yaw_lookback_s: float = 1.0
    yaw_lookahead_s: float = 0.0
    min_window_m: float = 5.0
    lateral_scale: float = 0.5
    lateral_lookahead_s: float = 3.0
    accel_scale: float = 2.5
    brake_decel: float = 2.0
    speed_lookahead_s: float = 3.0
    curvature_window_m: float = 5.0
    floor: float = 0.2

    def __post_init__(self) -> None:
        cues = self.cues
        if isinstance(cues, str):
            cues = tuple(c.strip() for c in cues.split(",") if c.strip())
        if not isinstance(cues, tuple) or any(c not in CUES for c in cues):
            raise ValueError(f"route_cues.cues must be a subset of {CUES}, got {self.cues!r}")
        object.__setattr__(self, "cues", tuple(c for c in CUES if c in cues))
        for f in dataclasses.fields(self):
            if f.name == "cues":
                continue
            lo_closed = f.name in ("yaw_lookback_s", "yaw_lookahead_s", "brake_decel", "floor")
            hi = 1.0 if f.name == "floor" else np.inf
            check_number(f"route_cues.{f.name}", getattr(self, f.name), hi=hi,
                         closed_lo=lo_closed)
        if self.yaw_lookback_s + self.yaw_lookahead_s <= 0:
            raise ValueError("route_cues: yaw_lookback_s + yaw_lookahead_s must be > 0 s")

    def weights(self) -> np.ndarray:
        """`[3]` 1 / sigma^2 of (yaw, lateral, speed); 0 for a cue that is off."""
        return np.array([
            1.0 / getattr(self, scale) ** 2 if cue in self.cues else 0.0
            for cue, scale in zip(CUES, _SCALES, strict=True)
        ])

    def kernel_args(self) -> tuple[float, float, float, float, float, float, float, float]:
        """The scalars `loglik_rows` reads after the weights."""
        return (self.yaw_lookback_s, self.yaw_lookahead_s, self.min_window_m,
                self.lateral_lookahead_s, self.brake_decel, self.speed_lookahead_s,
                self.curvature_window_m, self.floor)


def yaw_window_steps(history_steps: int, dt: float, window_s: float) -> int:
    """The history steps the yaw-rate fit reads: the newest and those within `window_s` (s)
    of it, at least 2, at most `history_steps` (steps `dt` s apart)."""
    return min(history_steps, max(2, math.floor(window_s / dt + 1e-9) + 1))


def yaw_rate(
    history: AgentHistory | None, valid: np.ndarray, window_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """`(omega [N] rad/s, known [N] bool)`: the least-squares slope of the heading over the
    last `window_s` of history (the newest step, the scene's instant, included).

    `omega = sum (t_k - t_bar)(u_k - u_bar) / sum (t_k - t_bar)^2` over the valid steps k of
    the window, `u_k = wrap(theta_k - theta_newest)` (unwrapped around the newest heading).
    Known when the newest step and at least one other are valid; else omega = 0.
    """
    n = valid.shape[0]
    if history is None or history.num_steps < 2 or n == 0:
        return np.zeros(n), np.zeros(n, bool)
    h = history.num_steps
    k = yaw_window_steps(h, history.dt, window_s)
    ok = history.valid[:, h - k:] & valid[:, None]
    t = (np.arange(k) - (k - 1)) * history.dt
    head = np.where(history.valid[:, h - k:], history.heading[:, h - k:], 0.0)
    u = wrap_angle(head - head[:, -1:])
    w = ok.astype(np.float64)
    count = w.sum(axis=1)
    safe = np.maximum(count, 1.0)
    t_bar = (w * t).sum(axis=1) / safe
    u_bar = (w * u).sum(axis=1) / safe
    sxx = (w * (t - t_bar[:, None]) ** 2).sum(axis=1)
    sxy = (w * (t - t_bar[:, None]) * (u - u_bar[:, None])).sum(axis=1)
    known = ok[:, -1] & (count >= 2) & (sxx > 0)
    return np.where(known, sxy / np.where(known, sxx, 1.0), 0.0), known


def _turn_between(routes: RouteBatch, rows: np.ndarray, s_a: np.ndarray,
                  s_b: np.ndarray) -> np.ndarray:
    """`[Q]` rad, T_r(s_a, s_b): cum_turn at the segment of s_b minus at that of s_a."""
    kseg = routes.seg_length.shape[1]
    fa = rows * kseg + locate_on_routes(routes, s_a, route_index=rows)
    fb = rows * kseg + locate_on_routes(routes, s_b, route_index=rows)
    return routes.cum_turn[fb] - routes.cum_turn[fa]


def route_loglik_reference(
    cues: RouteCues, routes: RouteBatch, route_row: np.ndarray, s0: np.ndarray,
    d: np.ndarray, speed: np.ndarray, heading: np.ndarray, omega: np.ndarray,
    known: np.ndarray,
) -> np.ndarray:
    """`[Q]` sum of the cues' log-likelihoods of Q (agent, route) rows, in numpy.

    Args: `route_row [Q]` rows of `routes`; `s0 [Q]` m the agent's arc length on it and
    `d [Q]` m its lateral offset (left positive);
    `speed [Q]` m/s, `heading [Q]` rad, `omega [Q]` rad/s, `known [Q]` of the row's agent.
    """
    w_yaw, w_lat, w_speed = cues.weights()
    rows = np.asarray(route_row, dtype=np.int64)
    out = np.zeros(rows.shape[0])
    if rows.shape[0] == 0 or routes.seg_length.shape[1] == 0:
        return out
    v = np.asarray(speed, dtype=np.float64)
    th0 = frenet_to_cartesian(routes, s0, route_index=rows)[1]
    if w_yaw > 0:
        tb, ta = cues.yaw_lookback_s, cues.yaw_lookahead_s
        length = np.maximum(v * (tb + ta), cues.min_window_m)  # L
        back = length * tb / (tb + ta)
        turn = _turn_between(routes, rows, s0 - back, s0 - back + length)
        omega_r = v * turn / length  # omega_r = v T_r / L
        out += np.where(known, _robust(w_yaw * (omega - omega_r) ** 2, cues.floor), 0.0)
    if w_lat > 0:
        reach = np.maximum(v * cues.lateral_lookahead_s, cues.min_window_m)  # L_l
        foot = frenet_to_cartesian(routes, s0, route_index=rows)[0]
        ahead = frenet_to_cartesian(routes, s0 + reach, route_index=rows)[0]
        # Y_r = n_r(s0) . (P_r(s0 + L_l) - P_r(s0)), n = (-sin, cos) the left normal
        side = -np.sin(th0) * (ahead[:, 0] - foot[:, 0]) + np.cos(th0) * (ahead[:, 1] - foot[:, 1])
        e = v * (np.sin(heading - th0) - (side - d) / reach)
        out += _robust(w_lat * e**2, cues.floor)
    if w_speed > 0:
        out += _robust(w_speed * _lateral_accel_reference(cues, routes, rows, s0, v) ** 2,
                       cues.floor)
    return out


def _robust(z2: np.ndarray, floor: float) -> np.ndarray:
    """`log(eps + (1 - eps) exp(-z^2 / 2))`, the robust Gaussian log-likelihood (the plain
    Gaussian's `-z^2 / 2` at eps = 0, no cue at eps = 1)."""
    if floor <= 0.0:
        return -0.5 * z2
    if floor >= 1.0:
        return np.zeros_like(z2)
    return np.log(floor + (1.0 - floor) * np.exp(-0.5 * z2))


@njit(cache=True, nogil=True, inline="always")
def _robust1(z2: float, floor: float) -> float:
    """`_robust` of one value."""
    if floor <= 0.0:
        return -0.5 * z2
    if floor >= 1.0:
        return 0.0
    return math.log(floor + (1.0 - floor) * math.exp(-0.5 * z2))


def _lateral_accel_reference(cues: RouteCues, routes: RouteBatch, rows: np.ndarray,
                             s0: np.ndarray, v: np.ndarray) -> np.ndarray:
    """`[Q]` m/s^2, a_r = max_k |kappa_r(s_k)| max(v^2 - 2 b (s_k - s0), 0)."""
    half = 0.5 * cues.curvature_window_m
    count = np.floor(v * cues.speed_lookahead_s / half + 1e-9).astype(np.int64)  # last k
    a_r = np.zeros(rows.shape[0])
    for k in range(int(count.max()) + 1 if count.size else 0):
        on = k <= count
        s_k = s0 + k * half
        kappa = np.abs(_turn_between(routes, rows, s_k - half, s_k + half)) / (2.0 * half)
        v2 = np.maximum(v * v - 2.0 * cues.brake_decel * (k * half), 0.0)
        a_r = np.where(on, np.maximum(a_r, kappa * v2), a_r)
    return a_r


@njit(cache=True, nogil=True, inline="always")
def _turn(s_a: float, s_b: float, s0: np.ndarray, ln: np.ndarray, turn: np.ndarray, lo: int,
          hi: int, hint: int) -> float:
    fa = kernels.locate(s_a, s0, ln, lo, hi, hint, 0)
    fb = kernels.locate(s_b, s0, ln, lo, hi, hint, 0)
    return turn[fb] - turn[fa]


@njit(cache=True, nogil=True)
def loglik_rows(
    route_row: np.ndarray, s_agent: np.ndarray, d_agent: np.ndarray, speed: np.ndarray,
    heading: np.ndarray,
    omega: np.ndarray, known: np.ndarray, ax: np.ndarray, ay: np.ndarray, ux: np.ndarray,
    uy: np.ndarray, ln: np.ndarray, s0: np.ndarray, seg_heading: np.ndarray,
    turn: np.ndarray, lo_row: np.ndarray, hi_row: np.ndarray, weights: np.ndarray,
    tb: float, ta: float, min_window: float, tl: float, brake: float, tv: float,
    window: float, floor: float, out: np.ndarray,
) -> None:
    """`route_loglik_reference`, one row at a time (same formulas, same order)."""
    w_yaw, w_lat, w_speed = weights[0], weights[1], weights[2]
    half = 0.5 * window
    for q in range(route_row.shape[0]):
        lo, hi = lo_row[route_row[q]], hi_row[route_row[q]]
        s, v = s_agent[q], speed[q]
        f0 = kernels.locate(s, s0, ln, lo, hi, lo, 0)
        th0 = seg_heading[f0]
        ll = 0.0
        if w_yaw > 0:
            length = max(v * (tb + ta), min_window)
            back = length * tb / (tb + ta)
            omega_r = v * _turn(s - back, s - back + length, s0, ln, turn, lo, hi, f0) / length
            if known[q]:
                ll += _robust1(w_yaw * (omega[q] - omega_r) ** 2, floor)
        if w_lat > 0:
            reach = max(v * tl, min_window)
            fx, fy, _, _ = kernels.place(s, f0, ax, ay, ux, uy, s0)
            fa = kernels.locate(s + reach, s0, ln, lo, hi, f0, 0)
            px, py, _, _ = kernels.place(s + reach, fa, ax, ay, ux, uy, s0)
            side = -math.sin(th0) * (px - fx) + math.cos(th0) * (py - fy)
            e = v * (math.sin(heading[q] - th0) - (side - d_agent[q]) / reach)
            ll += _robust1(w_lat * e**2, floor)
        if w_speed > 0:
            last = math.floor(v * tv / half + 1e-9)
            a_r = 0.0
            for k in range(last + 1):
                s_k = s + k * half
                kappa = abs(_turn(s_k - half, s_k + half, s0, ln, turn, lo, hi, f0)) / (2.0 * half)
                a_r = max(a_r, kappa * max(v * v - 2.0 * brake * (k * half), 0.0))
            ll += _robust1(w_speed * a_r**2, floor)
        out[q] = ll


def route_loglik(
    cues: RouteCues, routes: RouteBatch, route_row: np.ndarray, s0: np.ndarray,
    d: np.ndarray, speed: np.ndarray, heading: np.ndarray, omega: np.ndarray,
    known: np.ndarray, backend: str = "numba",
) -> np.ndarray:
    """`[Q]` the cues' summed log-likelihood of each (agent, route) row (arguments as
    `route_loglik_reference`): the compiled `loglik_rows`, or the reference with
    `backend="numpy"`."""
    check_choice("backend", backend, BACKENDS)
    rows = np.ascontiguousarray(route_row, dtype=np.int64)
    q = rows.shape[0]
    def column(a: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(np.broadcast_to(np.asarray(a, dtype=np.float64), (q,)))

    s_, d_, v_, h_, w_ = (column(a) for a in (s0, d, speed, heading, omega))
    ok = np.ascontiguousarray(np.broadcast_to(np.asarray(known, dtype=np.bool_), (q,)))
    if not cues.cues:
        return np.zeros(q)
    if backend == "numpy" or q == 0 or routes.seg_length.shape[1] == 0:
        return route_loglik_reference(cues, routes, rows, s_, d_, v_, h_, w_, ok)
    pk = routes.packed
    out = np.empty(q)
    tb, ta, min_window, tl, brake, tv, window, floor = cues.kernel_args()
    loglik_rows(rows, s_, d_, v_, h_, w_, ok, pk.ax, pk.ay, pk.ux, pk.uy, pk.ln, pk.s0,
                 pk.heading, routes.cum_turn, pk.lo, pk.hi, cues.weights(), tb, ta,
                 min_window, tl, brake, tv, window, floor, out)
    return out
