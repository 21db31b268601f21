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
from numba import njit

from glk_env.geometry.association import Association
from glk_env.geometry.map_index import MapIndex
from glk_env.geometry.routes import (
    DEFAULT_WINDOW,
    RouteBatch,
    arc_length_on_routes,
    project_on_routes,
)
from glk_env.predictors.base import Prediction, Predictor, register
from glk_env.predictors.blend import (
    _packed_rows,
    blend_step,
    kernel_array,
    kernel_outputs,
    rollout_outputs,
)
from glk_env.predictors.cv import scene_state
from glk_env.predictors.glk import LaneFollowingPredictor, glk_defaults, mark_lane_rows
from glk_env.predictors.idm import MAX_DECEL, MIN_GAP, IDMParams, idm_acceleration
from glk_env.predictors.kept_association import KeptAssociation
from glk_env.predictors.lane_plan import (
    LanePlan,
    make_plan,
    plan_candidates,
    scene_association,
)
from glk_env.predictors.lane_snap import (
    DEFAULT_SIGMA_LS2_SNAP,
    LS_CV_SIGMA_CV2,
    LS_CV_SIGMA_LS2,
)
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
from glk_env.predictors.rollout_kernels import STANDSTILL_SPEED, idm_rows
from glk_env.scene import Scene

__all__ = [
    "DEFAULT_MIN_OBSERVATIONS",
    "InteractivePredictor",
    "blend_step",
    "idm_rollout",
    "idm_rollout_reference",
]

# informative filter updates before the IDM is used; 0 = the paper (IDM from the first prediction)
DEFAULT_MIN_OBSERVATIONS = 0
_STOPPED = STANDSTILL_SPEED  # m/s, below it the velocity direction is taken from the route


def _idm_speeds(
    mu: np.ndarray, use_idm: np.ndarray, progress: np.ndarray, direction: np.ndarray,
    gap0: np.ndarray, lead_row: np.ndarray, lead_speed: np.ndarray, params: IDMParams,
    t: int, dt: float, min_gap: float, max_decel: float, clip_desired_gap: bool = False,
) -> np.ndarray:
    """`mu [R, 4]` with the IDM rows' velocity rescaled to v_{t+1} (module docstring, step 2)."""
    has_row = lead_row >= 0
    lr = np.where(has_row, lead_row, 0)
    v = np.hypot(mu[:, 2], mu[:, 3])
    # gap(t) = gap_0 + p_l(t) - p_r(t); v_l(t) from the leader's own rollout
    lead_progress = np.where(has_row, progress[lr], lead_speed * (t * dt))
    v_lead = np.where(has_row, v[lr], lead_speed)
    gap = gap0 + lead_progress - progress
    a = idm_acceleration(v, gap, v_lead, params, has_leader=use_idm, min_gap=min_gap,
                         max_decel=max_decel, clip_desired_gap=clip_desired_gap)
    v_next = np.maximum(v + a * dt, 0.0)  # v_{t+1} = v_t + a dt, no reversing
    moving = v > _STOPPED
    scale = np.where(moving, v_next / np.where(moving, v, 1.0), 0.0)
    rescaled = np.where(moving[:, None], mu[:, 2:4] * scale[:, None],
                        direction * v_next[:, None])  # stopped: along the route
    out = mu.copy()
    out[:, 2:4] = np.where(use_idm[:, None], rescaled, mu[:, 2:4])
    return out


