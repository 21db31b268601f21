"""Lane-following predictors: `glk-cv` (Gaussian Lane Keeping, Algorithm 1) and the shared
machinery of `ls-cv` and the `-mm` variants.

Per agent: associate lanes, keep those within the heading threshold, build routes through
successors (`lane_plan.LanePlan`), roll out the blend (`glk_env.predictors.blend`, Theorem 1
with K from the per-step variances, or K = I for lane snapping) and fall back to CV where no
lane is usable.

A prediction is a pure function of (parameters, scene, map index): the predictor keeps the
`MapIndex` of the last lane map it saw (`map_index`; a new one only for another map object),
and `plan` is `lane_plan.make_plan` with the predictor's `PlanParams`. Several models on one
scene share their plans only through the explicit call
`glk_env.predictors.joint.predict_together`.
The rollout is the compiled blend (`rollout_kernels.blend_rows`, writing straight into
the Prediction's rows; `backend="numpy"` runs the numpy reference instead).

Defaults (per prediction step; the paper gives no values). `glk-cv` and `glk-idm`:
sigma_cv2 = 3.5, sigma_ls2 = 14, so K = 0.2 per step (at dt = 0.1 s the lateral offset to the
lane decays like 0.8^t: ~11 % left after 1 s) and Sigma = 2.8 per step: `glk-fit --objective
ade-scale` on the lane rows of the shipped AV2 scenario (K = 0.1985, c s0 = 3.51, 14.19),
rounded, and checked on the synthetic recording it never saw (ADE 2.98 -> 2.91 m, 95 %
coverage at 3 s 0.90 -> 0.95, NLL 14.2 -> 7.4 nats; docs/models.md, "Calibration"). The class
and the -mm models keep the hand-set sigma_cv2 = 0.2, sigma_ls2 = 1.8 (K = 0.1, Sigma = 0.18):
with the fitted values the mixture NLL of glk-cv-mm got worse on the synthetic recording.

Where lane keeping is invalid (no usable lane, or the heading beyond the threshold) the paper
transitions "exclusively to a constant velocity model": mu_t = A mu_{t-1},
Sigma_t = A Sigma_{t-1} A^T + diag(sigma_fallback2), Sigma_0 = 0. Its per-step variance
`sigma_fallback2` of the registered GLK models defaults to `GLK_SIGMA_FALLBACK2` = 0.11, the
`cv` model's own default (the fallback is that model; fitted on the synthetic recording, checked
on the AV2 scenario's fallback rows: NLL 5.10 -> 4.68 nats against 0.2). A caller who sets
sigma_cv2 without sigma_fallback2 gets the fallback it had before the option (the blend's
sigma_cv2, = Sigma / (1 - K) of Theorem 1), so parameter files written before it keep their
meaning (`glk_defaults`).
"""

from __future__ import annotations

import numpy as np

from glk_env.geometry.association import DEFAULT_MAX_HEADING
from glk_env.geometry.lane_map import LaneMap
from glk_env.geometry.map_index import MapIndex
from glk_env.geometry.routes import DEFAULT_WINDOW
from glk_env.predictors.base import Prediction, Predictor, register, time_grid
from glk_env.predictors.blend import (
    DEFAULT_SIGMA_LS2,
    STANDSTILL_SPEED,
    blend_rollout,
    glk_gain,
    glk_jacobian,
    glk_rollout,
    glk_step,
    kernel_array,
    lane_snap_step,
)
from glk_env.predictors.cv import (
    CV_MODEL_SIGMA_CV2,
    DEFAULT_SIGMA_CV2,
    as_variances,
    cv_rollout,
    empty_prediction,
    output_rows,
    scene_state,
)
from glk_env.predictors.lane_plan import LanePlan, PlanParams, make_plan, scene_association
from glk_env.predictors.params import (
    BACKENDS,
    check_choice,
    check_flag,
    check_integer,
    check_number,
)
from glk_env.predictors.route_cues import ROUTE_MODELS, RouteCues
from glk_env.scene import Scene

