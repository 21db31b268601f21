"""Associate agents with candidate lanes by lateral distance and heading difference.

Candidate lane l of an agent at position p with heading psi (its nearest segment on l, the
conventions of `glk_env.geometry.projection`) is kept when

    distance(p, lane l) <= max_lateral      (clamped distance, m; so a point far beyond a
                                             lane end is not associated with its extension)
    |wrap(psi - theta_l)| <= max_heading    (rad)

and ranked by the score (a Gaussian negative log-likelihood, smaller is better)

    score = (d / lateral_scale)^2 + (wrap(psi - theta_l) / heading_scale)^2

which the multi-modal predictors turn into probabilities `p ~ exp(-score / 2)`.
Defaults: `max_lateral = 0.75 * lane width` (2.625 m for 3.5 m lanes), `max_heading = pi/4`,
`lateral_scale = 1.0 m`, `heading_scale = 0.25 rad`. The GLK fallback threshold (pi/6) is a
predictor parameter, applied on top of this.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from glk_env.geometry.lane_map import LaneMap
from glk_env.geometry.projection import (
    _as_points,
    _project_chosen,
    _segment_frame,
    clamped_segment_distance,
    segment_tree,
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
DEFAULT_MAX_LATERAL_FRACTION = 0.75  # of the lane width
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

    # Candidate segments: all segments whose clamped distance <= radius. A segment within
    # radius has its midpoint within radius + L_max/2; the KD query is exact unless all k
    # neighbours lie inside that bound, in which case the row is scanned in full.
    tree, half = segment_tree(lane_map)
    k = min(_KD_CANDIDATES, s_count)
    r, idx = tree.query(p, k=k, distance_upper_bound=radius + half + 1e-9)
    r = r.reshape(n, k)
    idx = idx.reshape(n, k).astype(np.int64)
    ok = np.isfinite(r)
    full = ok[:, -1] if k < s_count else np.zeros(n, bool)
    kd_rows = np.flatnonzero(~full)
    full_rows = np.flatnonzero(full)
    parts = [(kd_rows, np.where(ok, idx, 0)[kd_rows], ok[kd_rows])]
    if full_rows.size:
        allseg = np.broadcast_to(np.arange(s_count), (full_rows.size, s_count))
        parts.append((full_rows, allseg, np.ones(allseg.shape, bool)))

    out = _empty(n, c)
    fields = {f: getattr(out, f).copy() for f in out.__dataclass_fields__}
    u, length = _segment_frame(lane_map)
    for rows, cand, cok in parts:
        if rows.size == 0:
            continue
        res = _rank(
            lane_map,
            p[rows],
            psi[rows],
            cand,
            cok,
            u,
            length,
            lat_limit,
            max_heading,
            c,
            lateral_scale,
            heading_scale,
        )
        for f, v in res.items():
            fields[f][rows] = v
    return Association(**fields)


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
    dist = clamped_segment_distance(p[:, None, :], lane_map.seg_start[cand], u[cand], length[cand])
    lane = lane_map.seg_lane[cand]
    keep = cok & (dist <= lat_limit[lane])
    # Work on the (few) surviving (agent, segment) pairs as flat 1-D arrays.
    row, col = np.nonzero(keep)
    seg = cand[row, col]
    lane = lane[row, col]
    dist = dist[row, col]
    # Each lane's nearest segment: sort by (row, lane, dist) and keep the first of each run.
    order = np.lexsort((dist, lane, row))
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
        out = np.full((n, c), fill, dtype=dtype)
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
