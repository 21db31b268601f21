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

import math
import weakref
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from glk_env.geometry.lane_map import LaneMap
from glk_env.geometry.projection import _as_points, _segment_frame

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
# Candidate search. Below `_ALL_SEGMENT_PAIRS` agent x segment pairs every segment is
# screened (no KD query: at ~10 agents its fixed cost exceeds the whole screen); above, a KD
# tree proposes `_KD_CANDIDATES` pieces per agent, or one query of `_Gate.wide_k` pieces
# while n x wide_k <= `_WIDE_QUERY_PAIRS` (one call instead of a narrow query plus a
# re-query of the dense rows).
_ALL_SEGMENT_PAIRS = 4096
_KD_CANDIDATES = 16
_WIDE_QUERY_PAIRS = 4096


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
    s_count = lane_map.num_segments
    if n == 0 or s_count == 0:
        return _empty(n, c)
    gate = _gate(lane_map, max_lateral)

    ranked = None
    if n * s_count <= _ALL_SEGMENT_PAIRS:
        # every segment as a candidate: the same result as the KD candidates unless a lane
        # has two segments at exactly the same distance (then None, and the KD path decides)
        ranked = _rank(gate, p, psi, None, max_heading, c, lateral_scale, heading_scale,
                       order_free=True)
    if ranked is None:
        ranked = _rank_kd(gate, p, psi, max_heading, c, lateral_scale, heading_scale)
    floats, ints, valid = ranked
    return Association(
        lane=ints[0],
        seg=ints[1],
        s=floats[_OUT_S],
        d=floats[_OUT_D],
        lane_heading=floats[_OUT_HEADING],
        heading_diff=floats[_OUT_DH],
        curvature=floats[_OUT_CURVATURE],
        distance=floats[_OUT_DIST],
        score=floats[_OUT_SCORE],
        valid=valid,
    )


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


_LINK_TOL_M = 1e-6  # m, projections this far beyond a linked lane end still count as on it
# Rows of `_Gate.piece_tab` / `seg_tab`: what the distance screen of every pair reads.
_TAB_SX, _TAB_SY, _TAB_UX, _TAB_UY, _TAB_LEN, _TAB_THR = range(6)
# Rows of `_Gate.seg_out`: what the chosen (agent, lane) pairs read.
(_SEG_HEADING, _SEG_CURVATURE, _SEG_UX, _SEG_UY, _SEG_LO, _SEG_HI, _SEG_S0, _SEG_S_MIN,
 _SEG_S_MAX, _SEG_LIM) = range(10)
_SEG_ROWS = 10
# Rows of `_rank`'s surviving pairs: offset from the agent to the segment start, along-track
# coordinate, offset from the clamped foot point (m), clamped distance (m).
_PAIR_RX, _PAIR_RY, _PAIR_ALONG, _PAIR_DX, _PAIR_DY, _PAIR_DIST = range(6)
_PAIR_ROWS = 6
# Rows of `_rank`'s block of chosen pairs: `seg_out` rows, pair rows, then s, d, dtheta, score.
_BLK_SEG = 0
_BLK_PAIR = _BLK_SEG + _SEG_ROWS
_BLK_S, _BLK_D, _BLK_DH, _BLK_SCORE = range(_BLK_PAIR + _PAIR_ROWS, _BLK_PAIR + _PAIR_ROWS + 4)
_BLK_ROWS = _BLK_SCORE + 1
# Rows of the float output block of `_rank` (`[7, N, C]`) and where each comes from.
_OUT_S, _OUT_D, _OUT_HEADING, _OUT_DH, _OUT_CURVATURE, _OUT_DIST, _OUT_SCORE = range(7)
_OUT_ROWS = np.array([_BLK_S, _BLK_D, _BLK_SEG + _SEG_HEADING, _BLK_DH,
                      _BLK_SEG + _SEG_CURVATURE, _BLK_PAIR + _PAIR_DIST, _BLK_SCORE])
