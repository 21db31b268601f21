"""Associate agents with candidate lanes by lateral distance and heading difference.

Candidate lane l of an agent at position p with heading psi (its nearest segment on l, the
conventions of `glk_env.geometry.projection`) is kept when

    distance(p, lane l) <= max_lateral      (clamped distance, m; so a point far beyond a
                                             lane end is not associated with its extension)
    |wrap(psi - theta_l)| <= max_heading    (rad)

and, where the lane has a predecessor (successor), the point does not project before its
start (past its end): lanes extrapolate only at the map's boundaries. Candidates are ranked
by the score (a Gaussian negative log-likelihood, smaller is better)

    score = (d / lateral_scale)^2 + (wrap(psi - theta_l) / heading_scale)^2

which the multi-modal predictors turn into probabilities `p ~ exp(-score / 2)`.
Defaults: `max_lateral = 0.5 * lane width` (the agent's centre inside the lane; 1.75 m for
3.5 m lanes), `max_heading = pi/4`,
`lateral_scale = 1.0 m`, `heading_scale = 0.25 rad`. The GLK fallback threshold (pi/6) is a
predictor parameter, applied on top of this.

Ties: a lane's nearest segment is the one of smallest clamped distance; at equal distance
(within `TIE_DISTANCE_M`, 1e-9 m) the one with the nearest piece midpoint (see
`AssociationGate`), then the lower segment index. In the outer wedge of a vertex both
neighbouring segments clamp to the vertex and their distances differ by rounding only:
without the tolerance, rounding would pick the segment, and with it the lane heading.
Equal scores rank the lower lane index first. Both rules are order-free (but for chains of
near-ties 1e-9 m apart), so the result does not depend on how the candidates were found.

The search is compiled (`_associate_agents`): a uniform grid over segment pieces proposes
the candidates of each agent (the 3 x 3 cells around it), and the distances come from the
one projection primitive `glk_env.geometry.kernels.clamped_sq_distance`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numba
import numpy as np
from numba import njit, prange

from glk_env.geometry.kernels import clamped_sq_distance
from glk_env.geometry.lane_map import LaneMap
from glk_env.geometry.projection import _as_points, _segment_frame

if TYPE_CHECKING:
    from glk_env.geometry.map_index import MapIndex

__all__ = [
    "DEFAULT_HEADING_SCALE",
    "DEFAULT_LATERAL_SCALE",
    "DEFAULT_MAX_HEADING",
    "DEFAULT_MAX_LATERAL_FRACTION",
    "PARALLEL_MIN_AGENTS",
    "Association",
    "AssociationGate",
    "associate",
    "associate_gated",
    "build_gate",
]

DEFAULT_MAX_HEADING = np.pi / 4  # rad
# of the lane width: an agent belongs to a lane when its centre lies inside it. A wider gate
# (0.75) snapped cars parked at the kerb of the real AV2 scenario onto the lane centre and
# cost LS-CV 0.8 m of ADE there (experiments/results/paper_tables.md, docs/models.md).
DEFAULT_MAX_LATERAL_FRACTION = 0.5
DEFAULT_LATERAL_SCALE = 1.0  # m
DEFAULT_HEADING_SCALE = 0.25  # rad
PARALLEL_MIN_AGENTS = 2000
"""From this many agents on, association splits them over numba's threads (below it the
threads' start-up costs more than they save)."""
_PIECE_M = 8.0  # m, longest piece of a segment in the candidate grid
# m: clamped distances this close are a tie (in a vertex's outer wedge they differ by
# rounding only), decided by the nearest piece midpoint
TIE_DISTANCE_M = 1e-9
_LINK_TOL_M = 1e-6  # m, projections this far beyond a linked lane end still count as on it
# Rows of `AssociationGate.seg_tab`: what the distance screen of every pair reads.
_TAB_SX, _TAB_SY, _TAB_UX, _TAB_UY, _TAB_LEN, _TAB_THR = range(6)
# Rows of `AssociationGate.seg_out`: what the chosen (agent, lane) pairs read.
(_SEG_HEADING, _SEG_CURVATURE, _SEG_LO, _SEG_HI, _SEG_S0, _SEG_S_MIN, _SEG_S_MAX,
 _SEG_LIM) = range(8)
