"""Lane-following predictors: `glk-cv` (Gaussian Lane Keeping, Algorithm 1) and the shared
machinery of `ls-cv` and the `-mm` variants.

Per agent: associate lanes, keep those within the heading threshold, build routes through
successors (`lane_plan.LanePlan`), roll out the blend (`glk_env.predictors.blend`, Theorem 1
with K from the per-step variances, or K = I for lane snapping) and fall back to CV where no
lane is usable.

Caches (results identical with `share_plan=False`): the association and `LanePlan` of the
last scene are memoised and shared by every lane-following model with the same plan
parameters (`lane_plan._SceneMemo`); route enumerations, polylines and a route store are
kept per `LaneMap` (`glk_env.geometry.routes._MapRoutes`). The rollout is the compiled blend
(`rollout_kernels.blend_rows`, writing straight into the Prediction's rows; `backend="numpy"`
runs the numpy reference instead).

Defaults (per prediction step; the paper gives no values): sigma_cv2 = 0.2, sigma_ls2 = 1.8, so
K = 0.1 per step (at dt = 0.1 s the lateral offset to the lane decays like 0.9^t: ~35 % left
after 1 s, ~4 % after 3 s) and Sigma = 0.18 per step.
"""

from __future__ import annotations

import numpy as np

from glk_env.geometry.association import DEFAULT_MAX_HEADING
from glk_env.geometry.projection import lane_segment_offsets
from glk_env.geometry.routes import DEFAULT_WINDOW, build_route_templates
from glk_env.predictors.base import Prediction, Predictor, register, time_grid
from glk_env.predictors.blend import (
    DEFAULT_SIGMA_LS2,
    STANDSTILL_SPEED,
    blend_rollout,
    glk_gain,
    glk_jacobian,
    glk_rollout,
    glk_step,
    lane_snap_step,
)
from glk_env.predictors.cv import (
    DEFAULT_SIGMA_CV2,
    as_variances,
    cv_rollout,
    empty_prediction,
    output_rows,
    scene_state,
)
from glk_env.predictors.lane_plan import _MEMO, LanePlan, _freeze, scene_association
from glk_env.predictors.params import (
    BACKENDS,
    check_choice,
    check_flag,
    check_integer,
    check_number,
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
    "mark_lane_rows",
    "scene_association",
]

DEFAULT_HEADING_THRESHOLD = np.pi / 6  # rad, beyond it lane keeping is invalid -> CV
DEFAULT_ROUTE_MARGIN = 20.0  # m of route beyond s + |v| horizon


def _check(name: str, value: object, lo: float = 0.0, hi: float = np.inf) -> float:
    return check_number(name, value, lo, hi)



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

    Multi-modal (`max_modes > 1`): one mode per (usable associated lane, route through its
    forks), best lane first, at most `max_modes`; M = the largest number of modes any agent
    has. Mode probability: p(lane) ~ exp(-score / 2) (score of the association, a Gaussian
    negative log-likelihood of d and the heading difference), split equally among the routes
    of that lane; normalised over the agent's kept modes.

    Remark 1 (`remark1=True`): per mode sigma_ls2 * (1 + (d0 / remark1_lateral_scale)^2 +
    (dtheta0 / remark1_heading_scale)^2) with the initial offset d0 (m) and heading
    difference dtheta0 (rad), so the lane is trusted less when the car is far from or angled to it.

    `backend`: "numba" (default, the compiled `rollout_kernels`) or "numpy" (the references
    `blend_rollout_reference` / `cv_moments`, for debugging); the same numbers to ~1e-12.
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
        backend: str = "numba",
    ) -> None:
        if blend not in ("glk", "ls"):
            raise ValueError(f"blend must be 'glk' or 'ls', got {blend!r}")
        self.blend = blend
        self.sigma_cv2 = as_variances(sigma_cv2, 1, "sigma_cv2")[0].copy()
        self.sigma_ls2 = as_variances(sigma_ls2, 1, "sigma_ls2")[0].copy()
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
        self.share_plan = check_flag("share_plan", share_plan)
        self.backend = check_choice("backend", backend, BACKENDS)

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

    def _start_prediction(
        self, scene: Scene, horizon_s: float, dt: float, model: str
    ) -> tuple[Prediction, LanePlan, np.ndarray]:
        """`(pred, plan, state [N, 4])`: the plan's `M` modes, and mode 0 of every valid agent
        without a lane row already holding its CV fallback (lane -1, prob 1)."""
        times = time_grid(horizon_s, dt)
        steps = times.shape[0]
        n = scene.num_agents
        state = scene_state(scene)
        plan = self.plan(scene, horizon_s)
        m = plan.num_modes
        pred = empty_prediction(scene, times, m, model)
        lane_agent = np.zeros(n, bool)
        lane_agent[plan.agent] = True
        fallback = np.flatnonzero(scene.valid & ~lane_agent)
        if fallback.size:
            mean, cov = output_rows(pred)  # mode 0 of each fallback agent
            cv_rollout(state[fallback], dt, steps, self.sigma_cv2, mean, cov, fallback * m,
                       self.backend)
            pred.prob[fallback, 0] = 1.0
            pred.valid[fallback, 0] = True
        return pred, plan, state

    def predict(self, scene: Scene, horizon_s: float, dt: float) -> Prediction:
        pred, plan, state = self._start_prediction(scene, horizon_s, dt, self.name or self.blend)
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
    return GaussianLaneKeeping(max_modes=1, **params)
