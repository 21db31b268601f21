"""Lane centre lines derived from the recorded tracks themselves (for data without a lane map).

The method follows the paper's authors on CitySim (one lane per "path" of vehicles):

1. Keep tracks of `agent_types` that travelled at least `min_travel_m` (the diagonal of the
   track's bounding box; parked and waiting-only cars carry no lane geometry).
2. Group tracks into paths.
   - With `lane_id` (CitySim's `laneId` zone of the car centre): a track's path is the
     run-length compressed sequence of the zones it passes, e.g. `(3, 7, 12)`; runs shorter
     than `min_zone_frames` frames are dropped first (flicker on a zone border), as are rows
     without a zone (-1); a track left without any zone is not used.
   - Without `lane_id`: paths are found from the complete tracks, those that enter and leave
     the scene: driving backwards from the track's start, and forwards from its end (along the
     chord over its first / last 3 m), leaves the convex hull of all kept tracks within
     `boundary_margin_m`. The other tracks are partial: they start or end mid-road (cars
     already on the road when the recording starts or still on it when it ends, broken
     tracks), including a track ending mid-road on a straight edge of the hull (it drives
     along the edge, not out of the hull).
     a. Complete tracks (resampled to 64 points) are clustered by their modified Hausdorff
        distance (Dubuisson & Jain 1994: the larger of the two mean distances of one track's
        vertices to the other track's polyline; symmetric, and indifferent to where along the
        path the vertices fall), agglomerative average linkage (`scipy.cluster.hierarchy`)
        cut at `cluster_distance_m` (m); each cluster is a path, whatever its size so far.
     b. Each partial track joins the path it lies on (`drop_subpaths=True`): among the paths
        whose preliminary centre line (the average of step 4 over the complete tracks) is
        within `max_lateral_m` of every vertex of the track and that the track follows
        forwards, the one of least mean distance. A partial track counts for the path's
        `min_tracks` support and for the refinement of step 5, not for the average of
        step 4. A car seen only on an exit lane shared by several paths supports one of them.
     c. The partial tracks that fit no path (all of them with `drop_subpaths=False`) are
        clustered among themselves as in (a) into paths of their own.
     On the synthetic intersection (`glk_env.data.synthetic`, 120 s, 52 cars) this recovers
     the 12 movements (4 entries x left / straight / right) the zones give, each within a
     mean 0.13 m of the true lanes; on its first 60 s, 6 movements (the zones keep 4: a path
     of one complete car and a partial one is only supported without zones).
3. Paths with fewer than `min_tracks` tracks are dropped. With zones, so is a path whose
   sequence is a contiguous part of another kept path's (`drop_subpaths`): e.g. `(10,)`, cars
   still on the approach when the recording ends, beside `(10, 11, 14)`; such a stub would
   offer a lane that ends at the stop line. Without zones the same is decided geometrically
   after step 6: a lane whose every vertex lies within `subpath_distance_m` of a longer lane
   is dropped.
4. Each track is smoothed (Savitzky-Golay on the positions, `savgol_window` samples, order
   `savgol_order`, window clipped to the track), resampled by arc length to `resample_points`
   points, and the resampled tracks of a path are averaged point by point (the paper). Only
   the path's complete tracks enter the average: those at least `complete_fraction` as long
   as its longest track (without zones: of its complete tracks). A track that starts or ends
   elsewhere (a car already on the road when the recording starts, or still on it at the end)
   would pair points that are far apart along the path and cut the corners of a turn by
   metres. With `complete_fraction=0` all
   tracks are averaged, as in the paper; when every track crosses the whole scene (CitySim's
   field of view) both are the same.
5. Refinement (`refine_iterations`; 0 keeps the plain average): every track point of the path
   (complete or not) is assigned to the nearest vertex of the curve when its along-curve offset
   is within half the vertex spacing and its lateral offset within `max_lateral_m`, and each
   vertex moves along its normal by the mean lateral offset of its points.
6. The curve is smoothed with Savitzky-Golay (window `savgol_window` clipped to the curve,
   order `savgol_order`), the paper's window 21, order 3. The window is in resampled points,
   so its length in metres grows with the path: 100 points over a 200 m path make a ~40 m
   window that rounds a tight turn by up to ~1 m (on the synthetic intersection); more
   `resample_points` (e.g. 400) keep the turns as the cars drive them.

Lanes are whole paths (a left turn and a straight ride through the same entry zone are two
lanes that overlap on the entry): this is what a multi-modal lane association wants. Lane ids
are the zone sequences joined by "-" (e.g. `"3-7-12"`) or `"c0"`, `"c1"`, ... for clusters.
Successors: lane B follows lane A when B starts within `successor_gap_m` of A's end with a
heading difference below 45 degrees (paths that were split, e.g. by a track break at a zone,
or, without zones, a road whose tracks all break at one place).
Cost without zones: O(N^2) track distances (64 x 64 points each) for N complete tracks, about
5-10 s for 300 (the laneId path is linear).
Widths are `width` (default `DEFAULT_LANE_WIDTH`).
"""

