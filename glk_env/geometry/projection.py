"""Batched projection of points onto lane centre lines (Cartesian -> Frenet) and back.

Conventions (used by every query in `glk_env.geometry`):

- `s` is the arc length (m) along the lane from its first vertex; `d` is the signed lateral
  offset (m), positive to the LEFT of the driving direction:
  `d = cross(u, p - a) = u_x (p_y - a_y) - u_y (p_x - a_x)` for the chosen segment `a -> b`
  with unit tangent `u`, i.e. the offset from that segment's line.
- The segment is chosen by the *clamped* Euclidean distance from the point to the segment.
  On the chosen segment the foot point is clamped to the segment, except on a lane's first
  segment (the line is extended backwards: `s < 0` before the lane start) and last segment
  (extended forwards: `s > length` past the lane end). So lane ends extrapolate linearly.
- Lanes without a segment (one vertex) are never chosen; a point that has no segment to
  project onto gets `valid = False` and finite zeros elsewhere.
- The inverse, `lane_frenet_to_cartesian`, places `xy = a + (s - s0) u + d n` on the segment
  holding `s` (the earlier one at an interior vertex, as the projection breaks distance ties
  towards the lower segment index; the first segment for `s <= 0`, the last for `s > length`,
  both extrapolated), `n = (-u_y, u_x)` the left normal.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

from glk_env.geometry import kernels
from glk_env.geometry.lane_map import LaneMap
from glk_env.geometry.routes import SegmentPack

if TYPE_CHECKING:
    from glk_env.geometry.map_index import MapIndex

__all__ = [
    "LanePoint",
    "Projection",
    "SegmentPack",
    "cartesian_velocity_to_frenet",
    "frenet_velocity_to_cartesian",
    "lane_frenet_to_cartesian",
    "lane_segment_offsets",
    "project_onto_lanes",
    "project_onto_map",
    "project_onto_segments",
]



@dataclass(frozen=True)
class Projection:
    """Projections of N points, one lane each.

    Attributes:
        lane: `[N]` int lane index (-1 where invalid).
        seg: `[N]` int segment index into the map's `seg_*` arrays (-1 where invalid).
        s: `[N]` m arc length along the lane (may be < 0 or > length at lane ends).
        d: `[N]` m signed lateral offset, left positive.
        heading: `[N]` rad, lane heading theta_l at the foot point (the segment heading).
        curvature: `[N]` 1/m signed curvature of the segment.
        foot: `[N, 2]` m, foot point on the (extrapolated) centre line.
        distance: `[N]` m, clamped distance from the point to the chosen segment.
        valid: `[N]` bool.
    """

    lane: np.ndarray
    seg: np.ndarray
    s: np.ndarray
    d: np.ndarray
    heading: np.ndarray
    curvature: np.ndarray
    foot: np.ndarray
    distance: np.ndarray
    valid: np.ndarray


def _as_points(points: np.ndarray, name: str = "points") -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"{name} must have shape [N, 2], got {p.shape}")
    if not np.all(np.isfinite(p)):
        i = int(np.flatnonzero(~np.isfinite(p).all(axis=1))[0])
        raise ValueError(f"{name}[{i}] = {p[i].tolist()} is not finite")
    return p


def lane_segment_offsets(lane_map: LaneMap) -> np.ndarray:
    """`[L + 1]` int: lane `i` owns segments `seg_offsets[i]:seg_offsets[i + 1]`."""
    counts = np.maximum(np.diff(lane_map.offsets) - 1, 0)
    return np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)


def _segment_frame(lane_map: LaneMap) -> tuple[np.ndarray, np.ndarray]:
    """Unit tangents `[S, 2]` and lengths `[S]`."""
    length = lane_map.seg_length
    u = (lane_map.seg_end - lane_map.seg_start) / np.maximum(length, 1e-300)[:, None]
    return u, length


def lane_segment_pack(lane_map: LaneMap) -> SegmentPack:
    """The map's segments as the kernels' flat arrays (`glk_env.geometry.routes.SegmentPack`):
    flat index = map segment index, lane i owns `lo[i] .. hi[i]` (hi < lo: no segment), so
    its first / last segment extrapolate. A `MapIndex` keeps it (`MapIndex.segments`)."""
    u, length = _segment_frame(lane_map)
    off = lane_segment_offsets(lane_map)

    def flat(a: np.ndarray) -> np.ndarray:
        out = np.ascontiguousarray(a, dtype=np.float64)
        out.flags.writeable = False
        return out

    return SegmentPack(
        ax=flat(lane_map.seg_start[:, 0]), ay=flat(lane_map.seg_start[:, 1]),
        ux=flat(u[:, 0]), uy=flat(u[:, 1]), ln=flat(length), s0=flat(lane_map.seg_s0),
        heading=flat(lane_map.seg_heading), curvature=flat(lane_map.seg_curvature),
        lo=off[:-1].copy(), hi=off[1:] - 1,
    )


def _pack(lane_map: LaneMap, index: MapIndex | None) -> SegmentPack:
    if index is None:
        return lane_segment_pack(lane_map)
    index.check(lane_map)
    return index.segments


def _project_rows(
    lane_map: LaneMap, pack: SegmentPack, p: np.ndarray, lanes: np.ndarray,
    hint: np.ndarray, window: int,
) -> Projection:
    """`kernels.project_points` of the rows with a lane (`lanes >= 0`, lane with segments;
    the others invalid finite zeros), as a `Projection`. Exact ties go to the lower index."""
    n = p.shape[0]
    if pack.lo.shape[0] == 0:  # no lane: every row is -1
        lanes = np.full(n, -1, np.int64)
        pack = dataclasses.replace(pack, lo=np.zeros(1, np.int64), hi=np.full(1, -1))
    l0 = np.maximum(lanes, 0)
    valid = (lanes >= 0) & (pack.hi[l0] >= pack.lo[l0])
    rows = np.flatnonzero(valid)
    q = rows.shape[0]
    s, d, dist = np.zeros(n), np.zeros(n), np.zeros(n)
    seg = np.full(n, -1, np.int64)
    out_s, out_d, out_dist = np.empty(q), np.empty(q), np.empty(q)
    out_f = np.empty(q, np.int64)
    kernels.project_points(
        np.ascontiguousarray(p[rows, 0]), np.ascontiguousarray(p[rows, 1]), pack.ax, pack.ay,
        pack.ux, pack.uy, pack.ln, pack.s0, pack.lo[l0[rows]], pack.hi[l0[rows]],
        np.ascontiguousarray(hint[rows]), window, kernels.LOWER_INDEX_TIES,
        out_s, out_d, out_f, out_dist)
    s[rows], d[rows], seg[rows], dist[rows] = out_s, out_d, out_f, out_dist
    k = np.maximum(seg, 0)
    foot = np.zeros((n, 2))
    # foot = a + (s - s0) u, the kernels' `place`
    ds = s[rows] - pack.s0[k[rows]]
    foot[rows, 0] = pack.ax[k[rows]] + ds * pack.ux[k[rows]]
    foot[rows, 1] = pack.ay[k[rows]] + ds * pack.uy[k[rows]]
    zero = ~valid
    return Projection(
        lane=np.where(valid, lanes, -1),
        seg=seg,
        s=s,
        d=d,
        heading=np.where(zero, 0.0, pack.heading[k]) if q else np.zeros(n),
        curvature=np.where(zero, 0.0, pack.curvature[k]) if q else np.zeros(n),
        foot=foot,
        distance=dist,
        valid=valid,
    )


def project_onto_segments(
    lane_map: LaneMap, points: np.ndarray, seg: np.ndarray, *, index: MapIndex | None = None
) -> Projection:
    """Project points `[N, 2]` (m) onto given segments `[N]` (indices into `seg_*`).

    Rows with `seg < 0` are invalid (finite zeros). `index`: this map's `MapIndex`.
    """
    p = _as_points(points)
    seg = np.asarray(seg, dtype=np.int64).reshape(p.shape[0])
    if lane_map.num_segments == 0 or p.shape[0] == 0:
        seg = np.full(p.shape[0], -1, np.int64)
    elif np.any(seg >= lane_map.num_segments):
        raise ValueError(f"segment index {int(seg.max())} >= num_segments {lane_map.num_segments}")
    lanes = np.full(seg.shape[0], -1, np.int64)
    lanes[seg >= 0] = lane_map.seg_lane[seg[seg >= 0]]
    # the kernel's window 0 with hint seg + 1 searches exactly segment `seg`
    return _project_rows(lane_map, _pack(lane_map, index), p, lanes, seg + 1, 0)


@njit(cache=True, nogil=True)
def _nearest_of(
    px: np.ndarray, py: np.ndarray, cand: np.ndarray, ax: np.ndarray, ay: np.ndarray,
    ux: np.ndarray, uy: np.ndarray, ln: np.ndarray, best: np.ndarray, best_dist: np.ndarray,
) -> None:
    """Per row, the candidate segment `cand [n, k]` of smallest clamped distance (the first
    listed on a tie; `cand < 0` = all segments in index order) into `best`, `best_dist`."""
    for i in range(px.shape[0]):
        b, bd2 = -1, np.inf
        count = cand.shape[1] if cand[i, 0] >= 0 else ax.shape[0]
        for j in range(count):
            g = cand[i, j] if cand[i, 0] >= 0 else j
            d2 = kernels.clamped_sq_distance(px[i], py[i], ax[g], ay[g], ux[g], uy[g], ln[g])[3]
            if d2 < bd2:
                b, bd2 = g, d2
        best[i], best_dist[i] = b, np.sqrt(bd2)


def segment_tree(lane_map: LaneMap) -> tuple[cKDTree, float]:
    """A KD-tree over segment midpoints and half the longest segment (m) (a `MapIndex`
    keeps it: `MapIndex.segment_tree`)."""
    mid = 0.5 * (lane_map.seg_start + lane_map.seg_end)
    return cKDTree(mid), 0.5 * float(lane_map.seg_length.max(initial=0.0))


def nearest_segments(
    lane_map: LaneMap, points: np.ndarray, k: int = 8, *, index: MapIndex | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Exact nearest segment (clamped distance) of each point `[N, 2]`: `(seg [N], dist [N])`.

    A KD-tree over segment midpoints (`index.segment_tree`, built here without an index)
    proposes the k nearest; the answer is provably exact when the best clamped distance D
    satisfies `D <= r_k - L_max / 2` (r_k: k-th midpoint distance), and rows failing that
    check fall back to a scan of all segments. Distances from `kernels.clamped_sq_distance`.
    """
    p = _as_points(points)
    n, s_count = p.shape[0], lane_map.num_segments
    if s_count == 0 or n == 0:
        return np.full(n, -1, np.int64), np.full(n, np.inf)
    if index is None:
        tree, half = segment_tree(lane_map)
    else:
        index.check(lane_map)
        tree, half = index.segment_tree
    pack = _pack(lane_map, index)
    k = min(k, s_count)
    r, idx = tree.query(p, k=k)
    r = r.reshape(n, k)
    idx = np.ascontiguousarray(idx.reshape(n, k).astype(np.int64))
    best, dist = _nearest(p, idx, pack)
    if k < s_count:
        # rows the k midpoints cannot settle scan every segment (-1: all, in index order)
        unsure = np.flatnonzero(dist > r[:, -1] - half)
        if unsure.size:
            best[unsure], dist[unsure] = _nearest(p[unsure], np.full((unsure.size, 1), -1),
                                                  pack)
    return best, dist