_GATES_PER_MAP = 8  # distinct max_lateral values cached per map before the cache restarts
# `_rank`'s result: floats `[7, N, C]` (rows `_OUT_*`), ints `[2, N, C]` (lane, segment), valid
_Ranked = tuple[np.ndarray, np.ndarray, np.ndarray]


@dataclass(eq=False)
class _Gate:
    """Per-map (and per `max_lateral`) constants of `associate`, built once by `_gate`.

    S segments, P tree pieces, L lanes. Column S of `seg_tab` (P of `piece_tab`) is a
    sentinel: zero geometry and a screen threshold of -1 m^2, which no squared distance
    passes, so the tree's "missing neighbour" index P needs no mask.

    Attributes:
        tree: KD tree over the P piece midpoints (`_piece_tree`).
        pieces: P.
        bound: m, KD search radius (largest lateral limit + half the longest piece).
        piece_seg: `[P + 1]` int, segment of each piece (S for the sentinel).
        seg_tab: `[6, S + 1]` per segment: start x, y (m), unit tangent x, y, length (m),
            screen threshold `lim^2 (1 + 1e-9)` (m^2), lim the segment lane's lateral limit.
        piece_tab: `[6, P + 1]`, `seg_tab` of each piece's segment (one gather per query).
        seg_out: `[10, S]` per segment: heading (rad), curvature (1/m), unit tangent x, y,
            clip bounds of the foot point lo, hi (m; -inf / +inf on a lane's first / last
            segment, which extrapolate), s0 (m), the link gate s_min, s_max (m; +-inf where
            the lane has no predecessor / successor), lim (m).
        seg_lane: `[S]` int, lane of each segment.
        num_lanes: L.
        num_segments: S.
    """

    tree: cKDTree
    pieces: int
    bound: float
    piece_seg: np.ndarray
    seg_tab: np.ndarray
    piece_tab: np.ndarray
    seg_out: np.ndarray
    seg_lane: np.ndarray
    num_lanes: int
    num_segments: int
    # k of the first KD query at small n, raised to the densest row seen (`_candidates`):
    # it decides speed only, never results
    wide_k: int = _KD_CANDIDATES


_GATES: weakref.WeakKeyDictionary[LaneMap, dict[float | None, _Gate]] = (
    weakref.WeakKeyDictionary()
)


def _gate(lane_map: LaneMap, max_lateral: float | None) -> _Gate:
    """The `_Gate` of a map with at least one segment, cached weakly per map."""
    per_map = _GATES.get(lane_map)
    if per_map is None:
        per_map = {}
        _GATES[lane_map] = per_map
    hit = per_map.get(max_lateral)
    if hit is None:
        if len(per_map) >= _GATES_PER_MAP:  # bounded: callers sweeping max_lateral
            per_map.clear()
        hit = _build_gate(lane_map, max_lateral)
        per_map[max_lateral] = hit
    return hit


