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
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from glk_env.geometry.lane_map import LaneMap
from glk_env.geometry.projection import (
    _as_points,
    _project_chosen,
    _segment_frame,
)

__all__ = [
    "DEFAULT_HEADING_SCALE",
    "DEFAULT_LATERAL_SCALE",
    "DEFAULT_MAX_HEADING",
    "DEFAULT_MAX_LATERAL_FRACTION",
    "Association",
    "associate",
]

DEFAULT_MAX_HEADING = np.pi / 4  # rad
# of the lane width: an agent belongs to a lane when its centre lies inside it. A wider gate
# (0.75) snapped cars parked at the kerb of the real AV2 scenario onto the lane centre and
# cost LS-CV 0.8 m of ADE there (experiments/results/paper_tables.md, docs/models.md).
DEFAULT_MAX_LATERAL_FRACTION = 0.5
DEFAULT_LATERAL_SCALE = 1.0  # m
DEFAULT_HEADING_SCALE = 0.25  # rad
_KD_CANDIDATES = 16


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


def _check_positive(name: str, value: float) -> float:
    v = float(value)
    if not (np.isfinite(v) and v > 0):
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
) -> Association:
    """Candidate lanes of N agents, ranked by score.

    Args:
        position: `[N, 2]` m.
        heading: `[N]` rad.
        max_lateral: m; None = `DEFAULT_MAX_LATERAL_FRACTION` x each lane's width.
        max_heading: rad, largest |heading difference| kept.
        max_candidates: C, the number of columns returned.
        lateral_scale, heading_scale: score scales (m, rad).

    Raises:
        ValueError: naming the parameter on bad thresholds or shapes.
    """
    p = _as_points(position, "position")
    n = p.shape[0]
    psi = np.asarray(heading, dtype=np.float64)
    if psi.shape != (n,):
        raise ValueError(f"heading must have shape [{n}], got {psi.shape}")
    if max_candidates < 1:
        raise ValueError(f"associate: max_candidates must be >= 1, got {max_candidates}")
    max_heading = _check_positive("max_heading", max_heading)
    lateral_scale = _check_positive("lateral_scale", lateral_scale)
    heading_scale = _check_positive("heading_scale", heading_scale)
    if max_lateral is not None:
        max_lateral = _check_positive("max_lateral", max_lateral)
    c = int(max_candidates)
    s_count = lane_map.num_segments
    if n == 0 or s_count == 0:
        return _empty(n, c)

    if max_lateral is None:
        lat_limit = DEFAULT_MAX_LATERAL_FRACTION * lane_map.widths  # [L]
    else:
        lat_limit = np.full(lane_map.num_lanes, max_lateral)
    radius = float(lat_limit.max())

    # Candidate segments: all segments whose clamped distance <= radius. The KD tree holds
    # the midpoints of pieces of the segments (`_piece_tree`): a segment within radius has a
    # piece midpoint within radius + P_max/2; the KD query is exact unless all k
    # neighbours lie inside that bound, in which case the row asks for all of them.
    tree, piece_seg, half = _piece_tree(lane_map)
    p_count = piece_seg.shape[0]
    bound = radius + half + 1e-9
    k = min(_KD_CANDIDATES, p_count)
    r, idx = tree.query(p, k=k, distance_upper_bound=bound)
    r = r.reshape(n, k)
    idx = idx.reshape(n, k).astype(np.int64)
    ok = np.isfinite(r)
    full = ok[:, -1] if k < p_count else np.zeros(n, bool)
    cand = piece_seg.take(np.where(ok, idx, 0))
    full_rows = np.flatnonzero(full)
    scan_rows = full_rows[:0]
    if full_rows.size:
        # Densely sampled lanes: more than k midpoints in the bound. Count them and ask
        # for all of them (exact); scan every segment only when that is most of the map.
        count = np.asarray(tree.query_ball_point(p[full_rows], bound, return_length=True))
        k2 = int(count.max())
        if k2 < s_count // 2:
            r2, idx2 = tree.query(p[full_rows], k=k2, distance_upper_bound=bound)
            r2 = r2.reshape(full_rows.size, k2)
            ok2 = np.isfinite(r2)
            width = max(k, k2)
            cand = np.pad(cand, ((0, 0), (0, width - k)))
            ok = np.pad(ok, ((0, 0), (0, width - k)))
            cand[full_rows] = 0
            ok[full_rows] = False
            idx2 = np.where(ok2, idx2.reshape(full_rows.size, k2), 0)
            cand[full_rows, :k2] = piece_seg.take(idx2)
            ok[full_rows, :k2] = ok2
        else:
            scan_rows = full_rows
            ok[scan_rows] = False
    u, length = _segment_frame(lane_map)
    # one ranking for all rows (the rare full scans apart): its cost is mostly per call
    fields = _rank(
        lane_map, p, psi, cand, ok, u, length, lat_limit, max_heading, c,
        lateral_scale, heading_scale,
    )
    if scan_rows.size:
        allseg = np.broadcast_to(np.arange(s_count), (scan_rows.size, s_count))
        res = _rank(
            lane_map, p[scan_rows], psi[scan_rows], allseg, np.ones(allseg.shape, bool), u,
            length, lat_limit, max_heading, c, lateral_scale, heading_scale,
        )
        for f, v in res.items():
            fields[f][scan_rows] = v
    return Association(**fields)


