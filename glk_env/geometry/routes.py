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

import weakref
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "DEFAULT_WINDOW",
    "RouteBatch",
    "RouteProjection",
    "clamped_sq_distance",
    "frenet_to_cartesian",
    "locate_on_routes",
    "point_on_routes",
    "project_on_routes",
]

DEFAULT_WINDOW = 2  # segments searched from the hint on (one behind it is searched too)
TIE_TOLERANCE_M2 = 1e-9  # squared distances this close count as a tie (the later segment wins)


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


class _Flat:
    """Segment-aligned flat copies of a RouteBatch (1-D takes are the fastest gathers).

    Segment j of route row r sits at `r * (K - 1) + j`.
    """

    def __init__(self, routes: RouteBatch) -> None:
        kseg = routes.seg_length.shape[1]
        self.kseg = kseg
        self.ax = np.ascontiguousarray(routes.vertices[:, :kseg, 0]).reshape(-1)
        self.ay = np.ascontiguousarray(routes.vertices[:, :kseg, 1]).reshape(-1)
        self.ux = np.ascontiguousarray(routes.seg_dir[..., 0]).reshape(-1)
        self.uy = np.ascontiguousarray(routes.seg_dir[..., 1]).reshape(-1)
        self.ln = np.ascontiguousarray(routes.seg_length).reshape(-1)
        self.s0 = np.ascontiguousarray(routes.s[:, :kseg]).reshape(-1)
        self.s1 = self.s0 + self.ln
        self.last = np.maximum(routes.num_segments - 1, 0)
        self._packs: tuple[np.ndarray, np.ndarray] | None = None
        self._planes: tuple[np.ndarray, np.ndarray] | None = None

    def packs(self) -> tuple[np.ndarray, np.ndarray]:
        """Row-packed copies for the rollout kernel (one gather fetches a segment's data).

        `cand [F, 5]`: ax, ay, ux, uy, length (the clamped-distance test of a candidate).
        `sel [F, 9]`: ax, ay, ux, uy, s0, lo, hi, s1x, s0x for the chosen segment, where
        the foot parameter is clipped to `[lo, hi]` (`-inf` on a route's first segment,
        `+inf` on its last: the ends extrapolate) and `s0x <= s < s1x` is the arc-length
        range owned by the segment (open-ended at the route's first / last segment).
        """
        if self._packs is None:
            kseg = self.kseg
            seg = np.tile(np.arange(kseg), self.last.shape[0])
            last = np.repeat(self.last, kseg)
            first_seg, last_seg = seg == 0, seg >= last
            cand = np.stack([self.ax, self.ay, self.ux, self.uy, self.ln], axis=1)
            sel = np.stack(
                [
                    self.ax,
                    self.ay,
                    self.ux,
                    self.uy,
                    self.s0,
                    np.where(first_seg, -np.inf, 0.0),
                    np.where(last_seg, np.inf, self.ln),
                    np.where(last_seg, np.inf, self.s1),
                    np.where(first_seg, -np.inf, self.s0),
                ],
                axis=1,
            )
            self._packs = (cand, sel)
        return self._packs

    def planes(self) -> tuple[np.ndarray, np.ndarray]:
        """`packs` transposed to contiguous `[5, F]` and `[9, F]` planes (for large batches)."""
        if self._planes is None:
            cand, sel = self.packs()
            self._planes = (np.ascontiguousarray(cand.T), np.ascontiguousarray(sel.T))
        return self._planes


_FLAT: weakref.WeakKeyDictionary[RouteBatch, _Flat] = weakref.WeakKeyDictionary()


def _flat(routes: RouteBatch) -> _Flat:
    hit = _FLAT.get(routes)
    if hit is None:
        hit = _Flat(routes)
        _FLAT[routes] = hit
    return hit


