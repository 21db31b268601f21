"""Routes: lane centre lines concatenated through successors, batched as padded arrays.

A route starts at the first vertex of its first lane, so a route's arc length `s` equals the
arc length on that lane until the lane ends. Projection onto routes follows the conventions of
`glk_env.geometry.projection` (segment chosen by clamped distance, left-positive `d`, the
route's first and last segments extrapolate linearly).

Adjacent equidistant segments (a point in the outer wedge of a vertex, where both neighbours
clamp to it) resolve to the later one.

Per-step projection during a rollout takes a segment hint (the previous step's segment) and
searches only `hint - 1 .. hint + window - 1`, so a step costs O(window), not O(K).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from glk_env.geometry import kernels
from glk_env.geometry.kernels import TIE_TOLERANCE_M2

__all__ = [
    "DEFAULT_WINDOW",
    "RouteBatch",
    "RouteProjection",
    "SegmentPack",
    "arc_length_on_routes",
    "frenet_to_cartesian",
    "locate_on_routes",
    "point_on_routes",
    "project_on_routes",
]

DEFAULT_WINDOW = 2  # segments searched from the hint on (one behind it is searched too)


def _turn_curvature(vertices: np.ndarray, seg_len: np.ndarray, nseg: np.ndarray) -> np.ndarray:
    """Per-segment curvature `[R, K-1]` 1/m with the same formula as `LaneMap`.

    Vertex curvature = turning angle / mean adjacent segment length at interior vertices,
    copied to the end vertices; segment curvature = mean of its two vertices.
    """
    r, k = vertices.shape[:2]
    if k < 2:
        return np.zeros((r, 0))
    dv = np.diff(vertices, axis=1)
    heading = np.arctan2(dv[..., 1], dv[..., 0])
    vk = np.zeros((r, k))
    if k > 2:
        turn = (np.diff(heading, axis=1) + np.pi) % (2 * np.pi) - np.pi
        mean_len = 0.5 * (seg_len[:, :-1] + seg_len[:, 1:])
        interior_ok = np.arange(1, k - 1)[None, :] < nseg[:, None]  # vertex j has seg j
        vk[:, 1:-1] = np.where(
            interior_ok & (mean_len > 0), turn / np.maximum(mean_len, 1e-12), 0.0
        )
    rows = np.arange(r)
    has2 = nseg >= 2
    vk[:, 0] = np.where(has2, vk[:, 1] if k > 2 else 0.0, 0.0)
    last = np.clip(nseg, 0, k - 1)
    prev = np.clip(nseg - 1, 0, k - 1)
    vk[rows, last] = np.where(has2, vk[rows, prev], 0.0)
    curv = 0.5 * (vk[:, :-1] + vk[:, 1:])
    return np.where(np.arange(k - 1)[None, :] < nseg[:, None], curv, 0.0)


def _pad_polylines(
    polylines: Sequence[np.ndarray | Sequence[Sequence[float]]],
    lanes: Sequence[Sequence[int]] | None,
    first_index: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validated, de-duplicated polylines padded to `[R, K, 2]` (pads repeat the last
    vertex), their vertex counts `[R]` and lane lists `[R, Lmax]` (-1 padded).

    Raises ValueError naming the route (numbered from `first_index`) when a polyline is not
    `[K, 2]` finite or has fewer than two distinct vertices.
    """
    polys = []
    for i, line in enumerate(polylines, start=first_index):
        arr = np.asarray(line, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] != 2 or not np.all(np.isfinite(arr)):
            raise ValueError(f"route {i}: polyline must be a finite [K, 2] array, got {arr.shape}")
        keep = np.ones(arr.shape[0], dtype=bool)
        keep[1:] = np.any(np.diff(arr, axis=0) != 0.0, axis=1)
        arr = arr[keep]
        if arr.shape[0] < 2:
            raise ValueError(f"route {i}: needs at least two distinct vertices")
        polys.append(arr)
    r = len(polys)
    k = max((p.shape[0] for p in polys), default=2)
    nv = np.array([p.shape[0] for p in polys], dtype=np.int64)
    verts = np.zeros((r, k, 2))
    for i, p in enumerate(polys):
        verts[i, : p.shape[0]] = p
        verts[i, p.shape[0] :] = p[-1]
    lmax = max((len(x) for x in lanes), default=1) if lanes is not None else 1
    lane_arr = np.full((r, max(lmax, 1)), -1, dtype=np.int64)
    if lanes is not None:
        if len(lanes) != r:
            raise ValueError(f"RouteBatch: {len(lanes)} lane lists for {r} routes")
        for i, seq in enumerate(lanes):
            lane_arr[i, : len(seq)] = seq
    return verts, nv, lane_arr


