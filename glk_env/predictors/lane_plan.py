"""Which agent follows which route: `LanePlan`, a pure function of (parameters, scene, index).

    scene --associate--> candidate lanes --heading threshold--> usable lanes
          --routes (MapIndex.routes)--> (agent, mode) rows with probabilities   = LanePlan

`make_plan(scene, horizon_s, params, index)` computes it; the lane-following predictors call
it with their `PlanParams`, and `glk_env.predictors.joint.predict_together` calls it once for
every group of models sharing one `PlanParams`. The row building is compiled
(`_plan_candidates`, `_plan_rows`); the association and route lookups are those of
`glk_env.geometry` (`associate_gated`, `RouteStore.table_rows`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from glk_env.geometry.association import (
    DEFAULT_HEADING_SCALE,
    DEFAULT_LATERAL_SCALE,
    Association,
    _empty,
    associate_gated,
)
from glk_env.geometry.map_index import MapIndex
from glk_env.geometry.routes import RouteBatch
from glk_env.predictors.cue_rows import plan_cue_loglik
from glk_env.predictors.route_cues import RouteCues
from glk_env.scene import Scene

__all__ = ["LanePlan", "PlanParams", "make_plan", "plan_candidates", "scene_association"]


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
    Agents of the scene without a row (no usable lane) are CV fallbacks. The arrays are
    read-only: one plan may serve several models (`predict_together`).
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


@dataclass(frozen=True)
class PlanParams:
    """Everything a `LanePlan` depends on besides the scene, its horizon and the map.

    Models with equal `PlanParams` share one plan (`predict_together`).

    Attributes:
        max_lateral: m, association gate (None = half of each lane's width).
        max_heading: rad, association heading gate.
        heading_threshold: rad, beyond it lane keeping is invalid (CV fallback).
        max_modes: modes per agent (1 = unimodal: the best usable lane's straightest route).
        max_routes_per_lane: routes per lane when multi-modal (forks branch).
        route_margin: m of route beyond `s + |v| horizon`.
        route_model: "cues" (the routes ranked by `route_cues`, modes most probable first,
            one-mode models take the most probable) or "equal" (before issue 15: a lane's
            routes split its probability equally, one-mode models take the straightest).
        route_cues: the cues and their scales (`glk_env.predictors.route_cues`).
    """

    max_lateral: float | None
    max_heading: float
    heading_threshold: float
    max_modes: int
    max_routes_per_lane: int
    route_margin: float
    route_model: str = "cues"
    route_cues: RouteCues = RouteCues()  # noqa: RUF009 (frozen: one shared default is safe)

    def __hash__(self) -> int:
        # frozen, so hashed once: `predict_together` keys its dicts by these every step, and
        # the generated hash walks every field of the nested RouteCues each time
        cached = self.__dict__.get("_hash")
        if cached is None:
            cached = hash(tuple(getattr(self, f.name) for f in dataclasses.fields(self)))
            object.__setattr__(self, "_hash", cached)
        return int(cached)


def scene_association(
    scene: Scene,
    max_lateral: float | None,
    max_heading: float,
    max_candidates: int,
    *,
    index: MapIndex | None = None,
) -> Association:
    """`associate` of the scene's agents (`[N, C]` fields; invalid agents at the origin with
    heading 0, as `scene_state`), with `index` (this map's `MapIndex`; built without).

    Needs `scene.lanes` (ValueError without); thresholds as `associate` (m, rad).
    """
    lanes = scene.lanes
    if lanes is None:
        raise ValueError("scene_association: the scene has no lane map (scene.lanes is None)")
    index = MapIndex.of(lanes, index)
    return _associate_scene(scene, index, max_lateral, max_heading, max_candidates)


def _associate_scene(
    scene: Scene, index: MapIndex, max_lateral: float | None, max_heading: float,
    max_candidates: int,
) -> Association:
    n = scene.num_agents
    if n == 0 or index.lane_map.num_segments == 0:
        return _empty(n, int(max_candidates))
    # as `scene_state`: valid agents are finite (`Scene` checks), invalid ones may hold NaN
    valid = scene.valid
    position = np.where(valid[:, None], scene.position, 0.0)
    heading = np.where(valid, scene.heading, 0.0)
    return associate_gated(index.gate(max_lateral), position, heading, max_heading,
                           max(int(max_candidates), 1), DEFAULT_LATERAL_SCALE,
                           DEFAULT_HEADING_SCALE)


def _freeze(*arrays: np.ndarray) -> None:
    for a in arrays:
        a.flags.writeable = False


def plan_candidates(params: PlanParams) -> int:
    """The association columns (`max_candidates`) a plan with `params` reads."""
    return max(params.max_modes, 4)


def make_plan(
    scene: Scene, horizon_s: float, params: PlanParams, index: MapIndex | None = None,
    *, association: Association | None = None,
) -> LanePlan:
    """Associate lanes, apply the heading threshold and build routes (no rollout).

    `index` is the `MapIndex` of `scene.lanes` (built for this call when None). A pure
    function: equal inputs give equal plans, whatever the index has seen before.
    `association`: the caller's `scene_association(scene, params.max_lateral,
    params.max_heading, plan_candidates(params))` of this scene when it has it already
    (an IDM model's `observe` made it), used instead of associating again.
    """
    n = scene.num_agents
    lm = scene.lanes
    if lm is None or lm.num_segments == 0 or n == 0:
        return LanePlan.empty()
    index = MapIndex.of(lm, index)
    ranked = params.route_model == "cues"
    every_route = params.max_modes > 1 or ranked  # every usable lane and route is a candidate
    assoc = association if association is not None else _associate_scene(
        scene, index, params.max_lateral, params.max_heading, plan_candidates(params))
    cand_agent, cand_col, lane_c, need = _plan_candidates(
        assoc.valid, assoc.heading_diff, assoc.lane, assoc.s, scene.valid, scene.velocity,
        params.heading_threshold, every_route, float(horizon_s), params.route_margin)
    if cand_agent.size == 0:
        return LanePlan.empty()
    routes, rq, _, row_route = index.routes.table_rows(
        lane_c, need, params.max_routes_per_lane if every_route else 1)
    loglik = (plan_cue_loglik(scene, params.route_cues, assoc, routes, cand_agent[rq],
                              cand_col[rq], row_route) if ranked else np.zeros(rq.shape[0]))
    agent, mode, prob, lane, hint, d0, dh0, route_index = _plan_rows(
        cand_agent, cand_col, lane_c, assoc.score, assoc.seg, assoc.d, assoc.heading_diff,
        index.seg_offsets, rq, row_route, n, params.max_modes, loglik, ranked)
    _freeze(agent, mode, prob, lane, hint, d0, dh0, route_index)
    return LanePlan(
        agent=agent, mode=mode, prob=prob, lane=lane, hint=hint, d0=d0, dh0=dh0,
        route_index=route_index, routes=routes,
        num_modes=int(mode.max()) + 1 if mode.size else 1,
    )


@njit(cache=True, nogil=True)
def _plan_candidates(
    valid: np.ndarray, heading_diff: np.ndarray, lane: np.ndarray, s: np.ndarray,
    agent_valid: np.ndarray, velocity: np.ndarray, heading_threshold: float, every_lane: bool,
    horizon_s: float, route_margin: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The (agent, association column) candidates, agent-major: every usable column when
    `every_lane` (multimodal, or routes ranked by cues), else the first (best) usable
    one; usable = valid, |dtheta| <= threshold and
    a valid agent (`velocity [N, 2]` m/s is read for those only). Returns `(agent, col,
    lane, need)`, need = the route length (m) `max(s, 0) + |v| horizon + margin`."""
    n, c = valid.shape
    usable = np.zeros((n, c), np.bool_)
    count = 0
    for i in range(n):
        if not agent_valid[i]:
            continue
        for j in range(c):
            if valid[i, j] and abs(heading_diff[i, j]) <= heading_threshold:
                usable[i, j] = True
                count += 1
                if not every_lane:
                    break
    agent = np.empty(count, np.int64)
    col = np.empty(count, np.int64)
    lane_c = np.empty(count, np.int64)
    need = np.empty(count)
    k = 0
    for i in range(n):
        if not agent_valid[i]:
            continue
        speed = math.hypot(velocity[i, 0], velocity[i, 1])
        for j in range(c):
            if usable[i, j]:
                agent[k], col[k], lane_c[k] = i, j, lane[i, j]
                need[k] = max(s[i, j], 0.0) + speed * horizon_s + route_margin
                k += 1
    return agent, col, lane_c, need


@njit(cache=True, nogil=True)
def _row_weights(
    cand_agent: np.ndarray, cand_col: np.ndarray, score: np.ndarray, row_query: np.ndarray,
    n: int, loglik: np.ndarray, ranked: bool,
) -> np.ndarray:
    """`[R]` unnormalised row weights.

    "equal": `w = exp(-(score - best) / 2) / (routes of that lane)` (the split before issue
    15). Ranked: `log w = -(score - best) / 2 - log(routes of the lane) + loglik`, shifted by
    the agent's largest log w before `exp` (so the best row has weight 1)."""
    q = cand_agent.shape[0]
    nrow = row_query.shape[0]
    best = np.full(n, np.inf)
    for k in range(q):
        best[cand_agent[k]] = min(best[cand_agent[k]], score[cand_agent[k], cand_col[k]])
    routes_of = np.zeros(q, np.int64)
    for r in range(nrow):
        routes_of[row_query[r]] += 1
    w = np.empty(nrow)
    top = np.full(n, -np.inf)
    for r in range(nrow):
        c = row_query[r]
        a, j = cand_agent[c], cand_col[c]
        if ranked:
            w[r] = -0.5 * (score[a, j] - best[a]) - math.log(routes_of[c]) + loglik[r]
            top[a] = max(top[a], w[r])
        else:
            w[r] = math.exp(-0.5 * (score[a, j] - best[a])) / routes_of[c]
    if ranked:
        for r in range(nrow):
            w[r] = math.exp(w[r] - top[cand_agent[row_query[r]]])
    return w


@njit(cache=True, nogil=True)
def _row_order(row_agent: np.ndarray, w: np.ndarray, ranked: bool) -> np.ndarray:
    """`[R]` the rows in mode order: agent-major (rows arrive grouped by agent); within an
    agent the arrival order ("equal": best lane first, straightest route first) or, ranked,
    by decreasing weight (a stable insertion sort: ties keep the arrival order)."""
    nrow = row_agent.shape[0]
    order = np.arange(nrow)
    if not ranked:
        return order
    start = 0
    while start < nrow:
        end = start
        while end < nrow and row_agent[end] == row_agent[start]:
            end += 1
        for i in range(start + 1, end):
            r = order[i]
            k = i
            while k > start and w[order[k - 1]] < w[r]:
                order[k] = order[k - 1]
                k -= 1
            order[k] = r
        start = end
    return order


@njit(cache=True, nogil=True)
def _plan_rows(
    cand_agent: np.ndarray, cand_col: np.ndarray, lane_c: np.ndarray, score: np.ndarray,
    seg: np.ndarray, d: np.ndarray, heading_diff: np.ndarray, seg_offsets: np.ndarray,
    row_query: np.ndarray, row_route: np.ndarray, n: int, max_modes: int,
    loglik: np.ndarray, ranked: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
           np.ndarray, np.ndarray]:
    """The plan's rows from the candidates' (query-grouped) route rows.

    Mode = rank of the row among its agent's rows in `_row_order`, kept below `max_modes`.
    Probability: the row's `_row_weights`, normalised over the agent's kept rows. Returns
    `(agent, mode, prob, lane, hint, d0, dh0, route_index)`."""
    nrow = row_query.shape[0]
    w = _row_weights(cand_agent, cand_col, score, row_query, n, loglik, ranked)
    row_agent = np.empty(nrow, np.int64)
    for r in range(nrow):
        row_agent[r] = cand_agent[row_query[r]]
    order = _row_order(row_agent, w, ranked)
    seen = np.zeros(n, np.int64)  # rows met per agent so far
    kept = 0
    for i in range(nrow):
        a = row_agent[order[i]]
        kept += seen[a] < max_modes
        seen[a] += 1
    agent, mode = np.empty(kept, np.int64), np.empty(kept, np.int64)
    prob, lane = np.empty(kept), np.empty(kept, np.int64)
    hint, d0 = np.empty(kept, np.int64), np.empty(kept)
    dh0, route_index = np.empty(kept), np.empty(kept, np.int64)
    total = np.zeros(n)
    seen[:] = 0
    k = 0
    for i in range(nrow):
        r = order[i]
        c = row_query[r]
        a, j = cand_agent[c], cand_col[c]
        m = seen[a]
        seen[a] += 1
        if m >= max_modes:
            continue
        agent[k], mode[k], prob[k], lane[k] = a, m, w[r], lane_c[c]
        hint[k] = seg[a, j] - seg_offsets[lane_c[c]]
        d0[k], dh0[k], route_index[k] = d[a, j], heading_diff[a, j], row_route[r]
        total[a] += w[r]
        k += 1
    for k in range(kept):
        prob[k] = prob[k] / total[agent[k]]
    return agent, mode, prob, lane, hint, d0, dh0, route_index