from __future__ import annotations

import itertools

import numpy as np
from numba import njit
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.spatial import ConvexHull, QhullError, cKDTree
from scipy.spatial.distance import squareform

from glk_env.data.recording import Recording
from glk_env.geometry import kernels
from glk_env.geometry.lane_map import LaneMap

__all__ = ["lanes_from_tracks", "resample_by_arc_length", "track_paths"]

_CLUSTER_POINTS = 64  # vertices per track for the track distances (clustering, assignment)


def _odd_window(window: int, n: int, order: int) -> int:
    """The largest odd window <= min(window, n); 0 when it cannot exceed `order`."""
    w = min(int(window), n)
    w = w if w % 2 else w - 1
    return w if w > order else 0


def _smooth(xy: np.ndarray, window: int, order: int) -> np.ndarray:
    """`[K, 2]` -> `[K, 2]` Savitzky-Golay smoothed polyline (unchanged when too short)."""
    w = _odd_window(window, xy.shape[0], order)
    if w == 0:
        return xy.copy()
    from scipy.signal import savgol_filter  # here: ~0.6 s to import, only lane estimation needs it

    return savgol_filter(xy, w, order, axis=0, mode="interp")


def resample_by_arc_length(xy: np.ndarray, num_points: int) -> np.ndarray:
    """Resample a polyline `[K, 2]` m to `num_points` points evenly spaced in arc length.

    A polyline of zero length (one point, or a stopped car) gives `num_points` copies of its
    first point.
    """
    xy = np.asarray(xy, dtype=np.float64)
    step = np.hypot(*np.diff(xy, axis=0).T) if xy.shape[0] > 1 else np.zeros(0)
    cum = np.concatenate([[0.0], np.cumsum(step)])
    if cum[-1] <= 0.0:
        return np.repeat(xy[:1], num_points, axis=0)
    target = np.linspace(0.0, cum[-1], num_points)
    return np.stack([np.interp(target, cum, xy[:, 0]), np.interp(target, cum, xy[:, 1])], axis=1)


def _track_bounds(agent: np.ndarray) -> np.ndarray:
    """`[K + 1]` row offsets of the tracks in rows sorted by agent."""
    _, starts = np.unique(agent, return_index=True)
    return np.append(starts, agent.shape[0]).astype(np.int64)


def track_paths(
    recording: Recording,
    rows: np.ndarray,
    min_zone_frames: int = 3,
) -> tuple[np.ndarray, list[tuple[int, ...]]]:
    """Zone sequences of tracks: the run-length compressed `lane_id` sequence per agent.

    Args:
        recording: the recording (rows sorted by agent, frame).
        rows: `[R']` sorted row indices to use (e.g. the kept tracks).
        min_zone_frames: runs of fewer rows are ignored before compressing.

    Returns:
        (agents `[K]` int64, one zone tuple per agent; empty where the agent has no zone).
    """
    agent = recording.agent[rows]
    lane = recording.lane_id[rows]
    bounds = _track_bounds(agent)
    agents = agent[bounds[:-1]] if agent.size else np.zeros(0, np.int64)
    if agent.size == 0:
        return agents, []
    new_run = np.ones(agent.shape[0], dtype=bool)
    new_run[1:] = (agent[1:] != agent[:-1]) | (lane[1:] != lane[:-1])
    starts = np.flatnonzero(new_run)
    run_len = np.diff(np.append(starts, agent.shape[0]))
    run_agent, run_lane = agent[starts], lane[starts]
    keep = (run_len >= min_zone_frames) & (run_lane >= 0)
    run_agent, run_lane = run_agent[keep], run_lane[keep]
    # compress again: dropping flicker can make two runs of one zone adjacent
    again = np.ones(run_agent.shape[0], dtype=bool)
    again[1:] = (run_agent[1:] != run_agent[:-1]) | (run_lane[1:] != run_lane[:-1])
    run_agent, run_lane = run_agent[again], run_lane[again]
    split = np.searchsorted(run_agent, agents, side="left")[1:]
    seqs = [tuple(int(z) for z in part) for part in np.split(run_lane, split)]
    return agents, seqs


