"""Leader detection: for every follower row (an agent on one route), the nearest agent ahead.

A candidate j leads follower row r (agent i on route r) when, with j's centre projected onto
route r (Frenet `s_j`, lateral distance `d_j`, route heading `theta_r(s_j)` there):

    0 < s_j - s_i <= lookahead                        (ahead, within `lookahead` m, centres)
    |d_j| <= lateral_tol                               (on the follower's lane, m)
    |wrap(psi_j - theta_r(s_j))| <= heading_tol        (driving the same way, rad)

and is the one with the smallest `s_j - s_i`. The bumper-to-bumper gap is
`gap = (s_j - s_i) - (length_i + length_j) / 2`, with `default_length` (4.5 m) for a NaN size;
it can be negative when boxes overlap (the IDM floors it).

Why geometry and not lane ids: lanes derived from tracks (CitySim) are whole paths that overlap
on their shared approach, so two cars queued on one approach may be associated with different
"lanes"; projecting the candidate onto the follower's route finds the leader either way,
including through successors (the route chains them) and on whichever branch is followed.

Cost: candidate pairs come from a KD-tree over agent positions (every pair within
`lookahead + lateral_tol` m, as arc length along a route is never shorter than the straight
distance), are pruned by the bounding box of the follower's route window (grown by
`lateral_tol`; exact, it only drops pairs that cannot pass), then each pair is projected onto
the follower's route over the route segments that cover `[s_i - 1 m, s_i + lookahead]` (a
window per row, so O(pairs x window), not O(N^2 K)).
Pairs are processed in chunks of at most `_CHUNK` (pair x segment) entries.

`nearest_ahead` is the pure selection on given Frenet coordinates (any source);
`find_leaders_reference` does the geometry on a `RouteBatch` in numpy, as described above (the
readable spec). `find_leaders` runs the same selection as one numba kernel (default,
`backend="numba"`): per row, the candidates within reach come from the agents sorted by x,
then the same box prefilter, the window projection through `glk_env.geometry.kernels` and the
same admissibility test, so the leaders and gaps are the reference's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

from glk_env.geometry.kernels import LOWER_INDEX_TIES, locate, project_point
from glk_env.geometry.routes import RouteBatch, locate_on_routes

__all__ = [
    "DEFAULT_HEADING_TOL",
    "DEFAULT_LATERAL_TOL",
    "DEFAULT_LOOKAHEAD",
    "DEFAULT_VEHICLE_LENGTH",
    "Leaders",
    "find_leaders",
    "find_leaders_reference",
    "nearest_ahead",
    "vehicle_lengths",
]

DEFAULT_LOOKAHEAD = 60.0  # m, centre to centre along the follower's route
DEFAULT_LATERAL_TOL = 1.5  # m, |d| of the leader's centre from the follower's route
DEFAULT_HEADING_TOL = np.pi / 4  # rad
DEFAULT_VEHICLE_LENGTH = 4.5  # m, used where a size is NaN
_CHUNK = 1 << 21


@dataclass(frozen=True)
class Leaders:
    """The leader of each of R follower rows.

    Attributes:
        leader: `[R]` int agent index of the leader, -1 where none.
        gap: `[R]` m bumper-to-bumper gap (+inf where none; may be < 0 on overlap).
        ds: `[R]` m centre-to-centre arc length along the follower's route (+inf where none).
    """

    leader: np.ndarray
    gap: np.ndarray
    ds: np.ndarray

    @property
    def has_leader(self) -> np.ndarray:
        """`[R]` bool."""
        return self.leader >= 0


def vehicle_lengths(size: np.ndarray, default_length: float = DEFAULT_VEHICLE_LENGTH) -> np.ndarray:
    """`[N]` m, the length column of `size [N, 2]` with `default_length` where NaN or <= 0."""
    length = np.asarray(size, dtype=np.float64).reshape(-1, 2)[:, 0]
    return np.where(np.isfinite(length) & (length > 0), length, default_length)


def _check(name: str, value: float) -> float:
    v = float(value)
    if not (np.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return v


def nearest_ahead(
    num_rows: int,
    row: np.ndarray,
    candidate: np.ndarray,
    ds: np.ndarray,
    d: np.ndarray,
    heading_diff: np.ndarray,
    half_lengths: np.ndarray,
    *,
    lookahead: float = DEFAULT_LOOKAHEAD,
    lateral_tol: float = DEFAULT_LATERAL_TOL,
    heading_tol: float = DEFAULT_HEADING_TOL,
) -> Leaders:
    """Pick each row's leader among candidate pairs given in Frenet coordinates.

    Args:
        num_rows: R.
        row: `[Q]` int follower row of each pair.
        candidate: `[Q]` int candidate agent index.
        ds: `[Q]` m, candidate's arc length minus the follower's, along the follower's route.
        d: `[Q]` m, candidate's lateral offset from the follower's route.
        heading_diff: `[Q]` rad, candidate heading minus route heading (wrapped or not).
        half_lengths: `[Q]` m, (follower length + candidate length) / 2.

    Returns:
        `Leaders` of the R rows: the admissible pair (see module docstring) of smallest `ds`.
    """
    lookahead = _check("lookahead", lookahead)
    lateral_tol = _check("lateral_tol", lateral_tol)
    heading_tol = _check("heading_tol", heading_tol)
    row = np.asarray(row, dtype=np.int64).reshape(-1)
    q = row.shape[0]
    candidate = np.asarray(candidate, dtype=np.int64).reshape(q)
    ds = np.asarray(ds, dtype=np.float64).reshape(q)
    d = np.asarray(d, dtype=np.float64).reshape(q)
    dh = (np.asarray(heading_diff, dtype=np.float64).reshape(q) + np.pi) % (2 * np.pi) - np.pi
    half = np.asarray(half_lengths, dtype=np.float64).reshape(q)
    ok = (
        (ds > 0)
        & (ds <= lookahead)
        & (np.abs(d) <= lateral_tol)
        & (np.abs(dh) <= heading_tol)
        & np.isfinite(ds)
    )
    leader = np.full(num_rows, -1, dtype=np.int64)
    best_ds = np.full(num_rows, np.inf)
    gap = np.full(num_rows, np.inf)
    if np.any(ok):
        r, c, s, h = row[ok], candidate[ok], ds[ok], half[ok]
        order = np.lexsort((c, s, r))  # by row, then nearest (ties: lowest index)
        r, c, s, h = r[order], c[order], s[order], h[order]
        first = np.ones(r.shape[0], dtype=bool)
        first[1:] = r[1:] != r[:-1]
        leader[r[first]] = c[first]
        best_ds[r[first]] = s[first]
        # gap = (s_j - s_i) - (length_i + length_j) / 2
        gap[r[first]] = s[first] - h[first]
    return Leaders(leader=leader, gap=gap, ds=best_ds)


def _pair_frenet(
    routes: RouteBatch, prow: np.ndarray, points: np.ndarray, lo: np.ndarray, width: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project `points [Q, 2]` onto routes `prow [Q]` over segments `lo .. lo + width - 1`.

    Returns `(s [Q] m, d [Q] m (distance to the chosen, end-extrapolated segment, signed left
    positive), theta [Q] rad)`. Route ends extrapolate as in `project_on_routes`.
    """
    nseg = routes.num_segments[prow]
    cand = lo[:, None] + np.arange(width)
    ok = cand < nseg[:, None]
    cand = np.minimum(cand, np.maximum(nseg - 1, 0)[:, None])
    rr = prow[:, None]
    a = routes.vertices[rr, cand]  # [Q, W, 2]
    h = routes.seg_heading[rr, cand]
    ln = routes.seg_length[rr, cand]
    ux, uy = np.cos(h), np.sin(h)
    rx = points[:, None, 0] - a[..., 0]
    ry = points[:, None, 1] - a[..., 1]
    along = rx * ux + ry * uy
    tc = np.clip(along, 0.0, ln)
    dist2 = np.where(ok, (rx - tc * ux) ** 2 + (ry - tc * uy) ** 2, np.inf)
    j = np.argmin(dist2, axis=1)
    qq = np.arange(prow.shape[0])
    seg = cand[qq, j]
    lo_t = np.where(seg == 0, -np.inf, 0.0)
    hi_t = np.where(seg >= nseg - 1, np.inf, ln[qq, j])
    t = np.clip(along[qq, j], lo_t, hi_t)
    cx, cy = ux[qq, j], uy[qq, j]
    px = rx[qq, j] - t * cx
    py = ry[qq, j] - t * cy
    # |d| is the distance to the (extrapolated) segment; its sign is cross(u, p - a).
    sign = np.where(cx * ry[qq, j] - cy * rx[qq, j] >= 0, 1.0, -1.0)
    d = sign * np.hypot(px, py)
    s = routes.s[prow, seg] + t
    return s, d, h[qq, j]