def _build_gate(lane_map: LaneMap, max_lateral: float | None) -> _Gate:
    tree, piece_seg, half = _piece_tree(lane_map)
    u, length = _segment_frame(lane_map)
    s_count = lane_map.num_segments
    if max_lateral is None:
        lat_limit = DEFAULT_MAX_LATERAL_FRACTION * lane_map.widths  # [L]
    else:
        lat_limit = np.full(lane_map.num_lanes, max_lateral)
    lane = lane_map.seg_lane
    lim = lat_limit[lane]  # [S]
    seg_tab = np.zeros((6, s_count + 1))
    seg_tab[_TAB_SX, :s_count] = lane_map.seg_start[:, 0]
    seg_tab[_TAB_SY, :s_count] = lane_map.seg_start[:, 1]
    seg_tab[_TAB_UX, :s_count] = u[:, 0]
    seg_tab[_TAB_UY, :s_count] = u[:, 1]
    seg_tab[_TAB_LEN, :s_count] = length
    # a superset of hypot(dx, dy) <= lim, compared with dx^2 + dy^2
    seg_tab[_TAB_THR, :s_count] = lim * lim * (1.0 + 1e-9)
    seg_tab[_TAB_THR, s_count] = -1.0
    piece_seg = np.append(piece_seg, s_count)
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
        u[:, 0],
        u[:, 1],
        np.where(lane_map.seg_first, -np.inf, 0.0),
        np.where(lane_map.seg_last, np.inf, length),
        lane_map.seg_s0,
        np.where(has_pred[lane], -_LINK_TOL_M, -np.inf),
        np.where(has_succ[lane], lane_map.lengths[lane] + _LINK_TOL_M, np.inf),
        lim,
    ])
    return _Gate(
        tree=tree,
        pieces=int(piece_seg.shape[0] - 1),
        bound=float(lat_limit.max()) + half + 1e-9,
        piece_seg=piece_seg,
        seg_tab=seg_tab,
        piece_tab=seg_tab.take(piece_seg, axis=1),
        seg_out=seg_out,
        seg_lane=lane,
        num_lanes=lane_map.num_lanes,
        num_segments=s_count,
    )