def _contains(longer: tuple[int, ...], part: tuple[int, ...]) -> bool:
    """True when `part` is a contiguous, strictly shorter piece of `longer`."""
    n = len(part)
    return len(longer) > n and any(longer[i : i + n] == part for i in range(len(longer) - n + 1))


def _segment_pack(lines: np.ndarray) -> tuple[np.ndarray, ...]:
    """Polylines `lines [..., K, 2]` as the projection kernels' segment arrays
    `(ax, ay, ux, uy, ln)`, each `[..., K - 1]` (a zero-length segment gets a zero tangent,
    so its distance is the distance to its start)."""
    a = lines[..., :-1, :]
    ab = lines[..., 1:, :] - a
    ln = np.hypot(ab[..., 0], ab[..., 1])
    u = ab / np.where(ln > 0, ln, 1.0)[..., None]
    parts = (a[..., 0], a[..., 1], u[..., 0], u[..., 1], ln)
    return tuple(np.ascontiguousarray(x, dtype=np.float64) for x in parts)


@njit(cache=True, nogil=True)
def _min_distance(
    px: np.ndarray, py: np.ndarray, ax: np.ndarray, ay: np.ndarray, ux: np.ndarray,
    uy: np.ndarray, ln: np.ndarray,
) -> np.ndarray:
    """`[P]` m, the smallest clamped distance of each point to the segments `[S]`."""
    out = np.empty(px.shape[0])
    for i in range(px.shape[0]):
        best = np.inf
        for g in range(ax.shape[0]):
            best = min(best, kernels.clamped_sq_distance(px[i], py[i], ax[g], ay[g], ux[g],
                                                         uy[g], ln[g])[3])
        out[i] = np.sqrt(best)
    return out


