"""Constant velocity (CV), the paper's eq. cv_model, with its Gaussian covariance.

    X_t = A X_{t-1} + eps_cv,   A = [[1, 0, dt, 0], [0, 1, 0, dt], [0, 0, 1, 0], [0, 0, 0, 1]]
    mu_t = A mu_{t-1},          Sigma_t = A Sigma_{t-1} A^T + Sigma_cv,   Sigma_0 = 0

Variances are per prediction step, like the paper's constant sigma^2 (the paper gives no
values), applied as m^2 to positions and (m/s)^2 to velocities. With Sigma_0 = 0 and a
diagonal Sigma_cv = diag(q_p, q_p, q_v, q_v) per axis the recursion has the closed form used
below (t = 1..T steps):

    V_t = t q_v,   C_t = dt q_v t (t - 1) / 2,   P_t = t q_p + dt^2 q_v (t - 1) t (2t - 1) / 6

(P: position variance, C: position-velocity covariance, V: velocity variance).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from glk_env.predictors.base import Prediction, Predictor, register, time_grid
from glk_env.predictors.params import BACKENDS, check_choice
from glk_env.predictors.rollout_kernels import cv_rows
from glk_env.scene import Scene

__all__ = [
    "CV_MODEL_SIGMA_CV2",
    "DEFAULT_SIGMA_CV2",
    "ConstantVelocity",
    "as_variances",
    "cv_moments",
    "cv_rollout",
    "cv_transition",
    "empty_prediction",
    "finish_unimodal",
    "kernel_inputs",
    "output_rows",
    "scene_state",
    "scene_state_reference",
]

DEFAULT_SIGMA_CV2 = 0.2  # per step, m^2 and (m/s)^2; at dt = 0.1 s: ~12 m std after 6 s
# The `cv` model's own default: the maximum-likelihood fit (glk-fit, scalar) on the shipped
# synthetic recording, 0.107, rounded; it lowers the held-out NLL on the AV2 scenario too
# (docs/models.md, experiments/results/calibration_cross.md). The blends keep DEFAULT_SIGMA_CV2.
CV_MODEL_SIGMA_CV2 = 0.11


def cv_transition(dt: float) -> np.ndarray:
    """`[4, 4]` the constant-velocity transition A of eq. cv_model for step `dt` s."""
    a = np.eye(4)
    a[0, 2] = a[1, 3] = dt
    return a


def as_variances(value: float | np.ndarray, rows: int, name: str) -> np.ndarray:
    """A scalar, `[4]` or `[R, 4]` per-step variance -> `[R, 4]`; ValueError naming `name`.

    Variances must be finite and > 0 (zero would make the GLK blend 0/0).
    """
    return np.broadcast_to(_variances(value, rows, name), (rows, 4))


def _variances(value: float | np.ndarray, rows: int, name: str) -> np.ndarray:
    """`as_variances` before the broadcast: float64 `[4]` or `[R, 4]` (possibly `value`
    itself). Kept to few numpy calls: the CV rollouts check their variances every predict."""
    raw = np.asarray(value)
    if raw.dtype.kind not in "iuf":  # bools, strings, None, objects: not a variance
        raise ValueError(f"{name} must be a number or an array of numbers, got {value!r}")
    v = raw.astype(np.float64, copy=False)
    if v.ndim == 0:
        v = np.full(4, float(v))
    if v.shape not in ((4,), (rows, 4)):
        raise ValueError(f"{name} must be a scalar, [4] or [{rows}, 4], got shape {v.shape}")
    # finite and > 0 in one test: NaN and +-inf fail `0 < v < inf`
    if not ((v > 0) & (v < np.inf)).all():
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    return v


def cv_moments(
    state: np.ndarray,
    dt: float,
    steps: int,
    sigma_cv2: float | np.ndarray = DEFAULT_SIGMA_CV2,
    out_mean: np.ndarray | None = None,
    out_cov: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """CV mean `[R, T, 4]` and covariance `[R, T, 4, 4]` of states `[R, 4]` (m, m/s).

    `sigma_cv2`: scalar, `[4]` or `[R, 4]` per-step variances. `out_*` (optional) receive the
    result (any views of those shapes).
    """
    x = np.asarray(state, dtype=np.float64)
    r = x.shape[0]
    q = as_variances(sigma_cv2, r, "sigma_cv2")
    t = np.arange(1, steps + 1, dtype=np.float64)
    mean = np.empty((r, steps, 4)) if out_mean is None else out_mean
    # mu_t = A^t mu_0: positions move by t dt v, velocities stay.
    mean[:, :, 0:2] = x[:, None, 0:2] + (dt * t)[None, :, None] * x[:, None, 2:4]
    mean[:, :, 2:4] = x[:, None, 2:4]
    cov = np.empty((r, steps, 4, 4)) if out_cov is None else out_cov
    if r == 0:
        return mean, cov
    shared = bool(np.all(q == q[0]))
    qq = q[:1] if shared else q
    tp = t[None, :, None]
    qp, qv = qq[:, None, 0:2], qq[:, None, 2:4]
    p = tp * qp + dt * dt * qv * ((tp - 1) * tp * (2 * tp - 1) / 6.0)
    c = dt * qv * (tp * (tp - 1) / 2.0)
    v = tp * qv
    block = np.zeros((qq.shape[0], steps, 4, 4))
    for axis in (0, 1):
        block[:, :, axis, axis] = p[..., axis]
        block[:, :, axis, axis + 2] = c[..., axis]
        block[:, :, axis + 2, axis] = c[..., axis]
        block[:, :, axis + 2, axis + 2] = v[..., axis]
    cov[:] = block  # one pass over the output (the same block for every row when shared)
    return mean, cov


def scene_state(scene: Scene) -> np.ndarray:
    """`[N, 4]` (x, y, vx, vy) with invalid agents zeroed (they may hold NaN).

    Compiled (`_finite_state`, one call per scene); `scene_state_reference` is the numpy
    spec it equals.
    """
    return _finite_state(scene.position, scene.velocity, scene.valid)


def scene_state_reference(scene: Scene) -> np.ndarray:
    """`scene_state` in numpy: `where(valid, nan_to_num(state), 0)`."""
    return np.where(scene.valid[:, None], np.nan_to_num(scene.state), 0.0)


_FLOAT_MAX = float(np.finfo(np.float64).max)


@njit(cache=True, nogil=True)
def _finite_state(position: np.ndarray, velocity: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """`[N, 4]` from `position, velocity [N, 2]`: 0 for invalid agents, else `nan_to_num`
    (NaN -> 0, +-inf -> +-float max) of each value."""
    n = position.shape[0]
    out = np.zeros((n, 4))
    for i in range(n):
        if not valid[i]:
            continue
        for k in range(4):
            x = position[i, k] if k < 2 else velocity[i, k - 2]
            if x != x:
                x = 0.0
            elif x > _FLOAT_MAX:
                x = _FLOAT_MAX
            elif x < -_FLOAT_MAX:
                x = -_FLOAT_MAX
            out[i, k] = x
    return out


def empty_prediction(
    scene: Scene, times: np.ndarray, modes: int, model: str,
    written: np.ndarray | None = None,
) -> Prediction:
    """A zero-filled `Prediction` for the scene's agents, `modes` modes, no valid mode.

    `mean [N, M, T, 4]` and `cov [N, M, T, 4, 4]` are C-contiguous, so `output_rows` views
    them as `[N M, T, ...]` rows that the compiled rollouts write into directly.
    `written [N, M]` bool (optional): the (agent, mode) rows the caller's rollouts write in
    full (every step); only the other rows are zero-filled (a rollout overwrites its rows
    anyway, and filling them first is a pass over the largest arrays of a prediction).
    """
    n, t = scene.num_agents, times.shape[0]
    if written is None:
        mean, cov = np.zeros((n, modes, t, 4)), np.zeros((n, modes, t, 4, 4))
    else:
        mean, cov = np.empty((n, modes, t, 4)), np.empty((n, modes, t, 4, 4))
        unwritten = ~np.asarray(written, dtype=bool).reshape(n, modes)
        if unwritten.any():
            mean[unwritten] = 0.0
            cov[unwritten] = 0.0
    return Prediction(
        ids=scene.ids.copy(),
        times=times,
        mean=mean,
        cov=cov,
        prob=np.zeros((n, modes)),
        valid=np.zeros((n, modes), bool),
        lane=np.full((n, modes), -1, np.int64),
        model=model,
    )


def output_rows(pred: Prediction) -> tuple[np.ndarray, np.ndarray]:
    """`(mean [N M, T, 4], cov [N M, T, 4, 4])` views of a prediction's outputs: row
    `agent * M + mode`. ValueError if the outputs are not C-contiguous (no view exists)."""
    n, m, t = pred.mean.shape[:3]
    if not (pred.mean.flags.c_contiguous and pred.cov.flags.c_contiguous):
        raise ValueError("output_rows: the prediction's mean / cov are not C-contiguous")
    return pred.mean.reshape(n * m, t, 4), pred.cov.reshape(n * m, t, 4, 4)


def kernel_inputs(
    state: np.ndarray, out_rows: np.ndarray, sigma_cv2: float | np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`(state [R, 4], out_rows [R], per-step variances [R, 4])` as fresh C-contiguous arrays
    (the one array type the compiled kernels are built for)."""
    x = np.array(state, dtype=np.float64, order="C")
    r = x.shape[0]
    rows = np.array(np.asarray(out_rows).reshape(r), dtype=np.int64)
    q = np.empty((r, 4))
    q[...] = _variances(sigma_cv2, r, "sigma_cv2")  # broadcast by assignment (cheaper)
    return x, rows, q