# Rows of the float output block (`[7, N, C]`).
_OUT_S, _OUT_D, _OUT_HEADING, _OUT_DH, _OUT_CURVATURE, _OUT_DIST, _OUT_SCORE = range(7)


@dataclass(frozen=True)
class Association:
    """Up to C candidate lanes per agent, best first (invalid slots last, finite zeros).

    Attributes:
        lane: `[N, C]` int lane index, -1 where invalid.
        seg: `[N, C]` int map segment index, -1 where invalid.
        s: `[N, C]` m, arc length on the lane (extrapolated at lane ends).
        d: `[N, C]` m, signed lateral offset (left positive).
        lane_heading: `[N, C]` rad, theta_l.
        heading_diff: `[N, C]` rad, wrap(agent heading - theta_l).
        curvature: `[N, C]` 1/m.
        distance: `[N, C]` m, clamped distance to the lane.
        score: `[N, C]` (see module docstring), +inf where invalid.
        valid: `[N, C]` bool.
    """

    lane: np.ndarray
    seg: np.ndarray
    s: np.ndarray
    d: np.ndarray
    lane_heading: np.ndarray
    heading_diff: np.ndarray
    curvature: np.ndarray
    distance: np.ndarray
    score: np.ndarray
    valid: np.ndarray

    @property
    def num_candidates(self) -> np.ndarray:
        """`[N]` int, valid candidates per agent."""
        return self.valid.sum(axis=1)


@dataclass(frozen=True, eq=False)
class AssociationGate:
    """The constants of `associate` for one map and one `max_lateral` (`build_gate`).

    S segments, P pieces (segments cut into equal pieces no longer than `_PIECE_M`, so one
    long straight segment does not widen every search), L lanes.

    Every segment within its lane's lateral limit of an agent has a piece midpoint within
    `cell` (largest limit + half the longest piece) of it, so the pieces of the 3 x 3 grid
    cells around the agent (cells of side `cell`) hold all its candidates.

    Attributes:
        cell: m, grid cell side.  x0, y0: m, grid origin.  nx, ny: grid cells per axis.
        cell_key: `[Cu]` int sorted keys `ix * ny + iy` of the non-empty cells.
        cell_start: `[Cu + 1]` int, cell u holds `cell_piece[cell_start[u]:cell_start[u+1]]`.
        cell_piece: `[P]` int piece indices, cell after cell.
        piece_mid: `[2, P]` m piece midpoints.  piece_seg: `[P]` int segment of each piece.
        seg_tab: `[6, S]` start x, y (m), unit tangent x, y, length (m), screen threshold
            `lim^2 (1 + 1e-9)` (m^2), lim the segment lane's lateral limit.
        seg_out: `[8, S]` heading (rad), curvature (1/m), clip bounds of the foot lo, hi (m;
            -inf / +inf on a lane's first / last segment, which extrapolate), s0 (m), the
            link gate s_min, s_max (m; +-inf where the lane has no predecessor / successor),
            lim (m).
        seg_lane: `[S]` int.  num_lanes: L.
    """

    cell: float
    x0: float
    y0: float
    nx: int
    ny: int
    cell_key: np.ndarray
    cell_start: np.ndarray
    cell_piece: np.ndarray
    piece_mid: np.ndarray
    piece_seg: np.ndarray
    seg_tab: np.ndarray
    seg_out: np.ndarray
    seg_lane: np.ndarray
    num_lanes: int