__all__ = [
    "DEFAULT_HEADING_THRESHOLD",
    "DEFAULT_SIGMA_LS2",
    "GLK_CV_SIGMA_CV2",
    "GLK_CV_SIGMA_LS2",
    "GLK_SIGMA_FALLBACK2",
    "STANDSTILL_SPEED",
    "GaussianLaneKeeping",
    "LaneFollowingPredictor",
    "LanePlan",
    "PlanParams",
    "blend_rollout",
    "glk_defaults",
    "glk_gain",
    "glk_jacobian",
    "glk_rollout",
    "glk_step",
    "lane_snap_step",
    "mark_lane_rows",
    "scene_association",
]

DEFAULT_HEADING_THRESHOLD = np.pi / 6  # rad, beyond it lane keeping is invalid -> CV
# glk-cv / glk-idm: glk-fit --objective ade-scale --fallback separate on the AV2 scenario's lane
# rows (K = 0.1985 -> 0.2, c s0 = 3.51 -> 3.5), checked on the synthetic recording (module doc)
GLK_CV_SIGMA_CV2 = 3.5
GLK_CV_SIGMA_LS2 = 14.0
GLK_SIGMA_FALLBACK2 = CV_MODEL_SIGMA_CV2  # the fallback is the cv model: its default variance
DEFAULT_ROUTE_MARGIN = 20.0  # m of route beyond s + |v| horizon


def _check(name: str, value: object, lo: float = 0.0, hi: float = np.inf) -> float:
    return check_number(name, value, lo, hi)



def glk_defaults(params: dict[str, object], *, fitted_lane: bool) -> dict[str, object]:
    """The registered GLK models' defaults filled into `params` (in place, and returned).

    `fitted_lane` (glk-cv, glk-idm): sigma_cv2 = `GLK_CV_SIGMA_CV2`, sigma_ls2 =
    `GLK_CV_SIGMA_LS2` unless given. sigma_fallback2, unless given: `GLK_SIGMA_FALLBACK2` when
    sigma_cv2 is not given either, else the given sigma_cv2 (the CV fallback's meaning before
    the option, so old parameter files and callers keep their numbers).
    """
    if "sigma_fallback2" not in params:
        params["sigma_fallback2"] = params.get("sigma_cv2", GLK_SIGMA_FALLBACK2)
    if fitted_lane:
        params.setdefault("sigma_cv2", GLK_CV_SIGMA_CV2)
        params.setdefault("sigma_ls2", GLK_CV_SIGMA_LS2)
    return params


def mark_lane_rows(pred: Prediction, plan: LanePlan) -> None:
    """Mark the plan's (agent, mode) rows of `pred` valid, with their probability and lane."""
    pred.prob[plan.agent, plan.mode] = plan.prob
    pred.valid[plan.agent, plan.mode] = True
    pred.lane[plan.agent, plan.mode] = plan.lane