_PIECE_M = 8.0  # m, longest piece of a segment in the association tree
_PIECES: weakref.WeakKeyDictionary[LaneMap, tuple[cKDTree, np.ndarray, float]] = (
    weakref.WeakKeyDictionary()
)


def _piece_tree(lane_map: LaneMap) -> tuple[cKDTree, np.ndarray, float]:
    """KD tree over the midpoints of segment pieces, cached per map.

    Segments longer than `_PIECE_M` are cut into equal pieces no longer than that, so one
    very long segment (a straight lane given by its two ends) does not widen every
    query's bound. Returns `(tree, piece_seg [P], half)`,
    `piece_seg` the segment of each piece, `half` half the longest piece (m).
    """
    hit = _PIECES.get(lane_map)
    if hit is None:
        length = lane_map.seg_length
        cap = _PIECE_M
        pieces = np.maximum(np.ceil(length / cap), 1).astype(np.int64)
        seg = np.repeat(np.arange(length.shape[0]), pieces)
        first = np.cumsum(pieces) - pieces
        frac = (np.arange(seg.shape[0]) - first[seg] + 0.5) / pieces[seg]
        a, b = lane_map.seg_start[seg], lane_map.seg_end[seg]
        mid = a + frac[:, None] * (b - a)
        hit = (cKDTree(mid), seg, 0.5 * float((length / pieces).max()))
        _PIECES[lane_map] = hit
    return hit


_PACKS: weakref.WeakKeyDictionary[LaneMap, np.ndarray] = weakref.WeakKeyDictionary()
_LINKS: weakref.WeakKeyDictionary[LaneMap, tuple[np.ndarray, np.ndarray]] = (
    weakref.WeakKeyDictionary()
)
_LINK_TOL_M = 1e-6  # m, projections this far beyond a linked lane end still count as on it


def _lane_links(lane_map: LaneMap) -> tuple[np.ndarray, np.ndarray]:
    """`([L] has a predecessor, [L] has a successor)`, cached per map."""
    hit = _LINKS.get(lane_map)
    if hit is None:
        has_succ = np.array([len(nx) > 0 for nx in lane_map.successors], dtype=bool)
        has_pred = np.zeros(lane_map.num_lanes, dtype=bool)
        targets = [j for nx in lane_map.successors for j in nx]
        has_pred[np.asarray(targets, dtype=np.int64)] = True
        hit = (has_pred, has_succ)
        _LINKS[lane_map] = hit
    return hit


def _segment_pack(lane_map: LaneMap, u: np.ndarray, length: np.ndarray) -> np.ndarray:
    """`[S, 5]` start x, y, unit tangent x, y, length of every segment (cached per map)."""
    hit = _PACKS.get(lane_map)
    if hit is None:
        hit = np.stack([lane_map.seg_start[:, 0], lane_map.seg_start[:, 1], u[:, 0], u[:, 1],
                        length], axis=1)
        _PACKS[lane_map] = hit
    return hit