def _pieces(lane_map: LaneMap) -> tuple[np.ndarray, np.ndarray, float]:
    """`(mid [P, 2] m, piece_seg [P], half)`: segments cut into pieces of <= `_PIECE_M`."""
    length = lane_map.seg_length
    pieces = np.maximum(np.ceil(length / _PIECE_M), 1).astype(np.int64)
    seg = np.repeat(np.arange(length.shape[0]), pieces)
    first = np.cumsum(pieces) - pieces
    frac = (np.arange(seg.shape[0]) - first[seg] + 0.5) / pieces[seg]
    a, b = lane_map.seg_start[seg], lane_map.seg_end[seg]
    return a + frac[:, None] * (b - a), seg, 0.5 * float((length / pieces).max())


def _lateral_limits(lane_map: LaneMap, max_lateral: float | None) -> np.ndarray:
    """`[L]` m, each lane's lateral limit."""
    if max_lateral is None:
        return DEFAULT_MAX_LATERAL_FRACTION * lane_map.widths
    return np.full(lane_map.num_lanes, float(max_lateral))


def _segment_tables(lane_map: LaneMap, lim: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`seg_tab [6, S]` and `seg_out [8, S]` of `AssociationGate` (lim `[S]` m)."""
    u, length = _segment_frame(lane_map)
    lane = lane_map.seg_lane
    # a superset of hypot(dx, dy) <= lim, compared with dx^2 + dy^2
    seg_tab = np.stack([lane_map.seg_start[:, 0], lane_map.seg_start[:, 1], u[:, 0], u[:, 1],
                        length, lim * lim * (1.0 + 1e-9)])
    # A lane extrapolates only at a true map boundary: a point before the start of a lane
    # that has a predecessor (or past the end of one with a successor) belongs to that
    # neighbour. Without this, a car 0.5 m before a junction was matched to whichever turn
    # lane its heading jitter pointed at, extrapolated backwards.
    has_succ = np.array([len(nx) > 0 for nx in lane_map.successors], dtype=bool)
    has_pred = np.zeros(lane_map.num_lanes, dtype=bool)
    has_pred[np.asarray([j for nx in lane_map.successors for j in nx], dtype=np.int64)] = True
    seg_out = np.stack([
        lane_map.seg_heading,
        lane_map.seg_curvature,
        np.where(lane_map.seg_first, -np.inf, 0.0),
        np.where(lane_map.seg_last, np.inf, length),
        lane_map.seg_s0,
        np.where(has_pred[lane], -_LINK_TOL_M, -np.inf),
        np.where(has_succ[lane], lane_map.lengths[lane] + _LINK_TOL_M, np.inf),
        lim,
    ])
    return np.ascontiguousarray(seg_tab), np.ascontiguousarray(seg_out)


def build_gate(lane_map: LaneMap, max_lateral: float | None) -> AssociationGate:
    """The `AssociationGate` of a map with at least one segment (`MapIndex.gate` keeps it)."""
    if lane_map.num_segments == 0:
        raise ValueError("build_gate: the lane map has no segment")
    mid, piece_seg, half = _pieces(lane_map)
    lat = _lateral_limits(lane_map, max_lateral)
    seg_tab, seg_out = _segment_tables(lane_map, lat[lane_map.seg_lane])
    cell = float(lat.max()) + half + 1e-9
    x0, y0 = float(mid[:, 0].min()), float(mid[:, 1].min())
    ix = np.floor((mid[:, 0] - x0) / cell).astype(np.int64)
    iy = np.floor((mid[:, 1] - y0) / cell).astype(np.int64)
    nx, ny = int(ix.max()) + 1, int(iy.max()) + 1
    key = ix * ny + iy
    order = np.argsort(key, kind="stable")
    cell_key, start = np.unique(key[order], return_index=True)
    return AssociationGate(
        cell=cell, x0=x0, y0=y0, nx=nx, ny=ny,
        cell_key=cell_key,
        cell_start=np.append(start, order.shape[0]).astype(np.int64),
        cell_piece=order.astype(np.int64),
        piece_mid=np.ascontiguousarray(mid.T),
        piece_seg=piece_seg.astype(np.int64),
        seg_tab=seg_tab,
        seg_out=seg_out,
        seg_lane=lane_map.seg_lane.astype(np.int64),
        num_lanes=lane_map.num_lanes,
    )


def _check_positive(name: str, value: float) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"associate: {name} must be a finite number > 0, got {value!r}")
    return v


def associate(
    lane_map: LaneMap,
    position: np.ndarray,
    heading: np.ndarray,
    max_lateral: float | None = None,
    max_heading: float = DEFAULT_MAX_HEADING,
    max_candidates: int = 4,
    lateral_scale: float = DEFAULT_LATERAL_SCALE,
    heading_scale: float = DEFAULT_HEADING_SCALE,
    *,
    index: MapIndex | None = None,
) -> Association:
    """Candidate lanes of N agents, ranked by score.

    Args:
        position: `[N, 2]` m.
        heading: `[N]` rad.
        max_lateral: m; None = `DEFAULT_MAX_LATERAL_FRACTION` x each lane's width.
        max_heading: rad, largest |heading difference| kept.
        max_candidates: C, the number of columns returned.
        lateral_scale, heading_scale: score scales (m, rad).
        index: this map's `glk_env.geometry.MapIndex`, which keeps the search grid
            (`MapIndex.gate`); without, it is built for this call.

    Raises:
        ValueError: naming the parameter on bad thresholds or shapes.
    """
    p = _as_points(position, "position")
    n = p.shape[0]
    psi = np.asarray(heading, dtype=np.float64)
    if psi.shape != (n,):
        raise ValueError(f"heading must have shape [{n}], got {psi.shape}")
    if not np.all(np.isfinite(psi)):
        i = int(np.flatnonzero(~np.isfinite(psi))[0])
        raise ValueError(f"associate: heading[{i}] = {float(psi[i])!r} is not finite")
    if max_candidates < 1:
        raise ValueError(f"associate: max_candidates must be >= 1, got {max_candidates}")
    max_heading = _check_positive("max_heading", max_heading)
    lateral_scale = _check_positive("lateral_scale", lateral_scale)
    heading_scale = _check_positive("heading_scale", heading_scale)
    if max_lateral is not None:
        max_lateral = _check_positive("max_lateral", max_lateral)
    c = int(max_candidates)
    if n == 0 or lane_map.num_segments == 0:
        return _empty(n, c)
    if index is None:
        gate = build_gate(lane_map, max_lateral)
    else:
        index.check(lane_map)
        gate = index.gate(max_lateral)
    return associate_gated(gate, p, psi, max_heading, c, lateral_scale, heading_scale)


def associate_gated(
    gate: AssociationGate,
    position: np.ndarray,
    heading: np.ndarray,
    max_heading: float,
    max_candidates: int,
    lateral_scale: float,
    heading_scale: float,
) -> Association:
    """`associate` with the map's gate, on inputs it already checked (finite `[N, 2]` m
    positions and `[N]` rad headings, N >= 1, positive thresholds): the predictors' path."""
    n, c = position.shape[0], int(max_candidates)
    p = position
    psi = np.ascontiguousarray(heading, dtype=np.float64)
    floats = np.empty((7, n, c))
    ints = np.empty((2, n, c), dtype=np.int64)
    valid = np.empty((n, c), dtype=np.bool_)
    args = (
        np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1]), psi,
        gate.cell, gate.x0, gate.y0, gate.nx, gate.ny, gate.cell_key, gate.cell_start,
        gate.cell_piece, gate.piece_mid, gate.piece_seg, gate.seg_tab, gate.seg_out,
        gate.seg_lane, gate.num_lanes, max_heading, lateral_scale, heading_scale,
        floats, ints, valid,
    )
    if n >= PARALLEL_MIN_AGENTS:
        _associate_parallel(4 * numba.get_num_threads(), args)
    else:
        _associate_agents(0, n, *args)
    return Association(
        lane=ints[0], seg=ints[1], s=floats[_OUT_S], d=floats[_OUT_D],
        lane_heading=floats[_OUT_HEADING], heading_diff=floats[_OUT_DH],
        curvature=floats[_OUT_CURVATURE], distance=floats[_OUT_DIST],
        score=floats[_OUT_SCORE], valid=valid,
    )