def _polyline_distance(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """`[P]` m, distance of `points [P, 2]` to the polyline `line [K, 2]` (K >= 2)."""
    return _min_distance(np.ascontiguousarray(points[:, 0]), np.ascontiguousarray(points[:, 1]),
                         *_segment_pack(np.asarray(line, dtype=np.float64)))


def _arc_length(xy: np.ndarray) -> float:
    """m, length of the polyline `xy [K, 2]`."""
    return float(np.sum(np.hypot(*np.diff(xy, axis=0).T))) if xy.shape[0] > 1 else 0.0


@njit(cache=True, nogil=True)
def _near_vertex_distances(
    px: np.ndarray, py: np.ndarray, lines: np.ndarray, ax: np.ndarray, ay: np.ndarray,
    ux: np.ndarray, uy: np.ndarray, ln: np.ndarray,
) -> np.ndarray:
    """`[N, P]` m: per line and point, the clamped distance to the two segments at the
    point's nearest vertex (`_distances_to_lines`)."""
    n, k = lines.shape[0], lines.shape[1]
    out = np.empty((n, px.shape[0]))
    for li in range(n):
        for i in range(px.shape[0]):
            j, best = 0, np.inf
            for v in range(k):
                dx, dy = px[i] - lines[li, v, 0], py[i] - lines[li, v, 1]
                d2 = dx * dx + dy * dy
                if d2 < best:
                    j, best = v, d2
            for g in (max(j - 1, 0), min(j, k - 2)):  # the segments before / after it
                best = min(best, kernels.clamped_sq_distance(
                    px[i], py[i], ax[li, g], ay[li, g], ux[li, g], uy[li, g], ln[li, g])[3])
            out[li, i] = np.sqrt(best)
    return out


def _distances_to_lines(points: np.ndarray, lines: np.ndarray) -> np.ndarray:
    """`[N, P]` m, distance of `points [P, 2]` to each polyline of `lines [N, K, 2]` (K >= 2):
    to the two segments at the nearest vertex (exact for the evenly resampled, gently curved
    tracks used here, never below the true distance)."""
    lines = np.ascontiguousarray(lines, dtype=np.float64)
    return _near_vertex_distances(np.ascontiguousarray(points[:, 0], dtype=np.float64),
                                  np.ascontiguousarray(points[:, 1], dtype=np.float64),
                                  lines, *_segment_pack(lines))


_OPPOSITE_M = 1.0e6  # m, the "distance" of tracks driven in opposite directions


def _modified_hausdorff(lines: np.ndarray) -> np.ndarray:
    """`[N, N]` m, symmetric modified Hausdorff distance (Dubuisson & Jain 1994) of the
    polylines `lines [N, K, 2]`: the larger of the two mean distances of one polyline's
    vertices to the other polyline. Insensitive to where along the path the vertices lie, so
    pairs driven in opposite directions (mean unit tangents pointing apart) are set
    `_OPPOSITE_M` apart: a two-way road is two lanes, not one averaged to nothing."""
    directed = np.stack([_distances_to_lines(line, lines).mean(axis=1) for line in lines])
    out: np.ndarray = np.maximum(directed, directed.T)
    heading = _mean_headings(lines)
    out[heading @ heading.T < 0] = _OPPOSITE_M
    np.fill_diagonal(out, 0.0)
    return out


def _mean_headings(lines: np.ndarray) -> np.ndarray:
    """`[N, 2]` mean unit tangent of each polyline of `lines [N, K, 2]` (0 where it has none)."""
    step = np.diff(lines, axis=1)
    norm = np.hypot(step[..., 0], step[..., 1])
    out: np.ndarray = (step / np.where(norm > 0, norm, 1.0)[..., None]).mean(axis=1)
    return out


def _at_boundary(tracks: list[np.ndarray], margin_m: float, back_m: float = 3.0) -> np.ndarray:
    """`[K]` bool, tracks that enter and leave the scene: driving backwards from the track's
    start, and forwards from its end, leaves the convex hull of all tracks within `margin_m`
    (the direction is the chord over the first / last `back_m` of the track). A track that
    starts or ends mid-road (on the road when the recording starts or ends, a broken track)
    is not; neither is one that ends mid-road on a straight stretch of the hull's edge."""
    points = np.concatenate(tracks, axis=0)
    try:
        facets = ConvexHull(points).equations  # [F, 3]: n . x + c <= 0 inside, |n| = 1
    except QhullError:  # all points on a line: every end is on the hull's boundary
        return np.ones(len(tracks), dtype=bool)

    def exit_distance(p: np.ndarray, q: np.ndarray) -> float:
        """m, distance from `p` along the direction `p - q` to the hull's boundary."""
        u = p - q
        norm = float(np.hypot(*u))
        if norm < 1e-9:
            return np.inf
        u = u / norm
        inside = facets[:, :2] @ p + facets[:, 2]  # <= 0
        if np.any(inside > 0):
            return 0.0
        speed = facets[:, :2] @ u
        ahead = speed > 1e-12
        return float(np.min(-inside[ahead] / speed[ahead])) if ahead.any() else np.inf

    out = np.zeros(len(tracks), dtype=bool)
    for k, xy in enumerate(tracks):
        step = np.hypot(*np.diff(xy, axis=0).T)
        cum = np.concatenate([[0.0], np.cumsum(step)])
        if cum[-1] <= 0.0:
            continue
        d = min(back_m, 0.5 * cum[-1])
        near_start = np.array([np.interp(d, cum, xy[:, i]) for i in (0, 1)])
        near_end = np.array([np.interp(cum[-1] - d, cum, xy[:, i]) for i in (0, 1)])
        out[k] = (exit_distance(xy[0], near_start) <= margin_m
                  and exit_distance(xy[-1], near_end) <= margin_m)
    return out


def _linkage_labels(dist: np.ndarray, cut_m: float) -> np.ndarray:
    """`[N]` cluster labels 0, 1, ... of average-linkage clustering of a distance matrix."""
    n = dist.shape[0]
    if n < 2:
        return np.zeros(n, dtype=np.int64)
    labels = fcluster(linkage(squareform(dist, checks=False), method="average"),
                      t=cut_m, criterion="distance")
    return np.asarray(labels, dtype=np.int64) - 1


def _cluster_tracks(
    tracks: list[np.ndarray],
    resample_points: int,
    cut_m: float,
    boundary_margin_m: float,
    max_lateral_m: float,
    complete_fraction: float,
    absorb_partial: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """Paths without zones (step 2 of the module docstring).

    Returns:
        (`[K]` int64 path label per track, -1 for none; `[K]` bool, the complete tracks).
    """
    res = np.stack([resample_by_arc_length(t, min(resample_points, _CLUSTER_POINTS))
                    for t in tracks])
    whole = _at_boundary(tracks, boundary_margin_m)
    labels = np.full(len(tracks), -1, dtype=np.int64)
    full = np.flatnonzero(whole)
    labels[full] = _linkage_labels(_modified_hausdorff(res[full]), cut_m)
    num = int(labels.max()) + 1
    rest = np.flatnonzero(~whole)
    if absorb_partial and num and rest.size:
        # a preliminary centre line per cluster: the average of its (long) complete tracks
        curves = []
        for c in range(num):
            members = np.flatnonzero(labels == c)
            arc = np.array([_arc_length(tracks[k]) for k in members])
            curves.append(res[members[arc >= complete_fraction * arc.max()]].mean(axis=0))
        lines = np.stack(curves)
        left = []
        for k in rest:
            d = _distances_to_lines(res[k], lines)  # [C, P]
            # along the curve in the same direction: the nearest vertex moves forwards
            first = np.argmin(np.sum((lines - res[k][0]) ** 2, axis=2), axis=1)
            last = np.argmin(np.sum((lines - res[k][-1]) ** 2, axis=2), axis=1)
            fits = (d.max(axis=1) <= max_lateral_m) & (last > first)
            if fits.any():
                labels[k] = int(np.argmin(np.where(fits, d.mean(axis=1), np.inf)))
            else:
                left.append(k)
        rest = np.asarray(left, dtype=np.int64)
    if rest.size:
        labels[rest] = num + _linkage_labels(_modified_hausdorff(res[rest]), cut_m)
    return labels, whole


def _refine(
    curve: np.ndarray, points: np.ndarray, max_lateral_m: float
) -> np.ndarray:
    """Move each vertex of `curve [P, 2]` along its normal by the mean lateral offset of the
    `points [Q, 2]` nearest to it (within half a spacing along the curve)."""
    tangent = np.gradient(curve, axis=0)
    norm = np.hypot(tangent[:, 0], tangent[:, 1])
    ok = norm > 1e-9
    if not ok.any():
        return curve
    tangent = np.where(ok[:, None], tangent / np.where(ok, norm, 1.0)[:, None], 0.0)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    spacing = np.maximum(norm, 1e-9)  # gradient ~ local vertex spacing
    _, k = cKDTree(curve).query(points)
    rel = points - curve[k]
    along = np.sum(rel * tangent[k], axis=1)
    lateral = np.sum(rel * normal[k], axis=1)
    use = ok[k] & (np.abs(along) <= 0.5 * spacing[k]) & (np.abs(lateral) <= max_lateral_m)
    count = np.bincount(k[use], minlength=curve.shape[0])
    total = np.bincount(k[use], weights=lateral[use], minlength=curve.shape[0])
    shift = np.where(count > 0, total / np.maximum(count, 1), 0.0)
    return curve + shift[:, None] * normal


def _check_knobs(
    name: str, resample_points: int, min_tracks: int, savgol_window: int, savgol_order: int,
    complete_fraction: float, distances: dict[str, float],
) -> None:
    """ValueError naming the recording and the knob on a non-positive or out-of-range value."""
    if resample_points < 2:
        raise ValueError(f"{name}: resample_points must be >= 2, got {resample_points}")
    if min_tracks < 1:
        raise ValueError(f"{name}: min_tracks must be >= 1, got {min_tracks}")
    if savgol_order < 0 or savgol_window < 1:
        raise ValueError(
            f"{name}: savgol_window ({savgol_window}) must be >= 1 and savgol_order "
            f"({savgol_order}) >= 0"
        )
    if not 0.0 <= complete_fraction <= 1.0:
        raise ValueError(f"{name}: complete_fraction must be in [0, 1], got {complete_fraction!r}")
    for label, value in distances.items():
        if not (np.isfinite(value) and value >= 0):
            raise ValueError(f"{name}: {label} must be >= 0, got {value!r}")


def _moving_tracks(
    recording: Recording, agent_types: tuple[str, ...] | None, min_travel_m: float,
    savgol_window: int, savgol_order: int,
) -> tuple[np.ndarray, list[np.ndarray]]:
    """`(rows [R'], tracks)`: the recording rows of the kept types' tracks that move (bounding-box
    diagonal >= min_travel_m, >= 2 rows), and those tracks smoothed, `[n_k, 2]` m each."""
    rows = np.arange(recording.num_rows)
    if agent_types is not None:
        rows = rows[np.isin(recording.agent_type, np.asarray(agent_types, dtype=str))]
    if rows.size == 0:
        return rows, []
    agent = recording.agent[rows]
    bounds = _track_bounds(agent)
    xy_all = np.stack([recording.x[rows], recording.y[rows]], axis=1)
    lo = np.stack([np.minimum.reduceat(xy_all[:, i], bounds[:-1]) for i in (0, 1)], axis=1)
    hi = np.stack([np.maximum.reduceat(xy_all[:, i], bounds[:-1]) for i in (0, 1)], axis=1)
    travel = np.hypot(*(hi - lo).T)
    moved = (travel >= max(min_travel_m, 1e-6)) & (np.diff(bounds) >= 2)
    keep_rows = np.repeat(moved, np.diff(bounds))
    rows, xy_all, agent = rows[keep_rows], xy_all[keep_rows], agent[keep_rows]
    if rows.size == 0:
        return rows, []
    bounds = _track_bounds(agent)
    return rows, [_smooth(xy_all[a:b], savgol_window, savgol_order)
                  for a, b in itertools.pairwise(bounds)]


def _zone_keys(
    recording: Recording, rows: np.ndarray, num_tracks: int, min_zone_frames: int
) -> tuple[list[object], np.ndarray, np.ndarray]:
    """`(keys, valid [K], whole [K])` with zones: each track's zone sequence as its path key,
    whether it has one, and every track complete (`track_paths`)."""
    _, seqs = track_paths(recording, rows, min_zone_frames)
    valid = np.array([len(s) > 0 for s in seqs], dtype=bool)
    return list(seqs), valid, np.ones(num_tracks, dtype=bool)


def _cluster_keys(
    tracks: list[np.ndarray], resample_points: int, cut_m: float, boundary_margin_m: float,
    max_lateral_m: float, complete_fraction: float, absorb_partial: bool,
) -> tuple[list[object], np.ndarray, np.ndarray]:
    """`(keys, valid [K], whole [K])` without zones: each track's cluster label as its path key,
    whether it has one, and whether it is complete (`_cluster_tracks`)."""
    labels, whole = _cluster_tracks(tracks, resample_points, cut_m, boundary_margin_m,
                                    max_lateral_m, complete_fraction, absorb_partial)
    return [int(c) for c in labels], labels >= 0, whole


def _paths(
    keys: list[object], valid: np.ndarray, min_tracks: int, use_lane_id: bool,
    drop_subpaths: bool,
) -> tuple[list[tuple[object, list[int]]], list[str]]:
    """`(paths, ids)`: the tracks grouped by key (zone sequence or cluster), groups of at least
    `min_tracks`, zone sequences contained in another dropped (`drop_subpaths`), in a stable
    order (by sequence; by first track), with their lane ids."""
    groups: dict[object, list[int]] = {}
    for k, key in enumerate(keys):
        if valid[k]:
            groups.setdefault(key, []).append(k)
    paths = [(key, members) for key, members in groups.items() if len(members) >= min_tracks]
    if use_lane_id and drop_subpaths:
        seqs_kept = [key for key, _ in paths]
        paths = [(key, m) for key, m in paths
                 if not any(_contains(other, key) for other in seqs_kept)]  # type: ignore[arg-type]
    if use_lane_id:
        paths.sort(key=lambda kv: kv[0])  # type: ignore[arg-type, return-value]
        ids = ["-".join(str(z) for z in key) for key, _ in paths]  # type: ignore[attr-defined]
    else:
        paths.sort(key=lambda kv: min(kv[1]))
        ids = [f"c{i}" for i in range(len(paths))]
    return paths, ids


def _centre_line(
    tracks: list[np.ndarray], members: list[int], whole: np.ndarray, resample_points: int,
    complete_fraction: float, refine_iterations: int, max_lateral_m: float,
    savgol_window: int, savgol_order: int,
) -> np.ndarray:
    """`[resample_points, 2]` m: the path's centre line, the point-by-point average of its
    (complete, long enough) tracks, refined laterally toward all of its points, smoothed."""
    # without zones, a cluster of complete tracks averages those only (partial tracks
    # joined it as support); a cluster of partial tracks averages all of its tracks
    average = [k for k in members if whole[k]] or members
    arc = np.array([_arc_length(tracks[k]) for k in average])
    complete = [k for k, a in zip(average, arc, strict=True)
                if a >= complete_fraction * arc.max()]
    resampled = np.stack([resample_by_arc_length(tracks[k], resample_points)
                          for k in complete])
    curve = resampled.mean(axis=0)  # the paper: point-by-point average per path
    points = np.concatenate([tracks[k] for k in members], axis=0)
    for _ in range(max(0, refine_iterations)):
        curve = _refine(curve, points, max_lateral_m)
    return _smooth(curve, savgol_window, savgol_order)


def _drop_contained(lines: list[np.ndarray], subpath_distance_m: float) -> list[np.ndarray]:
    """The centre lines without those lying within `subpath_distance_m` of a longer one in
    the same direction (a part of it)."""
    length = np.array([np.sum(np.hypot(*np.diff(c, axis=0).T)) for c in lines])
    heading = _mean_headings(np.stack([resample_by_arc_length(c, _CLUSTER_POINTS)
                                       for c in lines]))
    inside = [
        any(length[j] > length[i]
            and float(heading[i] @ heading[j]) > 0  # a lane the other way is no part
            and _polyline_distance(lines[i], lines[j]).max() <= subpath_distance_m
            for j in range(len(lines)) if j != i)
        for i in range(len(lines))
    ]
    return [c for c, drop in zip(lines, inside, strict=True) if not drop]


def _successors(
    lines: list[np.ndarray], ids: list[str], successor_gap_m: float
) -> dict[str, list[str]]:
    """Lane id -> the lanes starting within `successor_gap_m` of its end, turning < pi/4."""
    successors: dict[str, list[str]] = {lane_id: [] for lane_id in ids}
    if not lines:
        return successors
    start = np.array([c[0] for c in lines])
    end = np.array([c[-1] for c in lines])
    h_start = np.array([np.arctan2(*(c[1] - c[0])[::-1]) for c in lines])
    h_end = np.array([np.arctan2(*(c[-1] - c[-2])[::-1]) for c in lines])
    gap = np.linalg.norm(end[:, None] - start[None], axis=2)
    turn = np.abs((h_start[None] - h_end[:, None] + np.pi) % (2 * np.pi) - np.pi)
    link = (gap < successor_gap_m) & (turn < np.pi / 4)
    np.fill_diagonal(link, False)
    for a, b in zip(*np.nonzero(link), strict=True):
        successors[ids[a]].append(ids[b])
    return successors


def lanes_from_tracks(
    recording: Recording,
    resample_points: int = 100,
    savgol_window: int = 21,
    savgol_order: int = 3,
    min_tracks: int = 2,
    *,
    min_travel_m: float = 5.0,
    agent_types: tuple[str, ...] | None = ("vehicle",),
    use_lane_id: bool | None = None,
    min_zone_frames: int = 3,
    cluster_distance_m: float = 2.0,
    boundary_margin_m: float = 5.0,
    refine_iterations: int = 1,
    max_lateral_m: float = 3.0,
    complete_fraction: float = 0.9,
    drop_subpaths: bool = True,
    subpath_distance_m: float = 1.0,
    successor_gap_m: float = 3.0,
    width: float | None = None,
) -> LaneMap:
    """Derive lane centre lines from a recording's tracks (see the module docstring).

    Args:
        recording: tracks in metres.
        resample_points: points per resampled track and per lane centre line.
        savgol_window: Savitzky-Golay window (samples) for track and centre line smoothing.
        savgol_order: Savitzky-Golay polynomial order.
        min_tracks: a path needs at least this many tracks to become a lane.
        min_travel_m: m, tracks whose bounding-box diagonal is shorter are dropped.
        agent_types: types used (None: all).
        use_lane_id: group by zone sequences (True), cluster the tracks (False), or
            decide from the data (None: zones when any kept row has `lane_id >= 0`).
        min_zone_frames: zone runs shorter than this many rows are ignored.
        cluster_distance_m: m, without zones: cut distance of the track clustering (modified
            Hausdorff distance; tracks of one lane are ~0.1-1 m apart, adjacent lanes ~3.5 m).
        boundary_margin_m: m, without zones: a track is complete when backing up from its
            start and driving on from its end leave the hull of all tracks within this.
        refine_iterations: lateral refinement passes (0 = the paper's plain average).
        max_lateral_m: m, track points farther from the curve are ignored by the refinement;
            without zones, a partial track joins a path only when it lies within this of it.
        complete_fraction: tracks shorter than this fraction of the path's longest track are
            left out of the average (0: average all, the paper's method).
        drop_subpaths: drop paths contained in a longer kept path (by zone sequence, or
            without zones by distance; then partial tracks join the path they lie on).
        subpath_distance_m: m, the distance of "contained" without zones.
        successor_gap_m: m, end-to-start distance under which lanes are linked.
        width: lane width, m (None: `DEFAULT_LANE_WIDTH`).

    Returns a `LaneMap`, one lane per path, centre lines `[resample_points, 2]` m (fewer
    after de-duplication; empty when no path has enough tracks). ValueError on non-positive
    knobs (`resample_points < 2`, `min_tracks < 1`, ...).
    """
    _check_knobs(recording.name, resample_points, min_tracks, savgol_window, savgol_order,
                 complete_fraction, {"cluster_distance_m": cluster_distance_m,
                 "boundary_margin_m": boundary_margin_m, "max_lateral_m": max_lateral_m,
                 "min_travel_m": min_travel_m})
    rows, tracks = _moving_tracks(recording, agent_types, min_travel_m, savgol_window,
                                  savgol_order)
    if rows.size == 0:
        return LaneMap.empty()
    if use_lane_id is None:
        use_lane_id = bool(np.any(recording.lane_id[rows] >= 0))
    keys, valid, whole = (
        _zone_keys(recording, rows, len(tracks), min_zone_frames) if use_lane_id else
        _cluster_keys(tracks, resample_points, cluster_distance_m, boundary_margin_m,
                      max_lateral_m, complete_fraction, drop_subpaths))
    paths, ids = _paths(keys, valid, min_tracks, use_lane_id, drop_subpaths)
    lines = [
        _centre_line(tracks, members, whole, resample_points, complete_fraction,
                     refine_iterations, max_lateral_m, savgol_window, savgol_order)
        for _, members in paths
    ]
    if drop_subpaths and not use_lane_id and len(lines) > 1:
        lines = _drop_contained(lines, subpath_distance_m)
        ids = [f"c{i}" for i in range(len(lines))]
    widths = [width] * len(lines) if width is not None else None
    return LaneMap.from_polylines(lines, ids=ids, widths=widths,
                                  successors=_successors(lines, ids, successor_gap_m))