def _nearest(p: np.ndarray, cand: np.ndarray, pack: SegmentPack) -> tuple[np.ndarray, np.ndarray]:
    best = np.empty(p.shape[0], np.int64)
    dist = np.empty(p.shape[0])
    _nearest_of(np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1]), cand, pack.ax,
                pack.ay, pack.ux, pack.uy, pack.ln, best, dist)
    return best, dist


def project_onto_map(
    lane_map: LaneMap, points: np.ndarray, *, index: MapIndex | None = None
) -> Projection:
    """Project points `[N, 2]` (m) onto the nearest lane of the whole map.

    The nearest segment (clamped distance) decides the lane; see the module docstring for
    the s/d conventions. Empty maps give `valid = False` everywhere. `index`: this map's
    `MapIndex` (its KD tree is reused; built for this call without).
    """
    p = _as_points(points)
    seg, _ = nearest_segments(lane_map, p, index=index)
    return project_onto_segments(lane_map, p, seg, index=index)


def project_onto_lanes(
    lane_map: LaneMap, points: np.ndarray, lanes: np.ndarray, *, index: MapIndex | None = None
) -> Projection:
    """Project points `[N, 2]` (m) onto given lanes `[N]` (lane indices; -1 = none).

    Rows whose lane is -1 or has no segment are invalid (finite zeros). The full search of
    `kernels.project_point` over the lane's segments; exact ties go to the lower index.
    `index`: this map's `MapIndex` (its packed segments are reused).

    Raises:
        ValueError: naming the entry when a lane index is not an integer or out of range, or
            when `lanes` does not have one entry per point.
    """
    p = _as_points(points)
    lanes = _lane_arg(lane_map, np.asarray(lanes).reshape(-1))
    if lanes.shape[0] != p.shape[0]:
        raise ValueError(f"lanes must have one entry per point ({p.shape[0]}), got "
                         f"{lanes.shape[0]}")
    return _project_rows(lane_map, _pack(lane_map, index), p, lanes,
                         np.zeros(p.shape[0], np.int64), -1)