def idm_rollout_reference(
    mu0: np.ndarray, routes: RouteBatch, dt: float, steps: int, gain: np.ndarray,
    noise: np.ndarray, params: IDMParams, use_idm: np.ndarray, gap0: np.ndarray,
    lead_row: np.ndarray, lead_speed: np.ndarray, seg_hint: np.ndarray | None = None,
    window: int = DEFAULT_WINDOW, *, min_gap: float = MIN_GAP, max_decel: float = MAX_DECEL,
    clip_desired_gap: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """`idm_rollout` in numpy, step by step (the spec of `rollout_kernels.idm_rows`)."""
    mu = np.asarray(mu0, dtype=np.float64)
    r = mu.shape[0]
    mean, cov = np.empty((r, steps, 4)), np.empty((r, steps, 4, 4))
    if r == 0 or steps == 0:
        return mean, cov
    start = project_on_routes(routes, mu[:, 0:2], seg_hint, window)  # s_r(0)
    seg = start.seg
    direction = np.stack([np.cos(start.heading), np.sin(start.heading)], axis=1)
    progress = np.zeros(r)
    sigma = np.zeros((r, 4, 4))  # Sigma_0 = 0
    for t in range(steps):
        now = project_on_routes(routes, mu[:, 0:2], seg, window)
        if t > 0:
            progress = now.s - start.s  # p_r(t) = s_r(t) - s_r(0)
            direction = np.stack([np.cos(now.heading), np.sin(now.heading)], axis=1)
        mu = _idm_speeds(mu, use_idm, progress, direction, gap0, lead_row, lead_speed, params,
                         t, dt, min_gap, max_decel, clip_desired_gap)
        mu, sigma, seg = blend_step(mu, sigma, routes, dt, gain, noise, seg, window)
        mean[:, t], cov[:, t] = mu, sigma
    return mean, cov


def _kernel_input(
    value: np.ndarray, shape: tuple[int, ...], dtype: type = np.float64
) -> np.ndarray:
    """`value` as the array type the kernels are compiled for (C-contiguous, writable,
    `dtype`, `shape`): itself when it is one already (`idm_rows` writes none of its inputs),
    else a copy (`blend.kernel_array`)."""
    a: np.ndarray = np.asarray(value, dtype=dtype)
    if a.shape == shape and a.flags.c_contiguous and a.flags.writeable:
        return a
    return kernel_array(a, shape, dtype)


def idm_rollout(
    mu0: np.ndarray,
    routes: RouteBatch,
    dt: float,
    steps: int,
    gain: np.ndarray,
    noise: np.ndarray,
    params: IDMParams | np.ndarray,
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
    out_mean: np.ndarray | None = None,
    out_cov: np.ndarray | None = None,
    out_rows: np.ndarray | None = None,
    route_index: np.ndarray | None = None,
    backend: str = "numba",
) -> tuple[np.ndarray, np.ndarray]:
    """Joint rollout of R rows with IDM speeds (see the module docstring, step 2).

    Args:
        mu0: `[R, 4]` initial states (m, m/s).
        routes: R routes.
        gain, noise: `[R, 4]` blend gain K and per-step noise (see `blend_step`).
        params: IDM parameters broadcastable to `[R]`, or their `[R, 6]` array in
            `PARAM_NAMES` order (`IDMParams.as_array()`; what the filter's estimate gives).
        use_idm: `[R]` bool, rows whose speed follows the IDM (others: CV counterpart).
        gap0: `[R]` m initial bumper-to-bumper gap to the leader (ignored where not use_idm).
        lead_row: `[R]` int row of the leader (its predicted progress and speed), -1 for a
            leader without a row (it keeps `lead_speed`) or no leader.
        lead_speed: `[R]` m/s the constant speed of a row-less leader.
        seg_hint: `[R]` route segment near mu0.
        min_gap, max_decel, clip_desired_gap: as in `idm_acceleration`.
        out_mean, out_cov, out_rows: as `blend_rollout` (`[Q, T, ...]` outputs, row i to
            `out_rows[i]`).
        route_index: `[R]` row i follows route `route_index[i]` of `routes` (shared
            templates; default: route i), as `routes.take(route_index)` without the copy.
        backend: "numba" (`rollout_kernels.idm_rows`) or "numpy" (`idm_rollout_reference`).

    Returns:
        mean `[R, T, 4]`, cov `[R, T, 4, 4]` (Sigma_0 = 0), or the `out_*` arrays.
    """
    mu = _kernel_input(mu0, np.shape(mu0))
    r = mu.shape[0]
    gain, noise = _kernel_input(gain, (r, 4)), _kernel_input(noise, (r, 4))
    use_idm = _kernel_input(np.asarray(use_idm).reshape(r), (r,), np.bool_)
    lead_row = _kernel_input(np.asarray(lead_row).reshape(r), (r,), np.int64)
    lead_speed = np.where(use_idm, np.asarray(lead_speed, dtype=np.float64).reshape(r), 0.0)
    gap0 = np.where(use_idm, np.asarray(gap0, dtype=np.float64).reshape(r), 1e3)
    rows_out, mean, cov = rollout_outputs(r, steps, out_mean, out_cov, out_rows)
    if r == 0 or steps == 0:
        return mean, cov
    if backend == "numpy":
        row_routes = routes if route_index is None else routes.take(route_index)
        if not isinstance(params, IDMParams):
            params = IDMParams.from_array(np.broadcast_to(params, (r, 6)))
        m, c = idm_rollout_reference(mu, row_routes, dt, steps, gain, noise, params, use_idm,
                                     gap0, lead_row, lead_speed, seg_hint, window,
                                     min_gap=min_gap, max_decel=max_decel,
                                     clip_desired_gap=clip_desired_gap)
        mean[rows_out], cov[rows_out] = m, c
        return mean, cov
    theta = _kernel_input(params.as_array() if isinstance(params, IDMParams) else params,
                          (r, 6))
    geo, lo, hi, hint = _packed_rows(routes, r, route_index, seg_hint)
    km, kc, copied = kernel_outputs(mean, cov)
    idm_rows(mu, geo, lo, hi, hint, -1 if seg_hint is None else int(window), int(window),
             float(dt), int(steps), gain, noise, theta, use_idm, gap0, lead_row, lead_speed,
             float(min_gap), float(max_decel), bool(clip_desired_gap), km, kc, rows_out)
    if copied:
        mean[rows_out], cov[rows_out] = km[rows_out], kc[rows_out]
    return mean, cov


@njit(cache=True, nogil=True)
def _first_usable(
    valid: np.ndarray, heading_diff: np.ndarray, lane: np.ndarray, s: np.ndarray,
    seg: np.ndarray, agent_valid: np.ndarray, seg_offsets: np.ndarray,
    heading_threshold: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """`(agent, lane, s, hint)` of every valid agent with a usable association column
    (valid, |dtheta| <= threshold): its first (best) one; `hint` = the lane segment."""
    n, c = valid.shape
    col = np.full(n, -1, np.int64)
    count = 0
    for i in range(n):
        if agent_valid[i]:
            for j in range(c):
                if valid[i, j] and abs(heading_diff[i, j]) <= heading_threshold:
                    col[i] = j
                    count += 1
                    break
    agent, lane_out = np.empty(count, np.int64), np.empty(count, np.int64)
    s_out, hint = np.empty(count), np.empty(count, np.int64)
    k = 0
    for i in range(n):
        j = col[i]
        if j >= 0:
            agent[k], lane_out[k], s_out[k] = i, lane[i, j], s[i, j]
            hint[k] = seg[i, j] - seg_offsets[lane[i, j]]
            k += 1
    return agent, lane_out, s_out, hint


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
            seed=seed, clip_desired_gap=self.clip_desired_gap, backend=self.backend,
        )
        self._last_time: float | None = None
        # the association of the last scene `observe` associated, for its plan
        self.observed: KeptAssociation | None = None

    def reset(self) -> None:
        self.filter.reset()
        self._last_time = None
        self.observed = None

    # ------------------------------------------------------------------ observing

    def _association_key(self, max_candidates: int) -> tuple[float | None, float, int]:
        return (self.max_lateral, self.max_heading, int(max_candidates))

    def _observe_association(self, scene: Scene, index: MapIndex) -> Association:
        """The association `observe` reads (4 candidates, as a unimodal plan), kept in
        `observed` for the plan of the same scene (see `kept_association`)."""
        key = self._association_key(4)
        kept = self.observed
        if kept is not None and kept.matches(scene, key):
            return kept.association
        assoc = scene_association(scene, self.max_lateral, self.max_heading, 4, index=index)
        self.observed = KeptAssociation.of(scene, key, assoc)
        return assoc

    def plan(self, scene: Scene, horizon_s: float, index: MapIndex | None = None) -> LanePlan:
        """`LaneFollowingPredictor.plan`, on the association `observe` kept when it is this
        scene's (the same plan: `kept_association`)."""
        if index is None and scene.lanes is not None:
            index = self.map_index(scene.lanes)
        params = self.plan_params
        kept = self.observed
        assoc = None
        if kept is not None and kept.matches(scene, self._association_key(
                plan_candidates(params))):
            assoc = kept.association
        return make_plan(scene, horizon_s, params, index, association=assoc)

    def _agent_leaders(self, scene: Scene, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`(leader [N], gap [N])` of every agent on its first usable lane's route (-1, inf)."""
        n = scene.num_agents
        leader = np.full(n, -1, dtype=np.int64)
        gap = np.full(n, np.inf)
        lm = scene.lanes
        if lm is None or lm.num_segments == 0 or n < 2:
            return leader, gap
        index = self.map_index(lm)
        assoc = self._observe_association(scene, index)
        agent, lane, s, hint = _first_usable(
            assoc.valid, assoc.heading_diff, assoc.lane, assoc.s, assoc.seg, scene.valid,
            index.seg_offsets, self.heading_threshold)
        if agent.size == 0:
            return leader, gap
        need = np.maximum(s, 0.0) + self.lookahead + self.lateral_tol + self.route_margin
        # one straightest route per query, so row k is query k
        routes, _, _, route = index.routes.table_rows(lane, need, 1)
        found = find_leaders(
            routes, agent, s, state[:, 0:2], scene.heading,
            vehicle_lengths(scene.size, self.default_length), scene.valid,
            seg_hint=hint, lookahead=self.lookahead, lateral_tol=self.lateral_tol,
            heading_tol=self.heading_tol, route_index=route, backend=self.backend,
        )
        leader[agent] = found.leader
        gap[agent] = found.gap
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

    def predict(
        self, scene: Scene, horizon_s: float, dt: float, *, plan: LanePlan | None = None
    ) -> Prediction:
        model = self.name or f"{self.blend}-idm"
        pred, plan, state = self._start_prediction(scene, horizon_s, dt, model, plan)
        agent = plan.agent
        if agent.size == 0:
            return pred
        n, steps = scene.num_agents, pred.times.shape[0]

        mode = plan.mode
        routes, route = plan.route_batch(), plan.route_index  # shared templates, row index
        gain, noise = self._row_gains(plan)  # K and Sigma per row, Remark 1 included

        mu0 = state[agent]
        hint = plan.hint
        s0 = arc_length_on_routes(routes, mu0[:, 0:2], hint, self.window, route)
        speed = np.hypot(state[:, 2], state[:, 3])
        found = find_leaders(
            routes, agent, s0, state[:, 0:2], scene.heading,
            vehicle_lengths(scene.size, self.default_length), scene.valid,
            seg_hint=hint, lookahead=self.lookahead, lateral_tol=self.lateral_tol,
            heading_tol=self.heading_tol, route_index=route, backend=self.backend,
        )
        theta, count = self.filter.estimate(scene.ids, self.estimate)
        use = found.has_leader & (count[agent] >= self.min_observations)
        first_row = np.full(n, -1, dtype=np.int64)
        first_row[agent[mode == 0]] = np.flatnonzero(mode == 0)
        lead = np.maximum(found.leader, 0)
        lead_row = np.where(found.has_leader, first_row[lead], -1)
        m = pred.num_modes
        idm_rollout(
            mu0, routes, dt, steps, gain, noise, theta[agent], use,
            found.gap, lead_row, speed[lead], hint, self.window,
            out_mean=pred.mean.reshape(n * m, steps, 4),
            out_cov=pred.cov.reshape(n * m, steps, 4, 4),
            out_rows=agent * m + mode, route_index=route, backend=self.backend,
            clip_desired_gap=self.clip_desired_gap,
        )
        mark_lane_rows(pred, plan)
        return pred


def _factory(blend: str, multimodal: bool, name: str) -> Callable[..., Predictor]:
    def make(**params: object) -> Predictor:
        if "blend" in params or (not multimodal and "max_modes" in params):
            fixed = "blend" if multimodal else "blend and max_modes"
            raise TypeError(f"{name} fixes {fixed}")
        if blend == "ls":
            # ls-idm is ls-cv with IDM speeds: the same (fitted) variances; ls-idm-mm those
            # of ls-cv-mm
            params.setdefault("sigma_ls2", DEFAULT_SIGMA_LS2_SNAP if multimodal
                              else LS_CV_SIGMA_LS2)
            if not multimodal:
                params.setdefault("sigma_cv2", LS_CV_SIGMA_CV2)
        else:  # glk-idm is glk-cv with IDM speeds: its defaults; glk-idm-mm glk-cv-mm's
            glk_defaults(params, fitted_lane=not multimodal)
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