def clamped_sq_distance(
    px: np.ndarray,
    py: np.ndarray,
    ax: np.ndarray,
    ay: np.ndarray,
    ux: np.ndarray,
    uy: np.ndarray,
    ln: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Points `(px, py)` (m) against candidate segments (start `a`, unit tangent `u`,
    length `ln`), in any layout that broadcasts: e.g. points `[R, 1]` against `[R, W]`
    candidates, or points `[R]` against `[W, R]` planes.

    Returns `(rx, ry, along, d2)` in the candidates' shape: the offset from each segment start
    (m), the unclamped along-track coordinate (m) and the squared distance to the clamped foot
    point (m^2). In-place ufuncs: this is the hot loop of every rollout step.
    """
    rx = px - ax
    ry = py - ay
    along = rx * ux
    along += ry * uy
    tc = np.maximum(along, 0.0)
    np.minimum(tc, ln, out=tc)
    ex = rx - tc * ux
    ey = ry - tc * uy
    ex *= ex
    ey *= ey
    ex += ey
    return rx, ry, along, ex


def _project_window(
    fl: _Flat,
    base: np.ndarray,
    last: np.ndarray,
    p: np.ndarray,
    hint: np.ndarray,
    window: int,
) -> tuple[np.ndarray, ...]:
    """Windowed projection kernel: candidates hint-1 .. hint+window-1, clamped to the route.

    Returns s, d, flat segment index, route segment index, ux, uy (tangent of the segment).
    Clamping only duplicates candidates, which cannot change the argmin.
    """
    q = p.shape[0]
    cand = hint[:, None] + np.arange(-1, window)
    np.maximum(cand, 0, out=cand)
    np.minimum(cand, last[:, None], out=cand)
    cand += base[:, None]
    ax, ay = fl.ax.take(cand), fl.ay.take(cand)
    ux, uy = fl.ux.take(cand), fl.uy.take(cand)
    ln = fl.ln.take(cand)
    rx, ry, along, ex = clamped_sq_distance(p[:, 0:1], p[:, 1:2], ax, ay, ux, uy, ln)
    # A tie with the next candidate (the outer wedge of a vertex, where both neighbours clamp
    # to it) goes to the later segment, so the lane heading does not depend on rounding.
    # Only the adjacent candidate is considered: a route may pass the same place twice.
    w = cand.shape[1]
    sel = np.arange(0, q * w, w) + np.argmin(ex, axis=1)
    flat_d2 = ex.reshape(-1)
    nxt = np.minimum(sel + 1, np.arange(w - 1, q * w, w))
    sel += flat_d2.take(nxt) <= flat_d2.take(sel) + TIE_TOLERANCE_M2
    sel = np.minimum(sel, nxt)
    f = cand.reshape(-1).take(sel)
    seg = f - base
    al = along.reshape(-1).take(sel)
    cx, cy = ux.reshape(-1).take(sel), uy.reshape(-1).take(sel)
    rxs, rys = rx.reshape(-1).take(sel), ry.reshape(-1).take(sel)
    # Clamp the foot to the segment, except before the first / past the last (extrapolate).
    t = np.where(seg == 0, al, np.maximum(al, 0.0))
    t = np.where(seg >= last, t, np.minimum(t, fl.ln.take(f)))
    d = cx * rys - cy * rxs  # d = cross(u, p - a), left positive
    return fl.s0.take(f) + t, d, f, seg, cx, cy


def _locate_walk(
    fl: _Flat,
    base: np.ndarray,
    last: np.ndarray,
    s: np.ndarray,
    hint: np.ndarray,
    max_steps: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Segment holding s by walking from the hint; unresolved rows get `-1` in `seg`."""
    seg = np.minimum(np.maximum(hint, 0), last)
    f = base + seg
    fwd = (s >= fl.s1.take(f)) & (seg < last)
    back = (s < fl.s0.take(f)) & (seg > 0)
    move = fwd | back
    if not move.any():
        return seg, f
    seg = seg + fwd - back
    todo = np.flatnonzero(move)
    for _ in range(max(max_steps, 1) - 1):
        sg, b, sv = seg[todo], base[todo], s[todo]
        ff = b + sg
        fw = (sv >= fl.s1.take(ff)) & (sg < last[todo])
        bk = (sv < fl.s0.take(ff)) & (sg > 0)
        mv = fw | bk
        if not mv.any():
            return seg, base + seg
        seg[todo] = sg + fw - bk
        todo = todo[mv]
    sg, b, sv = seg[todo], base[todo], s[todo]
    ff = b + sg
    bad = ((sv >= fl.s1.take(ff)) & (sg < last[todo])) | ((sv < fl.s0.take(ff)) & (sg > 0))
    seg[todo[bad]] = -1
    return seg, base + seg


def _locate_full(routes: RouteBatch, rows: np.ndarray, s: np.ndarray) -> np.ndarray:
    kseg = routes.seg_length.shape[1]
    last = np.maximum(routes.num_segments[rows] - 1, 0)
    # Number of interior segment starts (1..nseg-1) at or below s.
    starts = routes.s[rows, 1:kseg]
    inner = np.arange(1, kseg)[None, :] <= last[:, None]
    return np.minimum(((starts <= s[:, None]) & inner).sum(1), last).astype(np.int64)


def _locate(
    routes: RouteBatch,
    fl: _Flat,
    rows: np.ndarray,
    base: np.ndarray,
    last: np.ndarray,
    s: np.ndarray,
    hint: np.ndarray,
    window: int,
) -> tuple[np.ndarray, np.ndarray]:
    seg, f = _locate_walk(fl, base, last, s, hint, window)
    redo = np.flatnonzero(seg < 0)
    if redo.size:
        seg[redo] = _locate_full(routes, rows[redo], s[redo])
        f[redo] = base[redo] + seg[redo]
    return seg, f


def _place(fl: _Flat, f: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, ...]:
    """Point at arc length s on flat segment f (extended as a line) and its unit tangent."""
    ux, uy = fl.ux.take(f), fl.uy.take(f)
    ds = s - fl.s0.take(f)
    return fl.ax.take(f) + ds * ux, fl.ay.take(f) + ds * uy, ux, uy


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
    Routes without segments give finite zeros.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"points must have shape [R, 2], got {p.shape}")
    if int(window) < 1:
        raise ValueError(f"window must be >= 1, got {window!r}")
    q = p.shape[0]
    rows = _rows(routes, q, route_index)
    kseg = routes.seg_length.shape[1]
    if q == 0 or kseg == 0:
        z = np.zeros(q)
        return RouteProjection(z, z.copy(), z.copy(), z.copy(), np.zeros(q, np.int64), p.copy())
    fl = _flat(routes)
    base = rows * kseg
    last = fl.last[rows]
    if seg_hint is None:
        hint, win = np.zeros(q, np.int64), kseg  # the whole route
    else:
        hint, win = np.asarray(seg_hint, dtype=np.int64).reshape(q), int(window)
    s, d, f, seg, ux, uy = _project_window(fl, base, last, p, hint, win)
    t = s - fl.s0.take(f)
    has = routes.num_segments[rows] > 0
    foot = np.stack([fl.ax.take(f) + t * ux, fl.ay.take(f) + t * uy], axis=1)
    return RouteProjection(
        s=np.where(has, s, 0.0),
        d=np.where(has, d, 0.0),
        heading=routes.seg_heading.reshape(-1).take(f),
        curvature=routes.seg_curvature.reshape(-1).take(f),
        seg=seg,
        foot=np.where(has[:, None], foot, p),
    )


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
    """
    s = np.asarray(s, dtype=np.float64).reshape(-1)
    q = s.shape[0]
    rows = _rows(routes, q, route_index)
    kseg = routes.seg_length.shape[1]
    if kseg == 0 or q == 0:
        return np.zeros(q, np.int64)
    if seg_hint is None:
        return _locate_full(routes, rows, s)
    fl = _flat(routes)
    hint = np.asarray(seg_hint, dtype=np.int64).reshape(q)
    seg, _ = _locate(routes, fl, rows, rows * kseg, fl.last[rows], s, hint, int(window))
    return seg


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
    kseg = routes.seg_length.shape[1]
    if kseg == 0:
        return np.zeros((q, 2)), np.zeros(q), seg
    f = rows * kseg + seg
    x, y, ux, uy = _place(_flat(routes), f, s)
    if d is not None:
        dd = np.asarray(d, dtype=np.float64).reshape(q)
        x = x - dd * uy  # + d n, n = (-u_y, u_x) the left normal
        y = y + dd * ux
    return np.stack([x, y], axis=1), routes.seg_heading.reshape(-1).take(f), seg


def point_on_routes(
    routes: RouteBatch,
    s: np.ndarray,
    seg_hint: np.ndarray | None = None,
    route_index: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Centre-line point at arc length `s [R]` m: `(xy [R, 2] m, heading [R] rad)`."""
    xy, h, _ = frenet_to_cartesian(routes, s, None, seg_hint, route_index=route_index)
    return xy, h