class LaneFollowingPredictor(Predictor):
    """Shared machinery of `ls-cv`, `glk-cv` and their `-mm` variants.

    Per agent: associate lanes (`glk_env.geometry.associate`), keep candidates whose heading
    difference is within `heading_threshold`, build routes through successors, and roll out
    the blend (`blend="glk"`: Theorem 1; `blend="ls"`: K = I). Agents without a usable lane
    (no map, no lane within `max_lateral`, heading beyond the threshold) get a CV mode with
    `lane = -1`.

    Route probabilities (`route_model="cues"`, default): every (usable associated lane,
    route through its forks) row gets p ~ exp(-score / 2) / (routes of that lane) *
    exp(sum of the cues' log-likelihoods) (`glk_env.predictors.route_cues`: yaw rate,
    lateral velocity and lateral acceleration against each route's curvature ahead;
    `route_cues` sets which and their scales); the score is the association's Gaussian
    negative log-likelihood of d and the heading difference. Modes are the `max_modes` most
    probable rows, most probable first, normalised over the kept ones (M = the largest
    number of modes any agent has); a one-mode model takes the most probable route.
    `route_model="equal"` is the split before issue 15: a lane's routes share its
    probability equally, modes in lane-then-straightness order, a one-mode model takes the
    best lane's straightest route.

    Remark 1 (`remark1=True`): per mode sigma_ls2 * (1 + (d0 / remark1_lateral_scale)^2 +
    (dtheta0 / remark1_heading_scale)^2) with the initial offset d0 (m) and heading
    difference dtheta0 (rad), so the lane is trusted less when the car is far from or angled to it.

    CV fallback: `sigma_fallback2` (per step, scalar or `[4]` like sigma_cv2) is the variance of
    the constant-velocity model of the agents without a usable lane; None (default) takes the
    blend's sigma_cv2, the fallback's meaning before the option existed. With K fixed by the
    mean the blend's sigma_cv2 = Sigma / (1 - K) can be far from what suits a CV prediction
    (K = 0.999: 1000 Sigma). Lane snapping (`blend="ls"`) refuses it: there K = I, sigma_cv2
    is used by the fallback only and already is this variance.

    `backend`: "numba" (default, the compiled `rollout_kernels`) or "numpy" (the references
    `blend_rollout_reference` / `cv_moments`, for debugging); the same numbers to ~1e-12.
    """

    def __init__(
        self,
        *,
        blend: str = "glk",
        sigma_cv2: float | np.ndarray = DEFAULT_SIGMA_CV2,
        sigma_ls2: float | np.ndarray = DEFAULT_SIGMA_LS2,
        sigma_fallback2: float | np.ndarray | None = None,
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
        route_model: str = "cues",
        route_cues: RouteCues | None = None,
        backend: str = "numba",
    ) -> None:
        if blend not in ("glk", "ls"):
            raise ValueError(f"blend must be 'glk' or 'ls', got {blend!r}")
        self.blend = blend
        self.sigma_cv2 = as_variances(sigma_cv2, 1, "sigma_cv2")[0].copy()
        self.sigma_ls2 = as_variances(sigma_ls2, 1, "sigma_ls2")[0].copy()
        if sigma_fallback2 is not None and blend == "ls":
            # a TypeError, as for any keyword a model does not take (glk-fit skips it)
            raise TypeError("lane snapping takes no sigma_fallback2: with K = I its sigma_cv2 "
                            "is used by the CV fallback only and already is that variance")
        # [4] the CV fallback's per-step variance (None: the blend's sigma_cv2, shared)
        self.sigma_fallback2 = (self.sigma_cv2.copy() if sigma_fallback2 is None else
                                as_variances(sigma_fallback2, 1, "sigma_fallback2")[0].copy())
        self.heading_threshold = _check("heading_threshold", heading_threshold, 0.0, np.pi)
        self.max_modes = check_integer("max_modes", max_modes, 1)
        self.max_routes_per_lane = check_integer("max_routes_per_lane", max_routes_per_lane, 1)
        window = check_integer("window", window, 1)
        self.max_lateral = None if max_lateral is None else _check("max_lateral", max_lateral)
        self.max_heading = _check("max_heading", max_heading, 0.0, np.pi)
        self.remark1 = check_flag("remark1", remark1)
        self.remark1_lateral_scale = _check("remark1_lateral_scale", remark1_lateral_scale)
        self.remark1_heading_scale = _check("remark1_heading_scale", remark1_heading_scale)
        self.route_margin = _check("route_margin", route_margin)
        self.window = int(window)
        self.route_model = check_choice("route_model", route_model, ROUTE_MODELS)
        if route_cues is not None and not isinstance(route_cues, RouteCues):
            raise ValueError(f"route_cues must be a RouteCues or None, got {route_cues!r}")
        self.route_cues = route_cues if route_cues is not None else RouteCues()
        self._index: MapIndex | None = None
        self._plan_params: tuple[tuple[object, ...], PlanParams] | None = None
        self.backend = check_choice("backend", backend, BACKENDS)

    @property
    def plan_params(self) -> PlanParams:
        """What this model's `LanePlan` depends on besides the scene and horizon.

        The same (hashed-once) object while those attributes are unchanged: `predict_together`
        keys its dicts by it every step. A changed attribute gives a new one."""
        key = (self.max_lateral, self.max_heading, self.heading_threshold, self.max_modes,
               self.max_routes_per_lane, self.route_margin, self.route_model, self.route_cues)
        kept = self.__dict__.get("_plan_params")  # absent in models pickled before it
        if kept is None or kept[0] != key:
            kept = (key, PlanParams(*key))
            self._plan_params = kept
        return kept[1]

    def map_index(self, lane_map: LaneMap) -> MapIndex:
        """The `MapIndex` of `lane_map`, kept by this predictor until it sees another map."""
        self._index = MapIndex.reuse(self._index, lane_map)
        return self._index

    def plan(self, scene: Scene, horizon_s: float, index: MapIndex | None = None) -> LanePlan:
        """Associate lanes, apply the heading threshold and build routes (no rollout):
        `make_plan` with `plan_params` and `index` (default: `map_index(scene.lanes)`)."""
        if index is None and scene.lanes is not None:
            index = self.map_index(scene.lanes)
        return make_plan(scene, horizon_s, self.plan_params, index)

    def _start_prediction(
        self, scene: Scene, horizon_s: float, dt: float, model: str,
        plan: LanePlan | None = None,
    ) -> tuple[Prediction, LanePlan, np.ndarray]:
        """`(pred, plan, state [N, 4])`: the plan's `M` modes, and mode 0 of every valid agent
        without a lane row already holding its CV fallback (lane -1, prob 1). `plan`: this
        model's plan of `scene` at `horizon_s` when the caller made it (`predict_together`).
        The plan's rows of `pred.mean` / `pred.cov` are unset: the caller's rollout must
        write every one of them (all steps), as `predict` does."""
        times = time_grid(horizon_s, dt)
        steps = times.shape[0]
        n = scene.num_agents
        state = scene_state(scene)
        if plan is None:
            plan = self.plan(scene, horizon_s)
        m = plan.num_modes
        lane_agent = np.zeros(n, bool)
        lane_agent[plan.agent] = True
        fallback = np.flatnonzero(scene.valid & ~lane_agent)
        # rows the rollouts write in full: the plan's (the caller's rollout) and the CV
        # fallbacks' mode 0 (below); every other row is zero-filled
        written = np.zeros((n, m), bool)
        written[plan.agent, plan.mode] = True
        written[fallback, 0] = True
        pred = empty_prediction(scene, times, m, model, written)
        if fallback.size:
            mean, cov = output_rows(pred)  # mode 0 of each fallback agent
            # P_cv where lane keeping is invalid: Sigma_t = A Sigma_{t-1} A^T + sigma_fallback2
            cv_rollout(state[fallback], dt, steps, self.sigma_fallback2, mean, cov,
                       fallback * m, self.backend)
            pred.prob[fallback, 0] = 1.0
            pred.valid[fallback, 0] = True
        return pred, plan, state

    def predict(
        self, scene: Scene, horizon_s: float, dt: float, *, plan: LanePlan | None = None
    ) -> Prediction:
        """Predict `scene` over `horizon_s` at `dt` (s); `plan` = `self.plan(scene,
        horizon_s)` when given (`predict_together` shares one between models)."""
        pred, plan, state = self._start_prediction(scene, horizon_s, dt,
                                                   self.name or self.blend, plan)
        if plan.agent.size:
            gain, noise = self._row_gains(plan)
            mean, cov = output_rows(pred)  # row agent * M + mode of the [N, M, T, ...] outputs
            blend_rollout(
                state[plan.agent], plan.route_batch(), dt, pred.times.shape[0], gain, noise,
                plan.hint, self.window, out_mean=mean, out_cov=cov,
                route_index=plan.route_index, out_rows=plan.agent * plan.num_modes + plan.mode,
                backend=self.backend,
            )
            mark_lane_rows(pred, plan)
        return pred

    def _row_gains(self, plan: LanePlan) -> tuple[np.ndarray, np.ndarray]:
        """Blend gain K and noise Sigma `[R, 4]` of the plan's rows."""
        r = plan.agent.shape[0]
        if self.blend == "glk" and not self.remark1:
            # glk_gain of the (validated) [4] variances, computed once and repeated per row
            cv, ls = self.sigma_cv2, self.sigma_ls2
            total = cv + ls
            return kernel_array(cv / total, (r, 4)), kernel_array(cv * ls / total, (r, 4))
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


class GaussianLaneKeeping(LaneFollowingPredictor):
    """`glk-cv`: Algorithm 1 with a CV fallback (see `LaneFollowingPredictor` for options)."""

    def __init__(self, **params: object) -> None:
        params.setdefault("blend", "glk")
        super().__init__(**params)  # type: ignore[arg-type]


@register("glk-cv")
def _make_glk(**params: object) -> Predictor:
    if "blend" in params or "max_modes" in params:
        raise TypeError("glk-cv fixes blend and max_modes; use glk-cv-mm for modes")
    return GaussianLaneKeeping(max_modes=1, **glk_defaults(params, fitted_lane=True))
