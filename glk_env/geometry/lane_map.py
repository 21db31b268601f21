"""`LaneMap`: all lane centre lines packed into one vertex array (CSR style).

Construction and storage live here; batched queries (projection, association, routes) live in
`glk_env.geometry.projection`, `.association` and `.routes` and take a `LaneMap`.

Degenerate input: consecutive repeated vertices are dropped at construction (they carry no
direction). A lane left with a single vertex is kept (ids and successors stay valid) but has no
segment, so no query ever associates an agent with it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

__all__ = ["DEFAULT_LANE_WIDTH", "DEFAULT_MAX_SUCCESSOR_GAP_M", "LaneMap"]

DEFAULT_LANE_WIDTH = 3.5  # m, used when a lane has no width


DEFAULT_MAX_SUCCESSOR_GAP_M = 10.0  # m from a lane's end to a successor's start
_SELF_SUCCESSOR_GAP_M = 1.0  # m: a lane that continues into itself must be (nearly) closed


def _lane_ref(index: Mapping[str, int], n: int, ref: object, what: str) -> int:
    """Lane index of `ref`: by id when `str(ref)` is one, else an int index in 0 .. n-1."""
    key = str(ref)
    if key in index:
        return index[key]
    if isinstance(ref, (int, np.integer)) and not isinstance(ref, bool) and 0 <= ref < n:
        return int(ref)
    raise ValueError(f"LaneMap: {what} {ref!r} is neither a lane id nor a lane index 0..{n - 1}")


def _centre_line(lane_id: str, line: np.ndarray | Sequence[Sequence[float]]) -> np.ndarray:
    """`line` as a finite `[K, 2]` float array without consecutive repeats; ValueError
    naming the lane otherwise."""
    arr = np.asarray(line, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] == 0:
        raise ValueError(
            f"LaneMap: lane {lane_id!r} centre line must be a non-empty [K, 2] array, "
            f"got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"LaneMap: lane {lane_id!r} centre line has non-finite values")
    keep = np.ones(arr.shape[0], dtype=bool)
    keep[1:] = np.any(np.diff(arr, axis=0) != 0.0, axis=1)
    return arr[keep]


def _lane_widths(ids: tuple[str, ...], widths: Sequence[float | None] | None) -> np.ndarray:
    """`[L]` m, the given widths (None entries: `DEFAULT_LANE_WIDTH`); ValueError naming the
    lane of a width that is not a finite number > 0."""
    n = len(ids)
    w = np.full(n, DEFAULT_LANE_WIDTH)
    if widths is None:
        return w
    if len(widths) != n:
        raise ValueError(f"LaneMap: {len(widths)} widths for {n} centre lines")
    for k, value in enumerate(widths):
        if value is not None:
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"LaneMap: lane {ids[k]!r} width {value!r} must be > 0")
            w[k] = float(value)
    return w


def _successor_lists(
    ids: tuple[str, ...],
    polys: list[np.ndarray],
    successors: Mapping[str, Sequence[str]] | Sequence[Sequence[str | int]] | None,
    max_successor_gap_m: float,
) -> tuple[tuple[int, ...], ...]:
    """Per lane, the lane indices it continues into (see `LaneMap.from_polylines`)."""
    n = len(ids)
    index = {lane_id: k for k, lane_id in enumerate(ids)}
    succ: list[tuple[int, ...]] = [() for _ in range(n)]
    if successors is None:
        return tuple(succ)
    items: list[tuple[int, Sequence[str | int]]]
    if isinstance(successors, Mapping):
        items = [(_lane_ref(index, n, key, "successors key"), nexts)
                 for key, nexts in successors.items()]
    else:
        if len(successors) != n:
            raise ValueError(f"LaneMap: {len(successors)} successor lists for {n} centre lines")
        items = list(enumerate(successors))
    for k, nexts in items:
        if isinstance(nexts, (str, bytes)) or not hasattr(nexts, "__iter__"):
            raise ValueError(
                f"LaneMap: successors of lane {ids[k]!r} must be a list of lanes, got {nexts!r}"
            )
        resolved = [_lane_ref(index, n, nxt, f"lane {ids[k]!r} successor") for nxt in nexts]
        for j in resolved:
            gap = float(np.hypot(*(polys[j][0] - polys[k][-1])))
            limit = _SELF_SUCCESSOR_GAP_M if j == k else max_successor_gap_m
            if not gap <= limit:
                raise ValueError(
                    f"LaneMap: lane {ids[k]!r} ends {gap:.3g} m from the start of its "
                    f"successor {ids[j]!r} (at most {limit:g} m"
                    + (", and a lane continues into itself only when closed)"
                       if j == k else "; see max_successor_gap_m)")
                )
        succ[k] = tuple(dict.fromkeys(resolved))
    return tuple(succ)


@dataclass(frozen=True, eq=False)
class LaneMap:
    """Lane centre lines in metres.

    Attributes:
        ids: `[L]` lane ids (strings).
        vertices: `[V, 2]` m, all lanes' vertices, lane after lane.
        offsets: `[L + 1]` int, lane `i` owns `vertices[offsets[i]:offsets[i + 1]]`.
        widths: `[L]` m.
        successors: per lane, the indices of the lanes it continues into.
        s: `[V]` m, arc length of each vertex along its own lane (0 at the lane's first vertex).
        lengths: `[L]` m.
        seg_start, seg_end: `[S, 2]` m, the segments of all lanes (S = V - L for lanes of
            two or more vertices).
        seg_lane: `[S]` int, the lane of each segment.
        seg_s0: `[S]` m, arc length at each segment's start.
        seg_length: `[S]` m (> 0).
        seg_heading: `[S]` rad.
        seg_curvature: `[S]` 1/m, signed (left turn positive), from the heading change at the
            segment's two end vertices spread over the adjacent half segments.
        seg_first, seg_last: `[S]` bool, the lane's first / last segment (lane ends extrapolate).
    """

    ids: tuple[str, ...]
    vertices: np.ndarray
    offsets: np.ndarray
    widths: np.ndarray
    successors: tuple[tuple[int, ...], ...]
    s: np.ndarray = field(repr=False)
    lengths: np.ndarray = field(repr=False)
    seg_start: np.ndarray = field(repr=False)
    seg_end: np.ndarray = field(repr=False)
    seg_lane: np.ndarray = field(repr=False)
    seg_s0: np.ndarray = field(repr=False)
    seg_length: np.ndarray = field(repr=False)
    seg_heading: np.ndarray = field(repr=False)
    seg_curvature: np.ndarray = field(repr=False)
    seg_first: np.ndarray = field(repr=False)
    seg_last: np.ndarray = field(repr=False)

    @staticmethod
    def from_polylines(
        centerlines: Sequence[np.ndarray | Sequence[Sequence[float]]],
        ids: Sequence[str] | None = None,
        widths: Sequence[float | None] | None = None,
        successors: Mapping[str, Sequence[str]] | Sequence[Sequence[str | int]] | None = None,
        max_successor_gap_m: float = DEFAULT_MAX_SUCCESSOR_GAP_M,
    ) -> LaneMap:
        """Build a map from centre lines (each `[K, 2]` m, in driving direction).

        Args:
            centerlines: one polyline per lane.
            ids: lane ids (str() of each); default "0", "1", ...
            widths: lane widths in m (None entries take `DEFAULT_LANE_WIDTH`).
            successors: per lane the lanes it continues into, as a mapping from lane or as a
                sequence aligned with `centerlines`. Keys and entries name a lane the same
                way: by id (`str(x)` is an id), else an int is a lane index `0 .. n-1`.
            max_successor_gap_m: largest distance from a lane's last vertex to the first
                vertex of a successor (routes join them with a straight piece). A lane may
                continue into itself only when it is closed (within 1 m).

        Raises:
            ValueError: naming the lane, on empty or non-finite polylines, duplicated ids,
                successors that name no lane, or successors that start too far away.
        """
        n = len(centerlines)
        ids_t = tuple(str(i) for i in (ids if ids is not None else range(n)))
        if len(ids_t) != n:
            raise ValueError(f"LaneMap: {len(ids_t)} ids for {n} centre lines")
        if len(set(ids_t)) != n:
            dup = sorted({i for i in ids_t if ids_t.count(i) > 1})
            raise ValueError(f"LaneMap: duplicated lane ids {dup[:5]}")
        polys = [_centre_line(ids_t[k], line) for k, line in enumerate(centerlines)]
        w = _lane_widths(ids_t, widths)
        succ = _successor_lists(ids_t, polys, successors, max_successor_gap_m)
        return LaneMap._pack(ids_t, polys, w, succ)

    @staticmethod
    def _pack(
        ids: tuple[str, ...],
        polys: list[np.ndarray],
        widths: np.ndarray,
        successors: tuple[tuple[int, ...], ...],
    ) -> LaneMap:
        counts = np.array([p.shape[0] for p in polys], dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        vertices = np.concatenate(polys, axis=0) if polys else np.zeros((0, 2))
        s = np.zeros(vertices.shape[0])
        starts, ends, lanes, s0s, firsts, lasts, curv = [], [], [], [], [], [], []
        lengths = np.zeros(len(polys))
        for k, p in enumerate(polys):
            seg = np.diff(p, axis=0)
            seg_len = np.hypot(seg[:, 0], seg[:, 1])
            cum = np.concatenate([[0.0], np.cumsum(seg_len)])
            s[offsets[k] : offsets[k + 1]] = cum
            lengths[k] = cum[-1]
            m = seg.shape[0]
            if m == 0:
                continue
            heading = np.arctan2(seg[:, 1], seg[:, 0])
            # Turning angle at interior vertices over the mean of the two adjacent segment
            # lengths; a segment's curvature is the mean of its two end vertices' values.
            turn = (np.diff(heading) + np.pi) % (2 * np.pi) - np.pi
            vertex_k = np.zeros(m + 1)
            if m > 1:
                vertex_k[1:-1] = turn / (0.5 * (seg_len[:-1] + seg_len[1:]))
                vertex_k[0], vertex_k[-1] = vertex_k[1], vertex_k[-2]
            curv.append(0.5 * (vertex_k[:-1] + vertex_k[1:]))
            starts.append(p[:-1])
            ends.append(p[1:])
            lanes.append(np.full(m, k, dtype=np.int64))
            s0s.append(cum[:-1])
            first = np.zeros(m, dtype=bool)
            first[0] = True
            last = np.zeros(m, dtype=bool)
            last[-1] = True
            firsts.append(first)
            lasts.append(last)

        def cat(parts: list[np.ndarray], shape: tuple[int, ...], dtype: type = np.float64):
            return np.concatenate(parts, axis=0) if parts else np.zeros(shape, dtype=dtype)

        seg_start = cat(starts, (0, 2))
        seg_end = cat(ends, (0, 2))
        d = seg_end - seg_start
        return LaneMap(
            ids=ids,
            vertices=vertices,
            offsets=offsets,
            widths=widths,
            successors=successors,
            s=s,
            lengths=lengths,
            seg_start=seg_start,
            seg_end=seg_end,
            seg_lane=cat(lanes, (0,), np.int64),
            seg_s0=cat(s0s, (0,)),
            seg_length=np.hypot(d[:, 0], d[:, 1]),
            seg_heading=np.arctan2(d[:, 1], d[:, 0]),
            seg_curvature=cat(curv, (0,)),
            seg_first=cat(firsts, (0,), bool),
            seg_last=cat(lasts, (0,), bool),
        )

    @property
    def num_lanes(self) -> int:
        return len(self.ids)

    @property
    def num_segments(self) -> int:
        return int(self.seg_start.shape[0])

    def index_of(self, lane_id: str) -> int:
        """Index of a lane id; KeyError naming the id when absent."""
        try:
            return self.ids.index(str(lane_id))
        except ValueError:
            raise KeyError(f"LaneMap has no lane {lane_id!r}") from None

    def centerline(self, lane: int) -> np.ndarray:
        """`[K, 2]` m, the (de-duplicated) centre line of lane index `lane`."""
        return self.vertices[self.offsets[lane] : self.offsets[lane + 1]]

    def centerlines(self) -> list[np.ndarray]:
        return [self.centerline(k) for k in range(self.num_lanes)]

    def predecessors(self) -> tuple[tuple[int, ...], ...]:
        preds: list[list[int]] = [[] for _ in range(self.num_lanes)]
        for k, nexts in enumerate(self.successors):
            for j in nexts:
                preds[j].append(k)
        return tuple(tuple(p) for p in preds)

    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) m of all vertices; zeros for an empty map."""
        if self.vertices.shape[0] == 0:
            return (0.0, 0.0, 0.0, 0.0)
        lo = self.vertices.min(axis=0)
        hi = self.vertices.max(axis=0)
        return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))

    @staticmethod
    def empty() -> LaneMap:
        return LaneMap.from_polylines([])