def _window_boxes(
    routes: RouteBatch, seg_lo: np.ndarray, width: int, reach: float
) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned boxes `([R, 2], [R, 2])` m of each row's window segments.

    A window starting on the route's first segment or ending on its last is extended by
    `reach` m along that segment (where `_pair_frenet` extrapolates).
    """
    r = routes.num_routes
    nseg = routes.num_segments
    last_v = np.maximum(routes.num_vertices - 1, 0)
    vidx = np.minimum(seg_lo[:, None] + np.arange(width + 1), last_v[:, None])
    pts = routes.vertices[np.arange(r)[:, None], vidx]  # [R, W + 1, 2]
    lo = pts.min(axis=1)
    hi = pts.max(axis=1)
    rr = np.arange(r)
    h0 = routes.seg_heading[rr, 0]
    first_ext = routes.vertices[rr, 0] - reach * np.stack([np.cos(h0), np.sin(h0)], 1)
    hl = routes.seg_heading[rr, np.maximum(nseg - 1, 0)]
    last_ext = routes.vertices[rr, last_v] + reach * np.stack([np.cos(hl), np.sin(hl)], 1)
    at_start = (seg_lo == 0)[:, None]
    at_end = (seg_lo + width - 1 >= nseg - 1)[:, None]
    lo = np.where(at_start, np.minimum(lo, first_ext), lo)
    hi = np.where(at_start, np.maximum(hi, first_ext), hi)
    lo = np.where(at_end, np.minimum(lo, last_ext), lo)
    hi = np.where(at_end, np.maximum(hi, last_ext), hi)
    return lo, hi


def _candidate_pairs(
    p: np.ndarray, idx: np.ndarray, row_agent: np.ndarray, reach: float
) -> tuple[np.ndarray, np.ndarray] | None:
    """`(row [Q], candidate [Q])`: every row paired with every valid agent within `reach` m of
    its follower (KD-tree pairs of the valid agents `idx`, both orders); None when none."""
    tree = cKDTree(p[idx])
    pairs = tree.query_pairs(reach, output_type="ndarray")
    if pairs.shape[0] == 0:
        return None
    a_f = np.concatenate([idx[pairs[:, 0]], idx[pairs[:, 1]]])
    a_c = np.concatenate([idx[pairs[:, 1]], idx[pairs[:, 0]]])
    order = np.argsort(row_agent, kind="stable")
    rows_sorted = order
    agent_sorted = row_agent[order]
    start = np.searchsorted(agent_sorted, a_f, side="left")
    stop = np.searchsorted(agent_sorted, a_f, side="right")
    count = stop - start
    keep = count > 0
    a_f, a_c, start, count = a_f[keep], a_c[keep], start[keep], count[keep]
    if a_f.size == 0:
        return None
    rep = np.repeat(np.arange(a_f.size), count)
    offs = np.arange(rep.size) - np.repeat(np.cumsum(count) - count, count)
    prow = rows_sorted[start[rep] + offs]
    cand = a_c[rep]
    return prow, cand


def find_leaders_reference(
    routes: RouteBatch,
    row_agent: np.ndarray,
    row_s: np.ndarray,
    position: np.ndarray,
    heading: np.ndarray,
    length: np.ndarray,
    valid: np.ndarray | None = None,
    *,
    seg_hint: np.ndarray | None = None,
    lookahead: float = DEFAULT_LOOKAHEAD,
    lateral_tol: float = DEFAULT_LATERAL_TOL,
    heading_tol: float = DEFAULT_HEADING_TOL,
) -> Leaders:
    """Leaders of R follower rows among N agents.

    Args:
        routes: R routes, row r followed by agent `row_agent[r]`.
        row_agent: `[R]` int agent index of each row.
        row_s: `[R]` m, the follower's arc length on its route.
        position: `[N, 2]` m agent centres.
        heading: `[N]` rad.
        length: `[N]` m (see `vehicle_lengths` for NaN sizes).
        valid: `[N]` bool, invalid agents never lead (default all valid).
        seg_hint: `[R]` route segment near `row_s` (speeds up locating it), or None.
        lookahead, lateral_tol, heading_tol: see the module docstring (m, m, rad).

    Returns:
        `Leaders` of the R rows (agent indices into the N agents; never the row's own agent).

    The readable numpy reference of `find_leaders` (KD-tree pairs, box prefilter, chunked
    window projection); the compiled kernel must equal it.
    """
    lookahead = _check("lookahead", lookahead)
    lateral_tol = _check("lateral_tol", lateral_tol)
    heading_tol = _check("heading_tol", heading_tol)
    p = np.asarray(position, dtype=np.float64).reshape(-1, 2)
    n = p.shape[0]
    r = routes.num_routes
    row_agent = np.asarray(row_agent, dtype=np.int64).reshape(r)
    row_s = np.asarray(row_s, dtype=np.float64).reshape(r)
    heading = np.asarray(heading, dtype=np.float64).reshape(n)
    length = np.asarray(length, dtype=np.float64).reshape(n)
    valid = np.ones(n, dtype=bool) if valid is None else np.asarray(valid, dtype=bool).reshape(n)
    empty = nearest_ahead(r, np.zeros(0, np.int64), np.zeros(0, np.int64), *(np.zeros(0),) * 4,
                          lookahead=lookahead, lateral_tol=lateral_tol, heading_tol=heading_tol)
    idx = np.flatnonzero(valid)
    if r == 0 or idx.size < 2 or routes.seg_length.shape[1] == 0:
        return empty
    pairs = _candidate_pairs(p, idx, row_agent, lookahead + lateral_tol)
    if pairs is None:
        return empty
    prow, cand = pairs
    # The segment window of each row covering [s - 1 m, s + lookahead + lateral_tol].
    seg_lo = locate_on_routes(routes, row_s - 1.0, seg_hint)
    seg_hi = locate_on_routes(routes, row_s + lookahead + lateral_tol, seg_lo)
    width = int(np.max(seg_hi - seg_lo)) + 1 if r else 1
    # Cheap exact prefilter: a candidate within lateral_tol of the window's segments lies in
    # the window's bounding box grown by lateral_tol (route ends extrapolate, so the two end
    # segments are stretched by the reach first). Parallel lanes drop out here.
    lo_box, hi_box = _window_boxes(routes, seg_lo, width, lookahead + lateral_tol)
    pc = p[cand]
    inside = np.all((pc >= lo_box[prow] - lateral_tol) & (pc <= hi_box[prow] + lateral_tol), axis=1)
    prow, cand = prow[inside], cand[inside]
    q = prow.shape[0]
    s_c = np.empty(q)
    d_c = np.empty(q)
    th_c = np.empty(q)
    step = max(1, _CHUNK // max(width, 1))
    for i in range(0, q, step):
        sl = slice(i, i + step)
        s_c[sl], d_c[sl], th_c[sl] = _pair_frenet(
            routes, prow[sl], p[cand[sl]], seg_lo[prow[sl]], width
        )
    half = 0.5 * (length[row_agent[prow]] + length[cand])
    return nearest_ahead(
        r, prow, cand, s_c - row_s[prow], d_c, heading[cand] - th_c, half,
        lookahead=lookahead, lateral_tol=lateral_tol, heading_tol=heading_tol,
    )


# ---------------------------------------------------------------------- compiled kernel
#
# The same selection as `find_leaders_reference`, one row at a time: the candidates within the
# reach (the KD-tree pairs) come from agents sorted by x (a strip |x_j - x_i| <= reach), then
# the box prefilter, the window projection of `_pair_frenet` and the admissibility test of
# `nearest_ahead`, keeping the nearest (ties: lowest index). Same window (the batch-wide
# width) and the same arithmetic, so the result equals the reference.


@njit(cache=True)
def _row_box(
    vertices: np.ndarray, seg_dir: np.ndarray, r: int, lo: int, width: int, nseg: int,
    reach: float,
) -> tuple[float, float, float, float]:
    """`_window_boxes` of one row: `(x_min, y_min, x_max, y_max)` m."""
    last_v = max(nseg, 0)  # num_vertices - 1
    x0 = y0 = np.inf
    x1 = y1 = -np.inf
    for k in range(width + 1):
        v = min(lo + k, last_v)
        x, y = vertices[r, v, 0], vertices[r, v, 1]
        x0, y0, x1, y1 = min(x0, x), min(y0, y), max(x1, x), max(y1, y)
    if lo == 0:  # the first segment extrapolates backwards
        x = vertices[r, 0, 0] - reach * seg_dir[r, 0, 0]
        y = vertices[r, 0, 1] - reach * seg_dir[r, 0, 1]
        x0, y0, x1, y1 = min(x0, x), min(y0, y), max(x1, x), max(y1, y)
    if lo + width - 1 >= nseg - 1:  # the last segment extrapolates forwards
        e = max(nseg - 1, 0)
        x = vertices[r, last_v, 0] + reach * seg_dir[r, e, 0]
        y = vertices[r, last_v, 1] + reach * seg_dir[r, e, 1]
        x0, y0, x1, y1 = min(x0, x), min(y0, y), max(x1, x), max(y1, y)
    return x0, y0, x1, y1


@njit(cache=True)
def _window_frenet(
    geo: tuple, lo: int, hi: int, first: int, width: int,  # type: ignore[type-arg]
    px: float, py: float,
) -> tuple[float, float, int]:
    """`_pair_frenet` of one point: `(s, d, flat segment)` on the route owning flat segments
    `lo .. hi`, over the window `first .. first + width - 1` (clamped to `hi`).

    `kernels.project_point` with the first-minimum rule picks the segment and the foot (the
    route's ends extrapolate); `d` is then, as in the reference, the signed distance to that
    foot (left positive), not the distance to the segment's line.
    """
    ax, ay, ux, uy, ln, s0 = geo
    s, cross, f, _ = project_point(px, py, ax, ay, ux, uy, ln, s0, lo, hi, first + 1,
                                   width - 1, LOWER_INDEX_TIES)
    t = s - s0[f]
    sign = 1.0 if cross >= 0 else -1.0
    return s, sign * np.hypot(px - ax[f] - t * ux[f], py - ay[f] - t * uy[f]), f


@njit(cache=True)
def _leaders_kernel(
    vertices: np.ndarray, num_vertices: np.ndarray, seg_dir: np.ndarray,
    geo: tuple, seg_heading: np.ndarray, lo: np.ndarray, hi: np.ndarray,  # type: ignore[type-arg]
    route: np.ndarray, row_agent: np.ndarray, row_s: np.ndarray, seg_lo: np.ndarray,
    width: int, position: np.ndarray, heading: np.ndarray, length: np.ndarray,
    valid: np.ndarray, lookahead: float, lateral_tol: float, heading_tol: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`(leader [R], gap [R], ds [R])`, see `find_leaders` (rows with agents `row_agent`
    on the batch rows `route [R]`; `lo, hi, seg_lo [R]` are per follower row)."""
    r_count = row_agent.shape[0]
    leader = np.full(r_count, -1, np.int64)
    gap = np.full(r_count, np.inf)
    best_ds = np.full(r_count, np.inf)
    reach = lookahead + lateral_tol
    idx = np.flatnonzero(valid)
    if idx.size < 2:
        return leader, gap, best_ds
    by_x = idx[np.argsort(position[idx, 0], kind="mergesort")]
    xs = position[by_x, 0]
    two_pi = 2.0 * np.pi
    for r in range(r_count):
        i = row_agent[r]
        if not valid[i]:
            continue
        nseg = max(num_vertices[route[r]] - 1, 0)
        bx0, by0, bx1, by1 = _row_box(vertices, seg_dir, route[r], seg_lo[r], width, nseg,
                                      reach)
        xi, yi = position[i, 0], position[i, 1]
        a = np.searchsorted(xs, xi - reach, side="left")
        b = np.searchsorted(xs, xi + reach, side="right")
        for q in range(a, b):
            j = by_x[q]
            px, py = position[j, 0], position[j, 1]
            if j == i or (px - xi) ** 2 + (py - yi) ** 2 > reach * reach:
                continue
            if (px < bx0 - lateral_tol or px > bx1 + lateral_tol
                    or py < by0 - lateral_tol or py > by1 + lateral_tol):
                continue
            s_j, d_j, f = _window_frenet(geo, lo[r], hi[r], lo[r] + seg_lo[r], width, px, py)
            ds = s_j - row_s[r]
            dh = (heading[j] - seg_heading[f] + np.pi) % two_pi - np.pi
            if not (ds > 0 and ds <= lookahead and abs(d_j) <= lateral_tol
                    and abs(dh) <= heading_tol and np.isfinite(ds)):
                continue
            if ds < best_ds[r] or (ds == best_ds[r] and j < leader[r]):
                best_ds[r] = ds
                leader[r] = j
                # gap = (s_j - s_i) - (length_i + length_j) / 2
                gap[r] = ds - 0.5 * (length[i] + length[j])
    return leader, gap, best_ds


def find_leaders(
    routes: RouteBatch,
    row_agent: np.ndarray,
    row_s: np.ndarray,
    position: np.ndarray,
    heading: np.ndarray,
    length: np.ndarray,
    valid: np.ndarray | None = None,
    *,
    seg_hint: np.ndarray | None = None,
    lookahead: float = DEFAULT_LOOKAHEAD,
    lateral_tol: float = DEFAULT_LATERAL_TOL,
    heading_tol: float = DEFAULT_HEADING_TOL,
    route_index: np.ndarray | None = None,
    backend: str = "numba",
) -> Leaders:
    """Leaders of R follower rows among N agents (arguments as `find_leaders_reference`).

    `route_index [R]` (optional): row r follows route `route_index[r]` of `routes` (shared
    route templates, e.g. a `LanePlan`'s), the same as `routes.take(route_index)` without
    the copy. `backend="numba"` runs the compiled kernel (one pass over rows, no pair
    arrays); `backend="numpy"` the reference. Both give the same leaders and gaps.
    `seg_hint` only speeds up the reference (the kernel locates the window by a direct
    count).
    """
    if backend not in ("numba", "numpy"):
        raise ValueError(f"backend must be 'numba' or 'numpy', got {backend!r}")
    kw = {"lookahead": lookahead, "lateral_tol": lateral_tol, "heading_tol": heading_tol}
    if backend == "numpy":
        if route_index is not None:
            routes = routes.take(route_index)
        return find_leaders_reference(
            routes, row_agent, row_s, position, heading, length, valid, seg_hint=seg_hint, **kw
        )
    lookahead = _check("lookahead", lookahead)
    lateral_tol = _check("lateral_tol", lateral_tol)
    heading_tol = _check("heading_tol", heading_tol)
    p = np.ascontiguousarray(position, dtype=np.float64).reshape(-1, 2)
    n = p.shape[0]
    if route_index is None:
        r = routes.num_routes
        route = np.arange(r, dtype=np.int64)
    else:
        route = np.ascontiguousarray(route_index, dtype=np.int64).reshape(-1)
        r = route.shape[0]
        if r and (route.min() < 0 or route.max() >= routes.num_routes):
            raise ValueError(f"find_leaders: route_index out of range for "
                             f"{routes.num_routes} routes")
    row_agent = np.asarray(row_agent, dtype=np.int64).reshape(r)
    row_s = np.asarray(row_s, dtype=np.float64).reshape(r)
    heading = np.asarray(heading, dtype=np.float64).reshape(n)
    length = np.asarray(length, dtype=np.float64).reshape(n)
    valid = np.ones(n, dtype=bool) if valid is None else np.asarray(valid, dtype=bool).reshape(n)
    if r == 0 or routes.seg_length.shape[1] == 0:
        return Leaders(np.full(r, -1, np.int64), np.full(r, np.inf), np.full(r, np.inf))
    pk = routes.packed
    geo = (pk.ax, pk.ay, pk.ux, pk.uy, pk.ln, pk.s0)
    lo, hi = pk.lo[route], pk.hi[route]
    seg_lo, width = _windows(pk.s0, pk.ln, lo, hi, row_s, lookahead + lateral_tol)
    leader, gap, ds = _leaders_kernel(
        routes.vertices, routes.num_vertices, routes.seg_dir, geo, pk.heading, lo, hi,
        route, row_agent, row_s, seg_lo, width, p, heading, length, valid, lookahead,
        lateral_tol, heading_tol,
    )
    return Leaders(leader=leader, gap=gap, ds=ds)


@njit(cache=True)
def _windows(
    s0: np.ndarray, ln: np.ndarray, lo: np.ndarray, hi: np.ndarray, row_s: np.ndarray,
    reach: float,
) -> tuple[np.ndarray, int]:
    """`(seg_lo [R], width)`: each row's window covers `[s - 1 m, s + reach]` (`seg_lo` counted
    from the row's first segment); `width` is the batch-wide maximum (as in the reference,
    whose window is one array width)."""
    r_count = row_s.shape[0]
    seg_lo = np.empty(r_count, np.int64)
    width = 1
    for r in range(r_count):
        first = locate(row_s[r] - 1.0, s0, ln, lo[r], hi[r], lo[r], 1)
        last = locate(row_s[r] + reach, s0, ln, lo[r], hi[r], first, 1)
        seg_lo[r] = first - lo[r]
        width = max(width, last - first + 1)
    return seg_lo, width