def cv_rollout(
    state: np.ndarray,
    dt: float,
    steps: int,
    sigma_cv2: float | np.ndarray,
    out_mean: np.ndarray,
    out_cov: np.ndarray,
    out_rows: np.ndarray,
    backend: str = "numba",
) -> None:
    """CV of rows `state [R, 4]` into rows `out_rows [R]` of `out_mean [Q, T, 4]`,
    `out_cov [Q, T, 4, 4]`: the compiled `rollout_kernels.cv_rows` or, with
    `backend="numpy"`, the reference `cv_moments`."""
    x, rows, q = kernel_inputs(state, out_rows, sigma_cv2)
    if backend == "numpy":
        out_mean[rows], out_cov[rows] = cv_moments(x, dt, steps, sigma_cv2)
        return
    cv_rows(x, float(dt), int(steps), q, out_mean, out_cov, rows)


class ConstantVelocity(Predictor):
    """`cv`: constant velocity with Gaussian noise; M = 1, lane = -1 for every agent.

    Args:
        sigma_cv2: per-step variance, scalar or `[4]` (px, py, vx, vy), m^2 / (m/s)^2
            (default `CV_MODEL_SIGMA_CV2`, fitted on the synthetic recording).
        backend: "numba" (compiled, default) or "numpy" (the reference, for debugging).
    """

    def __init__(
        self, sigma_cv2: float | np.ndarray = CV_MODEL_SIGMA_CV2, backend: str = "numba"
    ) -> None:
        self.sigma_cv2 = as_variances(sigma_cv2, 1, "sigma_cv2")[0].copy()
        self.backend = check_choice("backend", backend, BACKENDS)

    def predict(self, scene: Scene, horizon_s: float, dt: float) -> Prediction:
        times = time_grid(horizon_s, dt)
        n = scene.num_agents
        # every row is written by the rollout (invalid agents' zeroed by finish_unimodal):
        # no zero fill first
        pred = empty_prediction(scene, times, 1, self.name or "cv", np.ones((n, 1), bool))
        mean, cov = output_rows(pred)
        cv_rollout(scene_state(scene), dt, times.shape[0], self.sigma_cv2, mean, cov,
                   np.arange(n), self.backend)
        return finish_unimodal(pred, scene)


def finish_unimodal(pred: Prediction, scene: Scene) -> Prediction:
    """Mark a single-mode prediction valid (prob 1) where the agent is, zeros elsewhere."""
    pred.valid[:, 0] = scene.valid
    pred.prob[:, 0] = scene.valid
    mask = ~scene.valid
    if mask.any():
        pred.mean[mask] = 0.0
        pred.cov[mask] = 0.0
    return pred


@register("cv")
def _make_cv(**params: object) -> Predictor:
    return ConstantVelocity(**params)  # type: ignore[arg-type]
