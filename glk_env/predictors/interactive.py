"""Interactive predictions (paper, Sec. "Interactive Predictions"): LS-IDM and GLK-IDM.

LS-IDM and GLK-IDM are LS-CV and GLK-CV whose speed comes from the IDM
(`glk_env.predictors.idm`) when a leader is ahead; without a leader the speed stays constant
(the paper: a stopped car with nobody ahead usually stays stopped). Registered names:
`ls-idm`, `glk-idm` (one mode) and `ls-idm-mm`, `glk-idm-mm` (one mode per lane/route, as
`ls-cv-mm` / `glk-cv-mm`).

How the IDM speed enters the rollout (rows r = (agent, mode) following route r, all rows
stepped jointly, one Python loop over time steps only):

1. At prediction start: lanes, routes and modes exactly as `LaneFollowingPredictor` (agents
   without a usable lane get the CV fallback, lane = -1). Each row's leader is found once
   (`glk_env.predictors.leaders.find_leaders`: nearest agent ahead on the row's route within
   `lookahead`, `lateral_tol`, `heading_tol`), with the bumper-to-bumper gap `gap_0`.
2. At step t, with `v_r = |velocity part of mu_r|`, the follower's progress
   `p_r(t) = s_r(t) - s_r(0)` (arc length of its predicted mean projected on its route) and the
   leader's predicted progress `p_l(t)` and speed `v_l(t)` (from the leader's first mode; a
   CV-fallback leader keeps its speed: `p_l = |v_l| t dt`), the gap along the follower's route
   is `gap(t) = gap_0 + p_l(t) - p_r(t)`. Then
       a = idm_acceleration(v_r, gap(t), v_l(t); theta_agent)        (eq. IDM_a, IDM_s)
       v_{t+1} = max(v_t + a dt, 0)                                  (paper: v + a dt)
   and the velocity part of mu is rescaled to `v_{t+1}` (along the route where the car is
   stopped) before the LS step (`lane_snap_step`, K = I) or the GLK step (Theorem 1,
   `glk_step`'s blend) moves it. So a queue brakes together: every leader's speed and position
   used at step t are its own predicted ones.
3. Rows without a leader are not rescaled: they are exactly the CV counterpart (LS-CV /
   GLK-CV). As in the paper, the IDM is used from the first prediction, with whatever the
   filter holds by then (the prior mean for a vehicle never observed); the paper blames the
   early errors on the unconverged filter and its Table 2 drops each vehicle's first 2 s
   (`glk-bench --ignore-first 2`). The option `min_observations` (default 0) gates the IDM
   instead: rows whose agent's filter has seen fewer informative updates are the CV
   counterpart (20 = 2 s at the 0.1 s update interval was the old default; its effect is
   measured in `docs/models.md`).

The IDM parameters `theta = (v0, s0, s1, T, a_max, b)` of every agent come from the online
particle filter (`glk_env.predictors.particle_filter.IDMParticleFilter`) that `observe(scene)`
feeds: at every observed scene (time order, at least `update_interval_s` apart; closer scenes
are skipped, the same instant too; an earlier one is a ValueError: `reset()` first) each
agent's leader is found on its first route and the filter is
updated with its speed, gap and the leader's speed. The highest-weight particle drives the
prediction (the paper); `estimate="mean"` uses the weighted mean.

Known simplification: routes are built as long as `LaneFollowingPredictor` builds them (the
agent's lanes up to `s + |v| horizon + route_margin`); a leader beyond the route's end is found
on the linear extrapolation of its last segment.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from glk_env.geometry.projection import lane_segment_offsets
from glk_env.geometry.routes import DEFAULT_WINDOW, RouteBatch, build_routes, project_on_routes
from glk_env.predictors.base import Prediction, Predictor, register
from glk_env.predictors.blend import (
    _deferred_covariances,
    _Lean,
    _lean_finish,
    _lean_project,
    _wide_finish,
    _wide_project,
    glk_jacobian,
    lane_snap_step,
)
from glk_env.predictors.cv import cv_transition, scene_state
from glk_env.predictors.glk import LaneFollowingPredictor, mark_lane_rows
from glk_env.predictors.idm import MAX_DECEL, MIN_GAP, IDMParams, idm_acceleration
from glk_env.predictors.lane_plan import LanePlan, scene_association
from glk_env.predictors.lane_snap import DEFAULT_SIGMA_LS2_SNAP
from glk_env.predictors.leaders import (
    DEFAULT_HEADING_TOL,
    DEFAULT_LATERAL_TOL,
    DEFAULT_LOOKAHEAD,
    DEFAULT_VEHICLE_LENGTH,
    find_leaders,
    vehicle_lengths,
)
from glk_env.predictors.multimodal import DEFAULT_MAX_MODES
from glk_env.predictors.params import check_flag, check_integer, check_number
from glk_env.predictors.particle_filter import IDMParticleFilter, IDMPrior
from glk_env.scene import Scene

__all__ = [
    "DEFAULT_MIN_OBSERVATIONS",
    "InteractivePredictor",
    "blend_step",
    "idm_rollout",
]

# informative filter updates before the IDM is used; 0 = the paper (IDM from the first prediction)
DEFAULT_MIN_OBSERVATIONS = 0
_STOPPED = 1e-6  # m/s, below it the velocity direction is taken from the route


def blend_step(
    mu: np.ndarray,
    sigma: np.ndarray,
    routes: RouteBatch,
    dt: float,
    gain: np.ndarray,
    noise: np.ndarray,
    seg_hint: np.ndarray | None = None,
    window: int = DEFAULT_WINDOW,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One step of the GLK blend with diagonal gain `K [R, 4]` and noise `Sigma [R, 4]`.

    K = 1 is LS (mu_t = g(mu)), K from `glk_gain` is GLK (Theorem 1). `mu [R, 4]` m, m/s;
    `sigma [R, 4, 4]`. Returns `(mu_t [R, 4], Sigma_t [R, 4, 4], seg [R])`.
    """
    g, theta_l, seg = lane_snap_step(mu, routes, dt, seg_hint, window)
    a = cv_transition(dt)
    cv = mu @ a.T  # A mu
    # mu_t = (I - K) A mu + K g(mu)
    mu_t = cv + gain * (g - cv)
    # M = (I - K) A + K grad_g(mu)   (K diagonal: it scales rows)
    m = gain[:, :, None] * glk_jacobian(theta_l, mu[:, 2:4], dt) + (1.0 - gain)[:, :, None] * a
    # Sigma_t = M Sigma_{t-1} M^T + Sigma
    sigma_t = m @ sigma @ m.transpose(0, 2, 1)
    sigma_t[:, np.arange(4), np.arange(4)] += noise
    return mu_t, sigma_t, seg