def _rank(
    lane_map: LaneMap,
    p: np.ndarray,
    psi: np.ndarray,
    cand: np.ndarray,
    cok: np.ndarray,
    u: np.ndarray,
    length: np.ndarray,
    lat_limit: np.ndarray,
    max_heading: float,
    c: int,
    lateral_scale: float,
    heading_scale: float,
) -> dict[str, np.ndarray]:
    n = cand.shape[0]
    # clamped distance (as `clamped_segment_distance`) from one gather of packed segment
    # rows; squared distances screen the pairs, the survivors get the exact hypot test
    sx, sy, ux, uy, ln = _segment_pack(lane_map, u, length).take(cand, 0).transpose(2, 0, 1)
    rx = p[:, 0:1] - sx
    ry = p[:, 1:2] - sy
    t = np.clip(rx * ux + ry * uy, 0.0, ln)
    dx = rx - t * ux
    dy = ry - t * uy
    lane = lane_map.seg_lane.take(cand)
    lim = lat_limit.take(lane)
    near = dx * dx
    near += dy * dy
    near = near <= lim * lim * (1.0 + 1e-9)  # a superset of hypot(dx, dy) <= lim
    near &= cok
    # Work on the (few) surviving (agent, segment) pairs as flat 1-D arrays.
    row, col = np.nonzero(near)
    dist = np.hypot(dx[row, col], dy[row, col])
    exact = dist <= lim[row, col]
    row, col, dist = row[exact], col[exact], dist[exact]
    seg = cand[row, col]
    lane = lane[row, col]
    # Each lane's nearest segment: sort by (row, lane, dist) and keep the first of each run.
    order = np.lexsort((dist, row * lane_map.num_lanes + lane))  # = by (row, lane, dist)
    row, seg, lane, dist = row[order], seg[order], lane[order], dist[order]
    first = np.ones(row.shape[0], bool)
    first[1:] = (row[1:] != row[:-1]) | (lane[1:] != lane[:-1])
    row, seg, lane, dist = row[first], seg[first], lane[first], dist[first]
    s, d, _, _ = _project_chosen(
        p[row],
        lane_map.seg_start[seg],
        u[seg],
        length[seg],
        lane_map.seg_s0[seg],
        lane_map.seg_first[seg],
        lane_map.seg_last[seg],
    )
    th = lane_map.seg_heading[seg]
    dh = (psi[row] - th + np.pi) % (2.0 * np.pi) - np.pi
    ok = np.abs(dh) <= max_heading
    # A lane extrapolates only at a true map boundary: a point before the start of a lane that
    # has a predecessor (or past the end of one with a successor) belongs to that neighbour.
    # Without this, a car 0.5 m before a junction was matched to whichever turn lane its
    # heading jitter pointed at, extrapolated backwards.
    has_pred, has_succ = _lane_links(lane_map)
    ok &= ~((s < -_LINK_TOL_M) & has_pred[lane])
    ok &= ~((s > lane_map.lengths[lane] + _LINK_TOL_M) & has_succ[lane])
    row, seg, lane, dist, s, d, th, dh = (a[ok] for a in (row, seg, lane, dist, s, d, th, dh))
    # score = (d / lateral_scale)^2 + (dtheta / heading_scale)^2
    score = (d / lateral_scale) ** 2 + (dh / heading_scale) ** 2
    order = np.lexsort((score, row))
    row = row[order]
    starts = np.searchsorted(row, np.arange(n))
    rank = np.arange(row.shape[0]) - starts[row]
    top = rank < c
    row, rank = row[top], rank[top]
    sel = order[top]

    def col_(values: np.ndarray, fill: float | int, dtype: type = np.float64) -> np.ndarray:
        out: np.ndarray = np.full((n, c), fill, dtype=dtype)
        out[row, rank] = values[sel]
        return out

    valid = np.zeros((n, c), bool)
    valid[row, rank] = True
    return {
        "lane": col_(lane, -1, np.int64),
        "seg": col_(seg, -1, np.int64),
        "s": col_(s, 0.0),
        "d": col_(d, 0.0),
        "lane_heading": col_(th, 0.0),
        "heading_diff": col_(dh, 0.0),
        "curvature": col_(lane_map.seg_curvature[seg], 0.0),
        "distance": col_(dist, 0.0),
        "score": col_(score, np.inf),
        "valid": valid,
    }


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
