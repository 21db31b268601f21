"""`cv-turn`: constant speed with a decaying yaw rate (paper, Extensions "Curvature").

The yaw increment comes from the last two valid history headings,
`dtheta = wrap(theta_t - theta_{t-1}) * dt / history.dt` (rescaled to the prediction step).
If |dtheta| > eps the heading turns with decay d per step,

    theta_{t+i+1} = theta_{t+i} + d^i dtheta,      0 <= d <= 1,

at constant speed: x_{i+1} = x_i + v_i dt, v_{i+1} = Rot(d^i dtheta) v_i. This map is linear
in the state for fixed increments, F_i = [[I, dt I], [0, Rot_i]], so the covariance is
Sigma_{i+1} = F_i Sigma_i F_i^T + Sigma_cv (Sigma_0 = 0). Agents without two valid history
steps (or with |dtheta| <= eps) are plain CV.
"""

from __future__ import annotations

import numpy as np

from glk_env.predictors.base import Prediction, Predictor, register, time_grid
from glk_env.predictors.cv import (
    DEFAULT_SIGMA_CV2,
    as_variances,
    empty_prediction,
    finish_unimodal,
    kernel_inputs,
    output_rows,
    scene_state,
)
from glk_env.predictors.params import BACKENDS, check_choice, check_number
from glk_env.predictors.rollout_kernels import turn_rows
from glk_env.scene import Scene, wrap_angle

__all__ = [
    "DEFAULT_DECAY",
    "DEFAULT_YAW_EPS",
    "ConstantVelocityTurn",
    "turn_moments",
    "turn_rollout",
    "yaw_step",
]

DEFAULT_DECAY = 0.9  # per prediction step
DEFAULT_YAW_EPS = 1e-3  # rad per prediction step


def yaw_step(scene: Scene, dt: float, eps: float = DEFAULT_YAW_EPS) -> np.ndarray:
    """`[N]` rad, the yaw increment per prediction step `dt` s (0 without usable history)."""
    n = scene.num_agents
    hist = scene.history
    if hist is None or hist.num_steps < 2 or n == 0:
        return np.zeros(n)
    ok = hist.valid[:, -1] & hist.valid[:, -2] & scene.valid
    dth = wrap_angle(np.nan_to_num(hist.heading[:, -1] - hist.heading[:, -2]))
    dth = np.where(ok, dth, 0.0) * (dt / hist.dt)
    return np.where(np.abs(dth) > eps, dth, 0.0)


def turn_moments(
    state: np.ndarray,
    dtheta: np.ndarray,
    dt: float,
    steps: int,
    decay: float = DEFAULT_DECAY,
    sigma_cv2: float | np.ndarray = DEFAULT_SIGMA_CV2,
    out_mean: np.ndarray | None = None,
    out_cov: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Mean `[R, T, 4]` and covariance `[R, T, 4, 4]` of the decaying turn, states `[R, 4]`."""
    x = np.array(state, dtype=np.float64)
    r = x.shape[0]
    q = as_variances(sigma_cv2, r, "sigma_cv2")
    mean = np.empty((r, steps, 4)) if out_mean is None else out_mean
    cov = np.empty((r, steps, 4, 4)) if out_cov is None else out_cov
    f = np.zeros((r, 4, 4))
    f[:, 0, 0] = f[:, 1, 1] = 1.0
    f[:, 0, 2] = f[:, 1, 3] = dt
    sig = np.zeros((r, 4, 4))
    qdiag = np.zeros((r, 4, 4))
    qdiag[:, np.arange(4), np.arange(4)] = q
    for i in range(steps):
        delta = (decay**i) * dtheta  # theta_{t+i+1} = theta_{t+i} + d^i dtheta
        c, s = np.cos(delta), np.sin(delta)
        f[:, 2, 2], f[:, 2, 3], f[:, 3, 2], f[:, 3, 3] = c, -s, s, c
        x = np.einsum("rij,rj->ri", f, x)
        sig = f @ sig @ f.transpose(0, 2, 1) + qdiag  # Sigma = F Sigma F^T + Sigma_cv
        mean[:, i] = x
        cov[:, i] = sig
    return mean, cov


def turn_rollout(
    state: np.ndarray,
    dtheta: np.ndarray,
    dt: float,
    steps: int,
    decay: float,
    sigma_cv2: float | np.ndarray,
    out_mean: np.ndarray,
    out_cov: np.ndarray,
    out_rows: np.ndarray,
    backend: str = "numba",
) -> None:
    """The decaying turn of rows `state [R, 4]` into rows `out_rows [R]` of
    `out_mean [Q, T, 4]`, `out_cov [Q, T, 4, 4]`: the compiled `rollout_kernels.turn_rows`
    or, with `backend="numpy"`, the reference `turn_moments`."""
    x, rows, q = kernel_inputs(state, out_rows, sigma_cv2)
    dth = np.array(np.asarray(dtheta).reshape(x.shape[0]), dtype=np.float64)
    if backend == "numpy":
        out_mean[rows], out_cov[rows] = turn_moments(x, dth, dt, steps, decay, sigma_cv2)
        return
    turn_rows(x, dth, float(decay), float(dt), int(steps), q, out_mean, out_cov, rows)


class ConstantVelocityTurn(Predictor):
    """`cv-turn`. Args: decay d in [0, 1], eps rad, sigma_cv2 per-step variance, backend
    "numba" (compiled, default) or "numpy" (the reference, for debugging)."""

    def __init__(
        self,
        decay: float = DEFAULT_DECAY,
        eps: float = DEFAULT_YAW_EPS,
        sigma_cv2: float | np.ndarray = DEFAULT_SIGMA_CV2,
        backend: str = "numba",
    ) -> None:
        self.decay = check_number("decay", decay, 0.0, 1.0, closed_lo=True)
        self.eps = check_number("eps", eps, 0.0, closed_lo=True)
        self.sigma_cv2 = as_variances(sigma_cv2, 1, "sigma_cv2")[0].copy()
        self.backend = check_choice("backend", backend, BACKENDS)

    def predict(self, scene: Scene, horizon_s: float, dt: float) -> Prediction:
        times = time_grid(horizon_s, dt)
        pred = empty_prediction(scene, times, 1, self.name or "cv-turn")
        mean, cov = output_rows(pred)
        turn_rollout(scene_state(scene), yaw_step(scene, dt, self.eps), dt, times.shape[0],
                     self.decay, self.sigma_cv2, mean, cov, np.arange(scene.num_agents),
                     self.backend)
        return finish_unimodal(pred, scene)


@register("cv-turn")
def _make_cv_turn(**params: object) -> Predictor:
    return ConstantVelocityTurn(**params)  # type: ignore[arg-type]