@dataclass(frozen=True, eq=False)
class RouteBatch:
    """R routes as padded polylines.

    Attributes:
        vertices: `[R, K, 2]` m; rows past `num_vertices` repeat the last vertex.
        s: `[R, K]` m cumulative arc length (0 at the first vertex; pads repeat the end).
        num_vertices: `[R]` int (>= 2 for a usable route).
        lanes: `[R, Lmax]` int lane indices in order, -1 padded (all -1 for ad-hoc routes).
        seg_heading: `[R, K-1]` rad (pads repeat the last segment's heading).
        seg_curvature: `[R, K-1]` 1/m (pads 0).
        seg_length: `[R, K-1]` m (pads 0).
        seg_dir: `[R, K-1, 2]` unit tangents (cos, sin) of `seg_heading`.
    """

    vertices: np.ndarray
    s: np.ndarray
    num_vertices: np.ndarray
    lanes: np.ndarray
    seg_heading: np.ndarray
    seg_curvature: np.ndarray
    seg_length: np.ndarray
    seg_dir: np.ndarray

    @cached_property
    def packed(self) -> SegmentPack:
        """The flat segment arrays the projection kernels read (built once per batch)."""
        return SegmentPack.of(self)

    @cached_property
    def cum_turn(self) -> np.ndarray:
        """`[R * K']` rad, flat as `packed` (segment j of row r at `r * K' + j`): the
        heading change from the route's first segment to segment j, summed over the vertices
        in between, `sum_{i<j} wrap(heading_{i+1} - heading_i)` (pads add 0). So the turn
        between two arc lengths is `cum_turn[f_b] - cum_turn[f_a]` of their segments,
        `int kappa ds` of the polyline, exact for any total angle (no wrap at +-pi)."""
        h = self.seg_heading
        turn = np.zeros(h.shape)
        if h.shape[1] > 1:
            step = (np.diff(h, axis=1) + np.pi) % (2.0 * np.pi) - np.pi
            turn[:, 1:] = np.cumsum(step, axis=1)
        flat = np.ascontiguousarray(turn).reshape(-1)
        flat.flags.writeable = False
        return flat

    @property
    def num_routes(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def num_segments(self) -> np.ndarray:
        """`[R]` int, segments per route."""
        return np.maximum(self.num_vertices - 1, 0)

    @property
    def length(self) -> np.ndarray:
        """`[R]` m."""
        if self.s.shape[1] == 0:
            return np.zeros(self.num_routes)
        return self.s[:, -1]

    def take(self, index: np.ndarray) -> RouteBatch:
        """The routes at `index` `[R']` (a gather; rows may repeat)."""
        idx = np.asarray(index, dtype=np.int64)
        return RouteBatch(
            vertices=self.vertices[idx],
            s=self.s[idx],
            num_vertices=self.num_vertices[idx],
            lanes=self.lanes[idx],
            seg_heading=self.seg_heading[idx],
            seg_curvature=self.seg_curvature[idx],
            seg_length=self.seg_length[idx],
            seg_dir=self.seg_dir[idx],
        )

    @staticmethod
    def from_polylines(
        polylines: Sequence[np.ndarray | Sequence[Sequence[float]]],
        lanes: Sequence[Sequence[int]] | None = None,
    ) -> RouteBatch:
        """Build a batch from R polylines `[K_i, 2]` m (consecutive repeats are dropped).

        Raises ValueError naming the route when a polyline is not `[K, 2]` finite or has fewer
        than two distinct vertices.
        """
        verts, nv, lane_arr = _pad_polylines(polylines, lanes)
        return RouteBatch._from_padded(verts, nv, lane_arr)

    def extended(
        self,
        polylines: Sequence[np.ndarray | Sequence[Sequence[float]]],
        lanes: Sequence[Sequence[int]] | None = None,
    ) -> RouteBatch:
        """This batch with `polylines` appended as new rows (validated as `from_polylines`).

        The same numbers as `from_polylines` of all routes at once, without re-reading the
        existing rows' polylines (only the padding widens when a new route is longer).
        """
        verts, nv, lane_arr = _pad_polylines(polylines, lanes, first_index=self.num_routes)
        old_v, old_l = self.vertices, self.lanes
        k = max(old_v.shape[1], verts.shape[1])
        lw = max(old_l.shape[1], lane_arr.shape[1])

        def widen_v(v: np.ndarray) -> np.ndarray:  # pads repeat the last vertex
            return np.concatenate([v, np.repeat(v[:, -1:], k - v.shape[1], axis=1)], axis=1)

        def widen_l(a: np.ndarray) -> np.ndarray:
            return np.pad(a, ((0, 0), (0, lw - a.shape[1])), constant_values=-1)

        return RouteBatch._from_padded(
            np.concatenate([widen_v(old_v), widen_v(verts)]),
            np.concatenate([self.num_vertices, nv]),
            np.concatenate([widen_l(old_l), widen_l(lane_arr)]),
        )

    @staticmethod
    def _from_padded(verts: np.ndarray, nv: np.ndarray, lane_arr: np.ndarray) -> RouteBatch:
        r, k = verts.shape[:2]
        dv = np.diff(verts, axis=1)
        seg_len = np.hypot(dv[..., 0], dv[..., 1])
        nseg = np.maximum(nv - 1, 0)
        segmask = np.arange(k - 1)[None, :] < nseg[:, None]
        seg_len = np.where(segmask, seg_len, 0.0)
        s = np.concatenate([np.zeros((r, 1)), np.cumsum(seg_len, axis=1)], axis=1)
        heading = np.arctan2(dv[..., 1], dv[..., 0])
        last = np.clip(nseg - 1, 0, max(k - 2, 0))
        if k >= 2:
            heading = np.where(segmask, heading, heading[np.arange(r), last][:, None])
        curv = _turn_curvature(verts, seg_len, nseg)
        return RouteBatch(
            vertices=verts,
            s=s,
            num_vertices=nv,
            lanes=lane_arr,
            seg_heading=heading,
            seg_curvature=curv,
            seg_length=seg_len,
            seg_dir=np.stack([np.cos(heading), np.sin(heading)], axis=-1),
        )


@dataclass(frozen=True)
class RouteProjection:
    """Projection of one point per route.

    Attributes:
        s: `[R]` m, d: `[R]` m (left positive), heading: `[R]` rad, curvature: `[R]` 1/m,
        seg: `[R]` int segment index along the route, foot: `[R, 2]` m.
    """

    s: np.ndarray
    d: np.ndarray
    heading: np.ndarray
    curvature: np.ndarray
    seg: np.ndarray
    foot: np.ndarray


def _rows(routes: RouteBatch, n: int, route_index: np.ndarray | None) -> np.ndarray:
    """`[n]` route row of each query (identity without `route_index`)."""
    if route_index is None:
        if n != routes.num_routes:
            raise ValueError(f"expected {routes.num_routes} queries (one per route), got {n}")
        return np.arange(n)
    rows = np.asarray(route_index, dtype=np.int64).reshape(n)
    if n and (rows.min() < 0 or rows.max() >= routes.num_routes):
        raise ValueError(f"route_index out of range for {routes.num_routes} routes")
    return rows


@dataclass(frozen=True)
class SegmentPack:
    """A RouteBatch's segments as the flat arrays `glk_env.geometry.kernels` reads.

    Segment j of route row r sits at flat index `r * K' + j` (K' = padded segments per row);
    row r owns the flat range `lo[r] .. hi[r]` (its real segments). Attributes:
    `ax, ay` segment starts (m), `ux, uy` unit tangents, `ln` lengths (m), `s0` arc length
    of the start (m), `heading` (rad), `curvature` (1/m), all `[R * K']`; `lo, hi [R]` int.
    """

    ax: np.ndarray
    ay: np.ndarray
    ux: np.ndarray
    uy: np.ndarray
    ln: np.ndarray
    s0: np.ndarray
    heading: np.ndarray
    curvature: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    @staticmethod
    def of(routes: RouteBatch) -> SegmentPack:
        kseg = routes.seg_length.shape[1]

        def flat(a: np.ndarray) -> np.ndarray:
            out = np.ascontiguousarray(a, dtype=np.float64).reshape(-1)
            out.flags.writeable = False
            return out

        lo = np.arange(routes.num_routes, dtype=np.int64) * kseg
        return SegmentPack(
            ax=flat(routes.vertices[:, :kseg, 0]),
            ay=flat(routes.vertices[:, :kseg, 1]),
            ux=flat(routes.seg_dir[..., 0]),
            uy=flat(routes.seg_dir[..., 1]),
            ln=flat(routes.seg_length),
            s0=flat(routes.s[:, :kseg]),
            heading=flat(routes.seg_heading),
            curvature=flat(routes.seg_curvature),
            lo=lo,
            hi=lo + np.maximum(routes.num_segments - 1, 0),
        )


def _hints(pack: SegmentPack, rows: np.ndarray, seg_hint: np.ndarray | None) -> np.ndarray:
    """`[Q]` flat hint of each query (the row's first segment without a hint)."""
    if seg_hint is None:
        return pack.lo[rows].copy()
    return pack.lo[rows] + np.asarray(seg_hint, dtype=np.int64).reshape(rows.shape[0])


def _project_flat(
    routes: RouteBatch, points: np.ndarray, seg_hint: np.ndarray | None, window: int,
    route_index: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """`(p [Q, 2], rows [Q], s, d [Q] m, flat segment f [Q], lo [Q])` of `project_on_routes`
    from the kernel; None when there is nothing to project (no query or no segment)."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"points must have shape [R, 2], got {p.shape}")
    if int(window) < 1:
        raise ValueError(f"window must be >= 1, got {window!r}")
    q = p.shape[0]
    rows = _rows(routes, q, route_index)
    if q == 0 or routes.seg_length.shape[1] == 0:
        return None
    pk = routes.packed
    lo, hi = pk.lo[rows], pk.hi[rows]
    s, d, dist = np.empty(q), np.empty(q), np.empty(q)
    f = np.empty(q, np.int64)
    win = -1 if seg_hint is None else int(window)
    px, py = np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1])
    kernels.project_points(
        px, py, pk.ax, pk.ay, pk.ux, pk.uy, pk.ln, pk.s0, lo, hi, _hints(pk, rows, seg_hint),
        win, TIE_TOLERANCE_M2, s, d, f, dist,
    )
    return p, rows, s, d, f, lo


def project_on_routes(
    routes: RouteBatch,
    points: np.ndarray,
    seg_hint: np.ndarray | None = None,
    window: int = DEFAULT_WINDOW,
    route_index: np.ndarray | None = None,
) -> RouteProjection:
    """Project one point per route, `points [R, 2]` m -> Frenet on that route.

    With `seg_hint [R]` only segments `hint-1 .. hint+window-1` are searched (O(window));
    without, all segments (O(K)). `route_index [Q]` (optional) maps Q query points to route
    rows (then `points` is `[Q, 2]`), so many agents can share one route without copies.
    Routes without segments give finite zeros. The kernel: `kernels.project_point`.
    """
    done = _project_flat(routes, points, seg_hint, window, route_index)
    if done is None:
        p = np.asarray(points, dtype=np.float64)
        z = np.zeros(p.shape[0])
        return RouteProjection(z, z.copy(), z.copy(), z.copy(), np.zeros(p.shape[0], np.int64),
                               p.copy())
    p, rows, s, d, f, lo = done
    pk = routes.packed
    t = s - pk.s0.take(f)
    foot = np.stack([pk.ax.take(f) + t * pk.ux.take(f), pk.ay.take(f) + t * pk.uy.take(f)], 1)
    has = routes.num_segments[rows] > 0
    return RouteProjection(
        s=np.where(has, s, 0.0),
        d=np.where(has, d, 0.0),
        heading=pk.heading.take(f),
        curvature=pk.curvature.take(f),
        seg=f - lo,
        foot=np.where(has[:, None], foot, p),
    )


def arc_length_on_routes(
    routes: RouteBatch,
    points: np.ndarray,
    seg_hint: np.ndarray | None = None,
    window: int = DEFAULT_WINDOW,
    route_index: np.ndarray | None = None,
) -> np.ndarray:
    """`[Q]` m: `project_on_routes(...).s` alone (arguments as there), without the other
    fields' arrays."""
    done = _project_flat(routes, points, seg_hint, window, route_index)
    if done is None:
        return np.zeros(np.asarray(points).shape[0])
    _, rows, s, _, _, _ = done
    return np.where(routes.num_segments[rows] > 0, s, 0.0)


def locate_on_routes(
    routes: RouteBatch,
    s: np.ndarray,
    seg_hint: np.ndarray | None = None,
    window: int = DEFAULT_WINDOW,
    route_index: np.ndarray | None = None,
) -> np.ndarray:
    """`[R]` int: the segment holding arc length `s [R]` m (first/last segment beyond the ends).

    With `seg_hint`, walks from the hint (at most `window` segments, usually 0 or 1), then
    falls back to a full search for rows still unresolved; the result is exact either way.
    The kernel: `kernels.locate`.
    """
    s = np.ascontiguousarray(s, dtype=np.float64).reshape(-1)
    q = s.shape[0]
    rows = _rows(routes, q, route_index)
    if routes.seg_length.shape[1] == 0 or q == 0:
        return np.zeros(q, np.int64)
    pk = routes.packed
    lo = pk.lo[rows]
    f = np.empty(q, np.int64)
    walk = 0 if seg_hint is None else int(window)  # no hint: the full search at once
    kernels.locate_points(s, pk.s0, pk.ln, lo, pk.hi[rows], _hints(pk, rows, seg_hint), walk, f)
    return f - lo


def frenet_to_cartesian(
    routes: RouteBatch,
    s: np.ndarray,
    d: np.ndarray | None = None,
    seg_hint: np.ndarray | None = None,
    window: int = DEFAULT_WINDOW,
    route_index: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frenet `(s [R], d [R])` m on each route -> `(xy [R, 2] m, heading [R] rad, seg [R])`.

    `xy = a_j + (s - s_j) u_j + d n_j` on the segment j holding s (piecewise-linear centre
    line; beyond the route ends the end segments extrapolate), `n` = left normal.
    """
    s = np.asarray(s, dtype=np.float64).reshape(-1)
    q = s.shape[0]
    rows = _rows(routes, q, route_index)
    seg = locate_on_routes(routes, s, seg_hint, window, rows)
    if routes.seg_length.shape[1] == 0:
        return np.zeros((q, 2)), np.zeros(q), seg
    pk = routes.packed
    f = pk.lo[rows] + seg
    ux, uy = pk.ux.take(f), pk.uy.take(f)
    ds = s - pk.s0.take(f)  # xy = a + (s - s0) u  (`kernels.place`)
    x, y = pk.ax.take(f) + ds * ux, pk.ay.take(f) + ds * uy
    if d is not None:
        dd = np.asarray(d, dtype=np.float64).reshape(q)
        x = x - dd * uy  # + d n, n = (-u_y, u_x) the left normal
        y = y + dd * ux
    return np.stack([x, y], axis=1), pk.heading.take(f), seg


def point_on_routes(
    routes: RouteBatch,
    s: np.ndarray,
    seg_hint: np.ndarray | None = None,
    route_index: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Centre-line point at arc length `s [R]` m: `(xy [R, 2] m, heading [R] rad)`."""
    xy, h, _ = frenet_to_cartesian(routes, s, None, seg_hint, route_index=route_index)
    return xy, h