@njit(cache=True, nogil=True)
def _nearest_per_lane(
    px: float, py: float, stamp: int, cell: float, x0: float, y0: float, nx: int, ny: int,
    cell_key: np.ndarray, cell_start: np.ndarray, cell_piece: np.ndarray,
    piece_mid: np.ndarray, piece_seg: np.ndarray, seg_tab: np.ndarray, seg_lane: np.ndarray,
    seen: np.ndarray, slot_of: np.ndarray, best: np.ndarray, best_seg: np.ndarray,
    slot_lane: np.ndarray,
) -> int:
    """Each lane's nearest segment to `(px, py)` among the pieces of the 3 x 3 cells
    around it that pass the distance screen. Fills slots `0 .. k-1` of `best [k, 5]`
    (dist, piece-mid d^2, rx, ry, along), `best_seg`, `slot_lane`; returns k.

    `seen [L]` marks the lanes met for this agent with `stamp` (no per-agent reset)."""
    k = 0
    fx = (px - x0) / cell
    fy = (py - y0) / cell
    if not (-1.0 <= fx < nx + 1.0 and -1.0 <= fy < ny + 1.0):
        return 0  # no cell within reach (also guards the int conversion)
    cx, cy = math.floor(fx), math.floor(fy)
    for gx in range(max(cx - 1, 0), min(cx + 2, nx)):
        for gy in range(max(cy - 1, 0), min(cy + 2, ny)):
            key = gx * ny + gy
            u = np.searchsorted(cell_key, key)
            if u >= cell_key.shape[0] or cell_key[u] != key:
                continue
            for q in range(cell_start[u], cell_start[u + 1]):
                piece = cell_piece[q]
                g = piece_seg[piece]
                rx, ry, along, d2 = clamped_sq_distance(
                    px, py, seg_tab[0, g], seg_tab[1, g], seg_tab[2, g], seg_tab[3, g],
                    seg_tab[4, g])
                if not d2 <= seg_tab[5, g]:
                    continue
                dist = math.sqrt(d2)
                mx, my = px - piece_mid[0, piece], py - piece_mid[1, piece]
                mid2 = mx * mx + my * my
                lane = seg_lane[g]
                if seen[lane] != stamp:
                    seen[lane] = stamp
                    j = k
                    slot_of[lane] = j
                    slot_lane[j] = lane
                    k += 1
                else:
                    j = slot_of[lane]
                    b = best[j]
                    # tie rule: (distance, piece midpoint, segment index), distances within
                    # TIE_DISTANCE_M equal (a vertex's outer wedge: both neighbours clamp to
                    # the vertex, and rounding alone would pick one, and the lane heading)
                    if not (dist < b[0] - TIE_DISTANCE_M or (
                            dist <= b[0] + TIE_DISTANCE_M and (
                                mid2 < b[1] or (mid2 == b[1] and g < best_seg[j])))):
                        continue
                best[j, 0], best[j, 1], best[j, 2], best[j, 3], best[j, 4] = (
                    dist, mid2, rx, ry, along)
                best_seg[j] = g
    return k