def cartesian_velocity_to_frenet(
    velocity: np.ndarray, heading: np.ndarray, d: np.ndarray, curvature: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Cartesian velocity `[N, 2]` (m/s) -> Frenet rates `(s_dot [N], d_dot [N])` (m/s).

    `v_t = v . u`, `v_n = v . n` with `u = (cos th, sin th)`, `n = (-sin th, cos th)`;
    `s_dot = v_t / (1 - kappa d)` (the Frenet-Serret speed along the centre line; the factor
    is floored at 1e-3 so points beyond the centre of curvature stay finite), `d_dot = v_n`.
    """
    v = np.asarray(velocity, dtype=np.float64)
    c, s = np.cos(heading), np.sin(heading)
    vt = v[..., 0] * c + v[..., 1] * s
    vn = -v[..., 0] * s + v[..., 1] * c
    scale = np.maximum(1.0 - np.asarray(curvature) * np.asarray(d), 1e-3)
    return vt / scale, vn


def frenet_velocity_to_cartesian(
    s_dot: np.ndarray, d_dot: np.ndarray, heading: np.ndarray, d: np.ndarray, curvature: np.ndarray
) -> np.ndarray:
    """Frenet rates `(s_dot, d_dot)` `[N]` (m/s) -> Cartesian velocity `[N, 2]` (m/s).

    Inverse of `cartesian_velocity_to_frenet`: `v = s_dot (1 - kappa d) u + d_dot n`.
    """
    scale = np.maximum(1.0 - np.asarray(curvature) * np.asarray(d), 1e-3)
    vt = np.asarray(s_dot) * scale
    c, s = np.cos(heading), np.sin(heading)
    return np.stack([vt * c - d_dot * s, vt * s + d_dot * c], axis=-1)


@dataclass(frozen=True)
class LanePoint:
    """Cartesian states of N Frenet points, one lane each (see `lane_frenet_to_cartesian`).

    Attributes:
        xy: `[N, 2]` m position.
        heading: `[N]` rad, lane heading theta_l at s (the heading of the segment holding s).
        curvature: `[N]` 1/m signed curvature at s (that segment's, as in `Projection`).
        velocity: `[N, 2]` m/s Cartesian velocity, or None when no Frenet rates were given.
        seg: `[N]` int segment index into the map's `seg_*` arrays (-1 where invalid).
        valid: `[N]` bool, False where the lane is -1 or has no segment (one vertex).
    """

    xy: np.ndarray
    heading: np.ndarray
    curvature: np.ndarray
    velocity: np.ndarray | None
    seg: np.ndarray
    valid: np.ndarray


def _frenet_arg(values: np.ndarray, name: str, n: int) -> np.ndarray:
    """`values` as a finite float `[n]` array; ValueError naming `name` and the bad entry."""
    a = np.asarray(values, dtype=np.float64)
    if a.shape != (n,):
        raise ValueError(f"{name} must have shape [N] = ({n},) like lanes, got {a.shape}")
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"{name}[{i}] = {float(a[i])} is not finite")
    return a


def _lane_arg(lane_map: LaneMap, lanes: np.ndarray) -> np.ndarray:
    """`lanes` as an int64 `[N]` array of indices in `[-1, L)`; ValueError naming the entry."""
    raw = np.asarray(lanes)
    if raw.ndim != 1:
        raise ValueError(f"lanes must have shape [N], got {raw.shape}")
    if raw.size and not np.issubdtype(raw.dtype, np.integer):
        f = raw.astype(np.float64)
        bad = np.flatnonzero(~np.isfinite(f) | (f != np.round(f)))
        if bad.size:
            i = int(bad[0])
            raise ValueError(f"lanes[{i}] = {raw[i].item()!r} is not an integer lane index")
    out = raw.astype(np.int64)
    bad = np.flatnonzero((out < -1) | (out >= lane_map.num_lanes))
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"lanes[{i}] = {int(out[i])}: lane index out of range for a map of "
            f"{lane_map.num_lanes} lanes (-1 = none)"
        )
    return out


def _segment_holding(
    lane_map: LaneMap, lanes: np.ndarray, s: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """`(seg [N], valid [N])`: the segment of lane `lanes[i]` holding arc length `s[i]` m
    (-1 where the lane is -1 or has no segment)."""
    n = lanes.shape[0]
    if lane_map.num_lanes:
        off = lane_segment_offsets(lane_map)
        lo, hi = off[np.maximum(lanes, 0)], off[np.maximum(lanes, 0) + 1]
    else:  # every lane is -1
        lo = hi = np.zeros(n, np.int64)
    valid = (lanes >= 0) & (hi > lo)
    # Segment holding s: the last one of the lane starting strictly before s (clipped to the
    # lane's first / last). The segments are sorted by (lane, s0), so one search over all of
    # them counts the segments before (lane, s); complex numbers order lexicographically (real
    # part first) and both parts are exact (lane index, arc length), so unlike a per-lane
    # floating offset added to s nothing rounds across a lane's boundaries.
    keys = lane_map.seg_lane.astype(np.float64) + 1j * lane_map.seg_s0
    before = np.searchsorted(keys, lanes.astype(np.float64) + 1j * s, side="left")
    return np.where(valid, np.clip(before - 1, lo, hi - 1), -1), valid


def lane_frenet_to_cartesian(
    lane_map: LaneMap,
    lanes: np.ndarray,
    s: np.ndarray,
    d: np.ndarray,
    s_dot: np.ndarray | None = None,
    d_dot: np.ndarray | None = None,
) -> LanePoint:
    """Frenet `(lane, s, d)` of N points -> Cartesian position, lane heading and curvature.

    The inverse of `project_onto_lanes`, with the conventions of the module docstring: on the
    segment j holding s (`s0_j < s <= s0_j + length_j`; the lane's first segment for `s <= 0`
    and its last for `s > length`, both extrapolated linearly),
    `xy = a_j + (s - s0_j) u_j + d n_j` with `n = (-u_y, u_x)` the left normal, heading and
    curvature those of segment j. So `project_onto_lanes(lane_map, xy, lanes)` returns
    `(s, d)` wherever segment j is the lane's nearest segment to `xy` (always for points near
    the centre line: it fails only inside a bend within `|d| tan(turn / 2)` of a vertex, where
    two `(s, d)` name the same point), and `lane_frenet_to_cartesian` of a projection gives
    the point back wherever its foot was not clamped to an interior vertex.

    Args:
        lane_map: the map.
        lanes: `[N]` int lane indices (-1 = none).
        s: `[N]` m arc length along the lane from its first vertex.
        d: `[N]` m signed lateral offset, left positive.
        s_dot, d_dot: optional `[N]` m/s Frenet rates (both or neither); the velocity is
            `frenet_velocity_to_cartesian(s_dot, d_dot, heading, d, curvature)`, i.e.
            `s_dot (1 - kappa d) u + d_dot n`, the inverse of `cartesian_velocity_to_frenet`.

    Returns:
        `LanePoint` with `xy [N, 2]` m, `heading [N]` rad, `curvature [N]` 1/m, `velocity`
        `[N, 2]` m/s (None without rates), `seg [N]`, `valid [N]`. Rows whose lane is -1 or has
        no segment (a one-vertex lane) are invalid but finite: `xy` is the lane's single vertex
        (the origin for -1), heading, curvature and velocity 0.

    Raises:
        ValueError: naming the argument and the offending index / value, for lane indices out
            of `[-1, num_lanes)` or not integers, arrays not of shape `[N]`, non-finite
            `s`, `d`, `s_dot` or `d_dot`, or only one of `s_dot` / `d_dot` given.
    """
    lanes = _lane_arg(lane_map, lanes)
    n = lanes.shape[0]
    s = _frenet_arg(s, "s", n)
    d = _frenet_arg(d, "d", n)
    if (s_dot is None) != (d_dot is None):
        missing = "d_dot" if d_dot is None else "s_dot"
        raise ValueError(f"s_dot and d_dot go together: {missing} is missing")
    rates = None
    if s_dot is not None and d_dot is not None:
        rates = (_frenet_arg(s_dot, "s_dot", n), _frenet_arg(d_dot, "d_dot", n))

    seg, valid = _segment_holding(lane_map, lanes, s)
    k = np.maximum(seg, 0)

    xy = np.zeros((n, 2))
    single = (lanes >= 0) & ~valid  # one-vertex lanes sit at their vertex
    if single.any():
        xy[single] = lane_map.vertices[lane_map.offsets[lanes[single]]]
    heading = np.zeros(n)
    curvature = np.zeros(n)
    velocity = np.zeros((n, 2)) if rates is not None else None
    if not valid.any():
        return LanePoint(xy, heading, curvature, velocity, seg, valid)
    start = lane_map.seg_start[k]
    u = (lane_map.seg_end[k] - start) / np.maximum(lane_map.seg_length[k], 1e-300)[:, None]
    t = s - lane_map.seg_s0[k]
    x = start[:, 0] + t * u[:, 0] - d * u[:, 1]  # + d n, n = (-u_y, u_x)
    y = start[:, 1] + t * u[:, 1] + d * u[:, 0]
    xy = np.where(valid[:, None], np.stack([x, y], axis=1), xy)
    heading = np.where(valid, lane_map.seg_heading[k], 0.0)
    curvature = np.where(valid, lane_map.seg_curvature[k], 0.0)
    if rates is not None:
        v = frenet_velocity_to_cartesian(rates[0], rates[1], heading, d, curvature)
        velocity = np.where(valid[:, None], v, 0.0)
    return LanePoint(xy, heading, curvature, velocity, seg, valid)
