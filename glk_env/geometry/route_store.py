"""Route enumeration through successors, and `RouteStore`: the routes of one map, kept.

A route of a start lane is a lane sequence from the start of that lane through successors
that covers a length (m): depth-first, straightest successor first, branching at forks; a
branch stops when its lanes cover the length, at a dead end, or after `_MAX_ROUTE_LANES`
lanes (so cycles terminate); at most `max_routes` sequences (`enumerate_routes`).

The depth-first search compares lengths only with the lanes' cumulative lengths, so its
result is constant on intervals `(lo, hi]` of the asked length: every comparison
`covered >= length` it made has the same outcome there. A `RouteStore` (held by a
`glk_env.geometry.MapIndex`) keeps each enumeration with its interval, and every route it
ever returned as one row of an append-only `RouteBatch` (`RouteStore.batch`), so
consecutive scenes share one batch. The intervals of each `max_routes` are packed into flat
tables that a compiled lookup (`_route_rows`) reads: the rows of a plan cost no Python loop
unless a (lane, length) was never asked before.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from glk_env.geometry.lane_map import LaneMap
from glk_env.geometry.projection import lane_segment_offsets
from glk_env.geometry.routes import RouteBatch

__all__ = ["RouteStore", "build_route_templates", "build_routes", "enumerate_routes"]

_MAX_ROUTE_LANES = 64  # a route never chains more lanes (guards zero-length lane cycles)
_STORE_ROUTES = 2048  # routes kept in a store (it starts over beyond)

# one enumeration: the interval (lo, hi] of lengths it holds for, and its lane sequences
_Found = tuple[float, float, list[tuple[int, ...]]]
# packed lookup tables of one max_routes (see `RouteStore._tables`)
_Tables = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def _straightness_order(lane_map: LaneMap, off: np.ndarray, lane: int) -> tuple[int, ...]:
    """Successors of `lane` sorted by the heading change from its end (straightest first)."""
    nexts = lane_map.successors[lane]
    if off[lane + 1] == off[lane]:
        return tuple(nexts)
    h_end = lane_map.seg_heading[off[lane + 1] - 1]

    def key(j: int) -> float:
        if off[j + 1] == off[j]:
            return np.pi
        dh = (lane_map.seg_heading[off[j]] - h_end + np.pi) % (2 * np.pi) - np.pi
        return abs(float(dh))

    return tuple(sorted(nexts, key=key))


def _route_polyline(lane_map: LaneMap, seq: tuple[int, ...]) -> np.ndarray:
    parts = [lane_map.centerline(seq[0])]
    for j in seq[1:]:
        c = lane_map.centerline(j)
        if np.array_equal(parts[-1][-1], c[0]):
            c = c[1:]
        if c.shape[0]:
            parts.append(c)
    return np.concatenate(parts, axis=0)


def _frozen(routes: RouteBatch) -> RouteBatch:
    for field in routes.__dataclass_fields__:
        getattr(routes, field).flags.writeable = False  # shared between calls
    return routes


class RouteStore:
    """The routes of one `LaneMap`, enumerated once and kept (a `MapIndex` holds one).

    - `order[l]`: successors of lane l, straightest first (computed once per lane).
    - `found[(lane, max_routes)]`: enumerations with their exact intervals (module docstring).
    - `batch`: one `RouteBatch` of every route returned so far (append-only, frozen; a
      new batch object when a new route appears); `row[seq]` is a route's row in it.
    Beyond `_STORE_ROUTES` routes everything starts over (the numbers never depend on it).
    """

    def __init__(self, lane_map: LaneMap) -> None:
        self.lane_map = lane_map
        self.off = lane_segment_offsets(lane_map)
        self.off.flags.writeable = False
        self.lengths = [float(x) for x in np.asarray(lane_map.lengths, dtype=np.float64)]
        self.order: dict[int, tuple[int, ...]] = {}
        self._clear()

    def _clear(self) -> None:
        self.found: dict[tuple[int, int], list[_Found]] = {}
        self.row: dict[tuple[int, ...], int] = {}
        self.batch: RouteBatch | None = None
        self._packed: dict[int, _Tables] = {}

    def enumerate(self, lane: int, length: float, max_routes: int) -> list[tuple[int, ...]]:
        """`enumerate_routes` of one start lane, from the kept intervals when one holds."""
        entries = self.found.setdefault((lane, max_routes), [])
        for lo, hi, seqs in entries:
            if lo < length <= hi:
                return seqs
        seqs, lo, hi = self._search(lane, length, max_routes)
        entries.append((lo, hi, seqs))
        self._packed.pop(max_routes, None)
        return seqs

    def _search(
        self, lane: int, length: float, max_routes: int
    ) -> tuple[list[tuple[int, ...]], float, float]:
        """The depth-first search, and the interval `(lo, hi]` of lengths giving its result."""
        lo, hi = -np.inf, np.inf
        lengths = self.lengths
        out: list[tuple[int, ...]] = []
        stack: list[tuple[tuple[int, ...], float]] = [((lane,), lengths[lane])]
        while stack and len(out) < max_routes:
            seq, covered = stack.pop()
            if covered >= length:
                hi = min(hi, covered)
                out.append(seq)
                continue
            lo = max(lo, covered)
            if not self.lane_map.successors[seq[-1]] or len(seq) >= _MAX_ROUTE_LANES:
                out.append(seq)
                continue
            order = self.order.get(seq[-1])
            if order is None:
                order = _straightness_order(self.lane_map, self.off, seq[-1])
                self.order[seq[-1]] = order
            for j in reversed(order):  # stack: the straightest is popped first
                stack.append(((*seq, j), covered + lengths[j]))
        return out, lo, hi

    def _store(self, seqs: list[tuple[int, ...]]) -> bool:
        """Give every sequence a row of `batch`; False (nothing stored) when full."""
        new = [q for q in dict.fromkeys(seqs) if q not in self.row]
        if not new:
            return True
        if len(self.row) + len(new) > _STORE_ROUTES and self.row:
            return False
        for q in new:
            self.row[q] = len(self.row)
        lines = [_route_polyline(self.lane_map, q) for q in new]
        grown = (RouteBatch.from_polylines(lines, new) if self.batch is None
                 else self.batch.extended(lines, new))
        self.batch = _frozen(grown)
        return True

    def _tables(self, max_routes: int) -> _Tables | None:
        """Flat lookup tables of `max_routes` (None when the store had to start over):
        `entry_start [L + 1]` (lane l owns entries `entry_start[l]:entry_start[l+1]`),
        `lo, hi [E]` m (the interval), `first, count [E]` (its routes' slice of `rows`),
        `rows [sum count]` int rows of `batch`."""
        hit = self._packed.get(max_routes)
        if hit is not None:
            return hit
        per_lane: list[list[_Found]] = [[] for _ in range(self.lane_map.num_lanes)]
        for (lane, m), entries in self.found.items():
            if m == max_routes:
                per_lane[lane] = entries
        flat = [e for entries in per_lane for e in entries]
        if not self._store([q for _, _, seqs in flat for q in seqs]):
            self._clear()
            return None
        count = np.array([len(seqs) for _, _, seqs in flat], dtype=np.int64)
        hit = (
            np.concatenate([[0], np.cumsum([len(e) for e in per_lane])]).astype(np.int64),
            np.array([lo for lo, _, _ in flat], dtype=np.float64),
            np.array([hi for _, hi, _ in flat], dtype=np.float64),
            (np.cumsum(count) - count).astype(np.int64),
            count,
            np.array([self.row[q] for _, _, seqs in flat for q in seqs], dtype=np.int64),
        )
        self._packed[max_routes] = hit
        return hit

    def table_rows(
        self, lane: np.ndarray, length: np.ndarray, max_routes: int
    ) -> tuple[RouteBatch, np.ndarray, np.ndarray, np.ndarray]:
        """`build_route_templates` of checked queries (lanes with a segment, lengths >= 0)."""
        for _ in range(5):  # a miss enumerates and repacks; a full store starts over once
            tables = self._tables(max_routes)
            if tables is None:
                continue
            missing, need, row_query, row_rank, row_route = _route_rows(
                lane, length, self.lane_map.num_lanes, *tables)
            if missing.shape[0] == 0:
                assert self.batch is not None
                return self.batch, row_query, row_rank, row_route
            for l0, want in zip(missing.tolist(), need.tolist(), strict=True):
                self.enumerate(int(l0), float(want), max_routes)
        raise RuntimeError("RouteStore: the routes of one call exceed the store")


@njit(cache=True, nogil=True)
def _route_rows(
    lane: np.ndarray, length: np.ndarray, num_lanes: int, entry_start: np.ndarray,
    entry_lo: np.ndarray, entry_hi: np.ndarray, entry_first: np.ndarray,
    entry_count: np.ndarray, rows: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Rows of N queries from the packed intervals (`RouteStore._tables`).

    Each start lane's routes are those of the largest length any query on it asks.
    Returns `(missing, need, row_query, row_rank, row_route)`: when some lane has no
    interval holding its length, `missing` lists those lanes and `need` their lengths (m),
    and the rows are empty; else `missing` is empty.
    """
    n = lane.shape[0]
    want = np.zeros(num_lanes)  # per start lane, max(0, its queries' lengths)
    for i in range(n):
        want[lane[i]] = max(want[lane[i]], length[i])
    entry = np.full(num_lanes, -1, np.int64)
    n_missing = 0
    for i in range(n):
        l0 = lane[i]
        if entry[l0] != -1:
            continue
        entry[l0] = -2  # looked up: -2 = no interval holds it
        for e in range(entry_start[l0], entry_start[l0 + 1]):
            if entry_lo[e] < want[l0] <= entry_hi[e]:
                entry[l0] = e
                break
        n_missing += entry[l0] == -2
    if n_missing:
        missing = np.empty(n_missing, np.int64)
        need = np.empty(n_missing)
        k = 0
        for l0 in range(num_lanes):
            if entry[l0] == -2:
                missing[k], need[k] = l0, want[l0]
                k += 1
        z = np.empty(0, np.int64)
        return missing, need, z, z, z
    total = 0
    for i in range(n):
        total += entry_count[entry[lane[i]]]
    row_query = np.empty(total, np.int64)
    row_rank = np.empty(total, np.int64)
    row_route = np.empty(total, np.int64)
    r = 0
    for i in range(n):
        e = entry[lane[i]]
        for k in range(entry_count[e]):
            row_query[r], row_rank[r] = i, k
            row_route[r] = rows[entry_first[e] + k]
            r += 1
    return np.empty(0, np.int64), np.empty(0), row_query, row_rank, row_route


def _check_queries(
    lane_map: LaneMap, off: np.ndarray, lane: np.ndarray, length: np.ndarray, max_routes: int
) -> tuple[np.ndarray, np.ndarray]:
    """`(lane [N] int64, length [N] float64)`; ValueError naming the bad entry."""
    raw = np.asarray(lane).reshape(-1)
    if raw.size and raw.dtype.kind not in "iu":
        f = raw.astype(np.float64)
        bad_i = np.flatnonzero(~np.isfinite(f) | (f != np.round(f)))
        if bad_i.size:
            i = int(bad_i[0])
            raise ValueError(f"build_routes: lane[{i}] = {raw[i].item()!r} is not an integer "
                             "lane index")
    lanes = raw.astype(np.int64)
    lengths = np.ascontiguousarray(
        np.broadcast_to(np.asarray(length, dtype=np.float64), lanes.shape))
    bad_len = ~np.isfinite(lengths) | (lengths < 0)
    if bad_len.any():
        i = int(np.flatnonzero(bad_len)[0])
        raise ValueError(f"build_routes: length[{i}] = {float(lengths[i])!r} must be a finite "
                         "number >= 0 m")
    bad = (lanes < 0) | (lanes >= lane_map.num_lanes)
    if np.any(bad):
        raise ValueError(f"build_routes: lane index {int(lanes[bad][0])} out of range")
    if max_routes < 1:
        raise ValueError(f"max_routes must be >= 1, got {max_routes}")
    empty = off[lanes + 1] == off[lanes]
    if empty.any():
        l0 = int(lanes[np.flatnonzero(empty)[0]])
        raise ValueError(f"build_routes: lane {lane_map.ids[l0]!r} has no segment")
    return lanes, lengths


def enumerate_routes(
    lane_map: LaneMap, lane: int, length: float, max_routes: int = 4,
    *, store: RouteStore | None = None,
) -> list[tuple[int, ...]]:
    """Lane sequences from the start of `lane` through successors covering `length` m.

    Depth-first, straightest successor first, branching at forks; a branch stops when its
    lanes cover `length` or it has no successor (dead end) or it chains `_MAX_ROUTE_LANES`
    lanes, so cycles (roundabouts) terminate. At most `max_routes` sequences. `store` (e.g.
    a `MapIndex`'s) keeps the result for the next call (exactly: see `RouteStore`).
    """
    if max_routes < 1:
        raise ValueError(f"max_routes must be >= 1, got {max_routes}")
    store = _own_store(lane_map, store)
    return list(store.enumerate(int(lane), float(length), int(max_routes)))


def _own_store(lane_map: LaneMap, store: RouteStore | None) -> RouteStore:
    if store is None:
        return RouteStore(lane_map)
    if store.lane_map is not lane_map:
        raise ValueError("the route store was built for another lane map")
    return store


def build_route_templates(
    lane_map: LaneMap,
    lane: np.ndarray,
    length: np.ndarray,
    max_routes: int = 4,
    *,
    store: RouteStore | None = None,
) -> tuple[RouteBatch, np.ndarray, np.ndarray, np.ndarray]:
    """Routes for many start lanes at once, without copying a route per query.

    Each unique start lane's routes are enumerated once, for the largest length any query
    on it requests (no Python loop over agents, none at all for lengths asked before).

    Args:
        lane: `[N]` int start lane per query (must have a segment).
        length: `[N]` m, route length needed from the start of `lane` (e.g.
            `s + speed * horizon + margin`).
        max_routes: cap of routes per start lane (forks branch).
        store: a `RouteStore` of this map (e.g. `MapIndex.routes`): the result is its
            append-only batch of every route it holds, so consecutive calls share it.
            Without, a batch of just these routes. Each route's rows hold the same
            numbers either way.

    Returns:
        `(templates, row_query, row_rank, row_route)`: the routes (U rows) and, for each of
        the R (query, route) rows, the query `[R]`, the rank of the route among the query's
        routes `[R]` (0 = straightest) and its template row `[R]` (pass as `route_index` to
        the route queries). Rows are grouped by query in query order.

    Raises:
        ValueError: naming the lane when it has no segment or is out of range.
    """
    own = _own_store(lane_map, store)
    lanes, lengths = _check_queries(lane_map, own.off, lane, length, int(max_routes))
    if lanes.shape[0] == 0:
        empty = RouteBatch.from_polylines([], [])
        z = np.zeros(0, np.int64)
        return empty, z, z.copy(), z.copy()
    return own.table_rows(lanes, lengths, int(max_routes))


def build_routes(
    lane_map: LaneMap,
    lane: np.ndarray,
    length: np.ndarray,
    max_routes: int = 4,
    *,
    store: RouteStore | None = None,
) -> tuple[RouteBatch, np.ndarray, np.ndarray]:
    """Like `build_route_templates`, but one RouteBatch row per (query, route) pair.

    Returns `(routes [R rows], row_query [R], row_rank [R])`.
    """
    template, row_query, row_rank, row_route = build_route_templates(
        lane_map, lane, length, max_routes, store=store
    )
    return template.take(row_route), row_query, row_rank