@njit(cache=True, nogil=True, parallel=True)
def _associate_parallel(chunks: int, args: tuple) -> None:  # type: ignore[type-arg]
    """`_associate_agents(0, N, *args)` with the agents split into `chunks` over numba's
    threads (agents are independent; each chunk has its own scratch arrays)."""
    n = args[0].shape[0]
    size = (n + chunks - 1) // chunks
    for b in prange(chunks):
        lo = b * size
        hi = min(lo + size, n)
        if lo < hi:
            _associate_agents(lo, hi, *args)


@njit(cache=True, nogil=True)
def _associate_agents(
    lo: int, hi: int,
    px: np.ndarray, py: np.ndarray, psi: np.ndarray, cell: float, x0: float, y0: float,
    nx: int, ny: int, cell_key: np.ndarray, cell_start: np.ndarray, cell_piece: np.ndarray,
    piece_mid: np.ndarray, piece_seg: np.ndarray, seg_tab: np.ndarray, seg_out: np.ndarray,
    seg_lane: np.ndarray, num_lanes: int, max_heading: float, lateral_scale: float,
    heading_scale: float, floats: np.ndarray, ints: np.ndarray, valid: np.ndarray,
) -> None:
    """Gate and rank the lanes of agents `lo .. hi - 1` into `floats [7, N, C]` (rows
    `_OUT_*`), `ints [2, N, C]` (lane, segment) and `valid [N, C]`; invalid slots 0, -1,
    score +inf."""
    c = valid.shape[1]
    seen = np.full(num_lanes, -1, np.int64)
    slot_of = np.empty(num_lanes, np.int64)
    best = np.empty((num_lanes, 5))
    best_seg = np.empty(num_lanes, np.int64)
    slot_lane = np.empty(num_lanes, np.int64)
    top = np.empty(c, np.int64)  # slots of the kept lanes, best first
    two_pi = 2.0 * np.pi
    for i in range(lo, hi):
        k = _nearest_per_lane(px[i], py[i], i, cell, x0, y0, nx, ny, cell_key, cell_start,
                              cell_piece, piece_mid, piece_seg, seg_tab, seg_lane, seen,
                              slot_of, best, best_seg, slot_lane)
        kept = 0
        for j in range(k):
            g = best_seg[j]
            # s = clip(along, lo, hi) + s0: lane ends extrapolate
            s = min(max(best[j, 4], seg_out[2, g]), seg_out[3, g]) + seg_out[4, g]
            # d = cross(u, p - a): left of the driving direction is positive
            d = seg_tab[2, g] * best[j, 3] - seg_tab[3, g] * best[j, 2]
            dh = ((psi[i] - seg_out[0, g]) + np.pi) % two_pi - np.pi  # wrap(psi - theta_l)
            if not (abs(dh) <= max_heading and best[j, 0] <= seg_out[7, g]
                    and seg_out[5, g] <= s <= seg_out[6, g]):
                continue
            dl, hl = d / lateral_scale, dh / heading_scale
            score = dl * dl + hl * hl  # (d / lateral_scale)^2 + (dtheta / heading_scale)^2
            best[j, 1], best[j, 2], best[j, 3] = s, d, dh  # reuse: mid2, rx, ry are spent
            best[j, 4] = score
            # insert into the top list: by score, equal scores by lane index
            pos = kept
            while pos > 0:
                o = top[pos - 1]
                if best[o, 4] < score or (best[o, 4] == score and slot_lane[o] < slot_lane[j]):
                    break
                pos -= 1
            if pos >= c:
                continue
            for q in range(min(kept, c - 1), pos, -1):
                top[q] = top[q - 1]
            top[pos] = j
            kept = min(kept + 1, c)
        for r in range(c):
            if r < kept:
                j = top[r]
                g = best_seg[j]
                floats[0, i, r], floats[1, i, r] = best[j, 1], best[j, 2]
                floats[2, i, r], floats[3, i, r] = seg_out[0, g], best[j, 3]
                floats[4, i, r], floats[5, i, r] = seg_out[1, g], best[j, 0]
                floats[6, i, r] = best[j, 4]
                ints[0, i, r], ints[1, i, r] = slot_lane[j], g
                valid[i, r] = True
            else:
                for f in range(6):
                    floats[f, i, r] = 0.0
                floats[6, i, r] = np.inf
                ints[0, i, r], ints[1, i, r] = -1, -1
                valid[i, r] = False


def _empty(n: int, c: int) -> Association:
    z = np.zeros((n, c))
    return Association(
        lane=np.full((n, c), -1, np.int64),
        seg=np.full((n, c), -1, np.int64),
        s=z,
        d=z.copy(),
        lane_heading=z.copy(),
        heading_diff=z.copy(),
        curvature=z.copy(),
        distance=z.copy(),
        score=np.full((n, c), np.inf),
        valid=np.zeros((n, c), bool),
    )
