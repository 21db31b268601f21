"""Lane snapping with constant velocity (LS-CV): constant velocity in Frenet coordinates.

    mu_t = g(mu_{t-1})                          (eq. ls-cv without the noise)
    Sigma_t = grad_g Sigma_{t-1} grad_g^T + Sigma_ls,   Sigma_0 = 0

i.e. GLK with K = I (`glk_env.predictors.blend.blend_rollout`). Agents without a usable lane
fall back to CV (lane = -1).

Defaults of `ls-cv` (per step): sigma_ls2 = 11, and sigma_cv2 = 0.027 for its CV fallback: the
maximum-likelihood fit (glk-fit, scalar) on the shipped synthetic recording (11.4 and 0.0265),
rounded. They leave the mean (and ADE/FDE) unchanged and lower the NLL on the held-out AV2
scenario from 23.4 to 4.8 nats (docs/models.md). `ls-idm` (LS-CV with IDM speeds) takes the
same values. `ls-cv-mm` and `ls-idm-mm` keep `DEFAULT_SIGMA_LS2_SNAP` = 0.2: with the fitted
value the NLL of `ls-cv-mm` got worse on both recordings (its modes already carry the route
uncertainty).
"""

from __future__ import annotations

import numpy as np

from glk_env.geometry.routes import DEFAULT_WINDOW, RouteBatch
from glk_env.predictors.base import Predictor, register
from glk_env.predictors.blend import blend_rollout
from glk_env.predictors.cv import DEFAULT_SIGMA_CV2, as_variances
from glk_env.predictors.glk import LaneFollowingPredictor

__all__ = [
    "DEFAULT_SIGMA_LS2_SNAP",
    "LS_CV_SIGMA_CV2",
    "LS_CV_SIGMA_LS2",
    "LaneSnapping",
    "lane_snap_rollout",
]

DEFAULT_SIGMA_LS2_SNAP = DEFAULT_SIGMA_CV2  # per step, m^2 and (m/s)^2
LS_CV_SIGMA_LS2 = 11.0  # ls-cv's own default, fitted (see the module docstring)
LS_CV_SIGMA_CV2 = 0.027  # ls-cv's CV fallback, fitted likewise


def lane_snap_rollout(
    mu0: np.ndarray,
    routes: RouteBatch,
    dt: float,
    steps: int,
    sigma_ls2: float | np.ndarray = DEFAULT_SIGMA_LS2_SNAP,
    seg_hint: np.ndarray | None = None,
    window: int = DEFAULT_WINDOW,
    route_index: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """LS-CV for R states `mu0 [R, 4]` on their routes: mean `[R, T, 4]`, cov `[R, T, 4, 4]`."""
    r = np.asarray(mu0).shape[0]
    noise = as_variances(sigma_ls2, r, "sigma_ls2")
    return blend_rollout(
        mu0, routes, dt, steps, np.ones((r, 4)), noise, seg_hint, window, route_index=route_index
    )


class LaneSnapping(LaneFollowingPredictor):
    """`ls-cv` (options: see `LaneFollowingPredictor`; `sigma_ls2` is Sigma_ls here)."""

    def __init__(self, **params: object) -> None:
        params.setdefault("sigma_ls2", LS_CV_SIGMA_LS2)
        params.setdefault("sigma_cv2", LS_CV_SIGMA_CV2)
        super().__init__(blend="ls", **params)  # type: ignore[arg-type]


@register("ls-cv")
def _make_ls(**params: object) -> Predictor:
    if "blend" in params or "max_modes" in params:
        raise TypeError("ls-cv fixes blend and max_modes; use ls-cv-mm for modes")
    return LaneSnapping(max_modes=1, **params)