def _candidates(gate: _Gate, p: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """Candidate pieces of the agents at `p [n, 2]` (m): `(idx [n, w], scan_rows)`.

    Every segment whose clamped distance is within the largest lateral limit has a piece
    midpoint within `gate.bound` (limit + P_max/2). Row i of `idx` lists every piece midpoint
    strictly within the bound, in the KD tree's order, then P (the sentinel piece) up to
    width w; `scan_rows` (None, or `[f]` int) are rows so dense that all segments are
    scanned instead (their `idx` row is all P).

    These are the lists of a `_KD_CANDIDATES` query, with the rows that filled it re-queried
    for all their neighbours. A query's list of a row with fewer neighbours in the bound
    than its k does not depend on k (scipy's neighbour heap never fills, so it sees the same
    pushes in the same order), so a first query with k = `_Gate.wide_k` gives the same lists
    and spares the re-query. The dense rows are still counted (a ball query), as the
    decision to scan depends on their count.
    """
    n = p.shape[0]
    tree, p_count, bound = gate.tree, gate.pieces, gate.bound
    k16 = min(_KD_CANDIDATES, p_count)
    k = min(gate.wide_k, p_count) if n * gate.wide_k <= _WIDE_QUERY_PAIRS else k16
    r, idx = tree.query(p, k=k, distance_upper_bound=bound)
    r = r.reshape(n, k)
    idx = idx.reshape(n, k)
    if k16 == p_count:  # every piece listed
        return idx, None
    full = np.isfinite(r[:, k16 - 1]).nonzero()[0]
    if not full.size:
        return idx[:, :k16], None
    # Densely sampled lanes: k16 or more midpoints in the bound. Count them (as the
    # ball query does) and list all of them; scan every segment when that is most of the map.
    count = np.asarray(tree.query_ball_point(p[full], bound, return_length=True))
    k2 = int(count.max())
    # the next small-n query asks for this map's densest row so far, with 25 % to spare
    gate.wide_k = max(gate.wide_k, min(p_count, k2 + k2 // 4))
    if k2 >= gate.num_segments // 2:
        idx = idx[:, :k16]
        idx[full] = p_count
        return idx, full
    if k2 <= k:  # the first query listed them all
        return idx[:, :k2], None
    _, idx2 = tree.query(p[full], k=k2, distance_upper_bound=bound)
    wide = np.empty((n, k2), dtype=idx.dtype)
    wide.fill(p_count)
    wide[:, :k] = idx
    wide[full] = idx2.reshape(full.size, k2)
    return wide, None


def _rank_kd(
    gate: _Gate,
    p: np.ndarray,
    psi: np.ndarray,
    max_heading: float,
    c: int,
    lateral_scale: float,
    heading_scale: float,
) -> _Ranked:
    """`_rank` of the KD candidates (`_candidates`), full scans merged in."""
    idx, scan_rows = _candidates(gate, p)
    # one ranking for all rows (the rare full scans apart): its cost is mostly per call
    ranked = _rank(gate, p, psi, idx, max_heading, c, lateral_scale, heading_scale)
    assert ranked is not None  # only `order_free` rankings decline
    if scan_rows is not None:
        scanned = _rank(gate, p[scan_rows], psi[scan_rows], None, max_heading, c,
                        lateral_scale, heading_scale)
        assert scanned is not None
        for whole, part in zip(ranked, scanned, strict=True):
            whole[..., scan_rows, :] = part
    return ranked


def _rank(
    gate: _Gate,
    p: np.ndarray,
    psi: np.ndarray,
    cand: np.ndarray | None,
    max_heading: float,
    c: int,
    lateral_scale: float,
    heading_scale: float,
    order_free: bool = False,
) -> _Ranked | None:
    """Gate and rank the candidates of n agents at `p [n, 2]` (m) with headings `psi [n]`
    (rad): `cand [n, w]` pieces (columns of `gate.piece_tab`, P = none), or None for every
    segment in index order.

    Returns `(floats [7, n, c], ints [2, n, c], valid [n, c])`: floats rows `_OUT_*`
    (invalid slots 0, score +inf), ints rows lane, segment (-1 where invalid).

    The candidates' order matters in one case only: two segments of a lane at exactly the
    same (smallest) clamped distance from an agent, where the first listed wins. With
    `order_free`, such a tie returns None instead (the caller then lists the candidates in
    `associate`'s own order): without one, every superset of the segments within the
    lateral limits gives the same result.

    At small n the cost is per numpy call, not per element: hence the packed tables, one
    gather per stage into `out=` blocks and in-place arithmetic.
    """
    n = p.shape[0]
    if cand is None:
        w = gate.num_segments
        g = gate.seg_tab[:, None, :w]  # [6, 1, S], broadcast over the agents
    else:
        w = cand.shape[1]
        g = gate.piece_tab.take(cand, axis=1)  # [6, n, w]
    # Clamped distance (as `clamped_segment_distance`) of every (agent, candidate) pair from
    # packed segment columns; squared distances screen the pairs, the survivors get the
    # exact hypot test.
    work = np.empty((5, n, w))  # rx, ry, along, dx, dy
    rel, along, off = work[0:2], work[2], work[3:5]
    np.subtract(p.T[:, :, None], g[_TAB_SX : _TAB_SY + 1], out=rel)
    np.multiply(rel[0], g[_TAB_UX], out=along)
    along += rel[1] * g[_TAB_UY]
    t = np.minimum(np.maximum(along, 0.0), g[_TAB_LEN])  # = clip(along, 0, length)
    np.multiply(t, g[_TAB_UX : _TAB_UY + 1], out=off)
    np.subtract(rel, off, out=off)
    d2 = off[0] * off[0]
    d2 += off[1] * off[1]
    flat = (d2 <= g[_TAB_THR]).ravel().nonzero()[0]

    # The (few) surviving pairs as flat 1-D arrays: rows of `pair`, lane and segment.
    m = flat.shape[0]
    pair = np.empty((_PAIR_ROWS, m))
    np.take(work.reshape(5, n * w), flat, axis=1, out=pair[_PAIR_RX : _PAIR_DY + 1])
    np.hypot(pair[_PAIR_DX], pair[_PAIR_DY], out=pair[_PAIR_DIST])
    row = flat // w
    lane_seg = np.empty((2, m), dtype=np.int64)
    if cand is None:
        np.remainder(flat, w, out=lane_seg[1])
    else:
        np.take(gate.piece_seg, cand.ravel().take(flat), out=lane_seg[1])
    np.take(gate.seg_lane, lane_seg[1], out=lane_seg[0])
    # Each lane's nearest segment: sort by (row, lane, dist) and keep the first of each run.
    # The lateral limit is the lane's, so a lane whose nearest segment fails the exact test
    # `dist <= lim` has no segment that passes it: the test can wait for the chosen ones.
    key = row * gate.num_lanes + lane_seg[0]
    order = np.lexsort((pair[_PAIR_DIST], key))  # = by (row, lane, dist)
    sorted_key = key.take(order)
    first = np.empty(m, dtype=bool)
    first[:1] = True
    np.not_equal(sorted_key[1:], sorted_key[:-1], out=first[1:])
    if order_free:
        # a run's first two at the same distance: two segments (each is listed once per
        # agent here) tie for the lane, and the candidates' order would decide
        sorted_dist = pair[_PAIR_DIST].take(order)
        tie = first[:-1] & ~first[1:]
        tie &= sorted_dist[1:] == sorted_dist[:-1]
        if tie.any():
            return None
    pick = order[first]
    m2 = pick.shape[0]
    row = row.take(pick)
    lane_seg = lane_seg.take(pick, axis=1)

    # One block per chosen (agent, lane) pair: its segment's `seg_out` column, its `pair`
    # column, then what is computed from them (the layout `_BLK_*`).
    blk = np.empty((_BLK_ROWS, m2))
    np.take(gate.seg_out, lane_seg[1], axis=1, out=blk[_BLK_SEG : _BLK_SEG + _SEG_ROWS])
    np.take(pair, pick, axis=1, out=blk[_BLK_PAIR : _BLK_PAIR + _PAIR_ROWS])
    seg_col, pair_col = blk[_BLK_SEG:], blk[_BLK_PAIR:]
    rx, ry, dist = pair_col[_PAIR_RX], pair_col[_PAIR_RY], pair_col[_PAIR_DIST]
    # Project onto the chosen segments as `_project_chosen` (lane ends extrapolate).
    s = blk[_BLK_S]
    np.maximum(pair_col[_PAIR_ALONG], seg_col[_SEG_LO], out=s)
    np.minimum(s, seg_col[_SEG_HI], out=s)
    s += seg_col[_SEG_S0]
    # d = cross(u, p - a): left of the driving direction is positive.
    d = blk[_BLK_D]
    np.multiply(seg_col[_SEG_UX], ry, out=d)
    d -= seg_col[_SEG_UY] * rx
    dh = blk[_BLK_DH]  # wrap(psi - theta_l)
    np.subtract(psi.take(row), seg_col[_SEG_HEADING], out=dh)
    dh += np.pi
    np.remainder(dh, 2.0 * np.pi, out=dh)
    dh -= np.pi
    ok = np.abs(dh) <= max_heading
    ok &= dist <= seg_col[_SEG_LIM]
    ok &= s >= seg_col[_SEG_S_MIN]
    ok &= s <= seg_col[_SEG_S_MAX]
    # score = (d / lateral_scale)^2 + (dtheta / heading_scale)^2
    score = blk[_BLK_SCORE]
    np.add((d / lateral_scale) ** 2, (dh / heading_scale) ** 2, out=score)

    # Rank each row's kept pairs by score (ties: by lane); the rejected ones sort last.
    order = np.lexsort((score, ~ok, row))
    row = row.take(order)
    rank = np.arange(m2) - np.searchsorted(row, row)
    top = rank < c
    top &= ok.take(order)
    sel = order[top]
    row, rank = row[top], rank[top]
    floats = np.zeros((7, n, c))
    floats[_OUT_SCORE].fill(np.inf)
    floats[:, row, rank] = blk[_OUT_ROWS[:, None], sel]
    ints = np.empty((2, n, c), dtype=np.int64)
    ints.fill(-1)
    ints[:, row, rank] = lane_seg.take(sel, axis=1)
    valid = np.zeros((n, c), dtype=bool)
    valid[row, rank] = True
    return floats, ints, valid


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