def idm_rollout(
    mu0: np.ndarray,
    routes: RouteBatch,
    dt: float,
    steps: int,
    gain: np.ndarray,
    noise: np.ndarray,
    params: IDMParams,
    use_idm: np.ndarray,
    gap0: np.ndarray,
    lead_row: np.ndarray,
    lead_speed: np.ndarray,
    seg_hint: np.ndarray | None = None,
    window: int = DEFAULT_WINDOW,
    *,
    min_gap: float = MIN_GAP,
    max_decel: float = MAX_DECEL,
    clip_desired_gap: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Joint rollout of R rows with IDM speeds (see the module docstring, step 2).

    Args:
        mu0: `[R, 4]` initial states (m, m/s).
        routes: R routes.
        gain, noise: `[R, 4]` blend gain K and per-step noise (see `blend_step`).
        params: IDM parameters broadcastable to `[R]`.
        use_idm: `[R]` bool, rows whose speed follows the IDM (others: CV counterpart).
        gap0: `[R]` m initial bumper-to-bumper gap to the leader (ignored where not use_idm).
        lead_row: `[R]` int row of the leader (its predicted progress and speed), -1 for a
            leader without a row (it keeps `lead_speed`) or no leader.
        lead_speed: `[R]` m/s the constant speed of a row-less leader.
        seg_hint: `[R]` route segment near mu0.
        min_gap, max_decel, clip_desired_gap: as in `idm_acceleration`.

    Returns:
        mean `[R, T, 4]`, cov `[R, T, 4, 4]` (Sigma_0 = 0).
    """
    mu = np.asarray(mu0, dtype=np.float64).copy()
    r = mu.shape[0]
    if r == 0 or steps == 0:
        return np.empty((r, steps, 4)), np.empty((r, steps, 4, 4))
    gain = np.ascontiguousarray(np.broadcast_to(gain, (r, 4)))
    noise = np.broadcast_to(noise, (r, 4))
    use_idm = np.asarray(use_idm, dtype=bool).reshape(r)
    any_idm = bool(np.any(use_idm))
    lead_row = np.asarray(lead_row, dtype=np.int64).reshape(r)
    has_row = lead_row >= 0
    lr = np.where(has_row, lead_row, 0)
    lead_speed = np.where(use_idm, np.asarray(lead_speed, dtype=np.float64).reshape(r), 0.0)
    gap0 = np.where(use_idm, np.asarray(gap0, dtype=np.float64).reshape(r), 1e3)
    proj = project_on_routes(routes, mu[:, 0:2], seg_hint, window)
    s0 = proj.s
    # The blend of `glk_env.predictors.blend.blend_rollout`, split at its projection: the
    # projection of step t gives both the follower's progress p_r(t) = s_r(t) - s_r(0) and
    # the lane direction, then the speed is rescaled and the step finishes (same numbers
    # as projecting once for the progress and once more inside the step).
    lean = _Lean(routes, r, None, window, dt, gain, noise)
    wide = lean.wide
    mean = np.empty((steps, r, 4))
    cov = np.empty((steps, r, 4, 4))
    if wide and lean.work.k_scalar is not None:
        lean.work.soa = np.zeros((10, r))  # Sigma_0 = 0
    if not wide:
        lean.lane_dir = np.empty((steps, r, 2))
        lean.velocity = np.empty((steps, r, 2))
    fhint = lean.track.base + proj.seg
    sigma = np.zeros((r, 4, 4))
    progress = np.zeros(r)
    direction = np.stack([np.cos(proj.heading), np.sin(proj.heading)], axis=1)
    for t in range(steps):
        project = _wide_project if wide else _lean_project
        f, chosen, s_proj = project(lean, mu, fhint, False)
        if t > 0:
            progress = s_proj - s0
            direction = chosen[2:4].T
        if any_idm:
            mu = mu.copy() if t > 0 else mu  # never the stored mean of the previous step
            v = np.hypot(mu[:, 2], mu[:, 3])
            # gap(t) = gap_0 + p_l(t) - p_r(t); v_l(t) from the leader's own rollout
            lead_progress = np.where(has_row, progress[lr], lead_speed * (t * dt))
            v_lead = np.where(has_row, v[lr], lead_speed)
            gap = gap0 + lead_progress - progress
            a = idm_acceleration(
                v, gap, v_lead, params, has_leader=use_idm, min_gap=min_gap,
                max_decel=max_decel, clip_desired_gap=clip_desired_gap,
            )
            v_next = np.maximum(v + a * dt, 0.0)  # v_{t+1} = v_t + a dt, no reversing
            moving = v > _STOPPED
            scale = np.where(moving, v_next / np.where(moving, v, 1.0), 0.0)
            along = direction * v_next[:, None]
            rescaled = np.where(moving[:, None], mu[:, 2:4] * scale[:, None], along)
            mu[:, 2:4] = np.where(use_idm[:, None], rescaled, mu[:, 2:4])
        if wide:
            fhint = _wide_finish(lean, mu, sigma, f, chosen, s_proj, mean[t], cov[t])
            sigma = cov[t]
        else:
            fhint = _lean_finish(lean, t, mu, f, chosen, s_proj, mean[t])
        mu = mean[t]
    if not wide:
        _deferred_covariances(lean, steps, cov)
    return mean.transpose(1, 0, 2), cov.transpose(1, 0, 2, 3)


def _row_routes(plan: LanePlan) -> RouteBatch:
    """One route per plan row (the plan may hold shared route templates plus a row index)."""
    routes = plan.route_batch()
    index = np.asarray(plan.route_index, dtype=np.int64)
    if index.shape[0] == routes.num_routes and np.array_equal(index, np.arange(index.shape[0])):
        return routes
    return routes.take(index)


class InteractivePredictor(LaneFollowingPredictor):
    """`ls-idm`, `glk-idm` (+ `-mm`): lane following with IDM speeds behind leaders.

    Args (besides `LaneFollowingPredictor`'s):
        num_particles: particles per vehicle of the IDM filter.
        min_observations: informative filter updates an agent needs before its IDM is used
            (default 0: the paper's IDM from the first prediction; see the module docstring).
        estimate: "best" (highest-weight particle, the paper) or "mean".
        lookahead, lateral_tol, heading_tol: leader search (m, m, rad), see `leaders`.
        default_length: m, vehicle length where the scene's size is NaN.
        clip_desired_gap: `max(0, s*)` in the IDM of the filter and of the rollout (default
            False: `s*` as the paper prints it; see `glk_env.predictors.idm`).
        prior, speed_sigma, accel_sigma, jitter, update_interval_s, forget_after_s, seed:
            passed to `IDMParticleFilter`.
    """

    def __init__(
        self,
        *,
        num_particles: int = 500,
        min_observations: int = DEFAULT_MIN_OBSERVATIONS,
        estimate: str = "best",
        lookahead: float = DEFAULT_LOOKAHEAD,
        lateral_tol: float = DEFAULT_LATERAL_TOL,
        heading_tol: float = DEFAULT_HEADING_TOL,
        default_length: float = DEFAULT_VEHICLE_LENGTH,
        clip_desired_gap: bool = False,
        prior: IDMPrior | None = None,
        speed_sigma: float = 0.15,
        accel_sigma: float = 0.5,
        jitter: float = 0.02,
        update_interval_s: float = 0.1,
        forget_after_s: float = 3.0,
        seed: int | None = 0,
        **lane_params: object,
    ) -> None:
        super().__init__(**lane_params)  # type: ignore[arg-type]
        if estimate not in ("best", "mean"):
            raise ValueError(f"estimate must be 'best' or 'mean', got {estimate!r}")
        for name, value in (("lookahead", lookahead), ("lateral_tol", lateral_tol),
                            ("heading_tol", heading_tol), ("default_length", default_length)):
            check_number(name, value)
        self.min_observations = check_integer("min_observations", min_observations, 0)
        self.estimate = estimate
        self.lookahead = float(lookahead)
        self.lateral_tol = float(lateral_tol)
        self.heading_tol = float(heading_tol)
        self.default_length = float(default_length)
        self.clip_desired_gap = check_flag("clip_desired_gap", clip_desired_gap)
        self.filter = IDMParticleFilter(
            num_particles, prior=prior, speed_sigma=speed_sigma, accel_sigma=accel_sigma,
            jitter=jitter, update_interval_s=update_interval_s, forget_after_s=forget_after_s,
            seed=seed, clip_desired_gap=self.clip_desired_gap,
        )
        self._last_time: float | None = None

    def reset(self) -> None:
        self.filter.reset()
        self._last_time = None

    # ------------------------------------------------------------------ observing

    def _agent_leaders(self, scene: Scene, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`(leader [N], gap [N])` of every agent on its first usable lane's route (-1, inf)."""
        n = scene.num_agents
        leader = np.full(n, -1, dtype=np.int64)
        gap = np.full(n, np.inf)
        lm = scene.lanes
        if lm is None or lm.num_segments == 0 or n < 2:
            return leader, gap
        # the same association as `plan` (max_candidates 4 when single-mode): shared
        assoc = scene_association(
            scene, self.max_lateral, self.max_heading, 4, self.share_plan
        )
        usable = (
            assoc.valid
            & (np.abs(assoc.heading_diff) <= self.heading_threshold)
            & scene.valid[:, None]
        )
        agent = np.flatnonzero(usable.any(axis=1))
        if agent.size == 0:
            return leader, gap
        col = np.argmax(usable, axis=1)[agent]
        lane = assoc.lane[agent, col]
        s = assoc.s[agent, col]
        need = np.maximum(s, 0.0) + self.lookahead + self.lateral_tol + self.route_margin
        routes, rq, _ = build_routes(lm, lane, need, 1)
        hint = assoc.seg[agent, col] - lane_segment_offsets(lm)[lane]
        found = find_leaders(
            routes, agent[rq], s[rq], state[:, 0:2], scene.heading,
            vehicle_lengths(scene.size, self.default_length), scene.valid,
            seg_hint=hint[rq], lookahead=self.lookahead, lateral_tol=self.lateral_tol,
            heading_tol=self.heading_tol,
        )
        leader[agent[rq]] = found.leader
        gap[agent[rq]] = found.gap
        return leader, gap

    def observe(self, scene: Scene) -> None:
        """Feed the IDM filter with one scene (time order; see the module docstring)."""
        t = float(scene.time)
        if self._last_time is not None:
            elapsed = t - self._last_time
            if elapsed < -1e-9:
                # an episode replayed without reset(): the filter would silently stop learning
                raise ValueError(
                    f"{self.name or type(self).__name__}.observe: scene time {t:g} s is before "
                    f"the last observed {self._last_time:g} s; call reset() to start a new "
                    "sequence"
                )
            if elapsed < self.filter.update_interval_s - 1e-6:
                return  # the same instant again, or closer than the update interval
        self._last_time = t
        state = scene_state(scene)
        leader, gap = self._agent_leaders(scene, state)
        valid = np.flatnonzero(scene.valid)
        speed = np.hypot(state[:, 2], state[:, 3])
        has = leader >= 0
        lead_speed = np.where(has, speed[np.maximum(leader, 0)], 0.0)
        self.filter.update(
            scene.ids[valid], t, speed[valid], np.where(has, gap, 1e3)[valid],
            lead_speed[valid], has[valid],
        )

    # ------------------------------------------------------------------ predicting

    def predict(self, scene: Scene, horizon_s: float, dt: float) -> Prediction:
        model = self.name or f"{self.blend}-idm"
        pred, plan, state = self._start_prediction(scene, horizon_s, dt, model)
        agent = plan.agent
        if agent.size == 0:
            return pred
        n, steps = scene.num_agents, pred.times.shape[0]

        mode = plan.mode
        routes = _row_routes(plan)
        gain, noise = self._row_gains(plan)  # K and Sigma per row, Remark 1 included

        mu0 = state[agent]
        hint = plan.hint
        s0 = project_on_routes(routes, mu0[:, 0:2], hint, self.window).s
        speed = np.hypot(state[:, 2], state[:, 3])
        found = find_leaders(
            routes, agent, s0, state[:, 0:2], scene.heading,
            vehicle_lengths(scene.size, self.default_length), scene.valid,
            seg_hint=hint, lookahead=self.lookahead, lateral_tol=self.lateral_tol,
            heading_tol=self.heading_tol,
        )
        theta, count = self.filter.estimate(scene.ids, self.estimate)
        use = found.has_leader & (count[agent] >= self.min_observations)
        first_row = np.full(n, -1, dtype=np.int64)
        first_row[agent[mode == 0]] = np.flatnonzero(mode == 0)
        lead = np.maximum(found.leader, 0)
        lead_row = np.where(found.has_leader, first_row[lead], -1)
        mean_r, cov_r = idm_rollout(
            mu0, routes, dt, steps, gain, noise, IDMParams.from_array(theta[agent]), use,
            found.gap, lead_row, speed[lead], hint, self.window,
            clip_desired_gap=self.clip_desired_gap,
        )
        pred.mean[agent, mode] = mean_r
        pred.cov[agent, mode] = cov_r
        mark_lane_rows(pred, plan)
        return pred


def _factory(blend: str, multimodal: bool, name: str) -> Callable[..., Predictor]:
    def make(**params: object) -> Predictor:
        if "blend" in params or (not multimodal and "max_modes" in params):
            fixed = "blend" if multimodal else "blend and max_modes"
            raise TypeError(f"{name} fixes {fixed}")
        if blend == "ls":
            params.setdefault("sigma_ls2", DEFAULT_SIGMA_LS2_SNAP)
        if multimodal:
            params.setdefault("max_modes", DEFAULT_MAX_MODES)
        else:
            params["max_modes"] = 1
        return InteractivePredictor(blend=blend, **params)  # type: ignore[arg-type]

    return make


for _name, _blend, _mm in (
    ("ls-idm", "ls", False),
    ("glk-idm", "glk", False),
    ("ls-idm-mm", "ls", True),
    ("glk-idm-mm", "glk", True),
):
    register(_name)(_factory(_blend, _mm, _name))
