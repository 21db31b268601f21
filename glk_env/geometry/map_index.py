"""`MapIndex`: everything worth keeping about one `LaneMap`, built once and held by its user.

The lane map is immutable; the queries on it (association, nearest segment, routes) need
search structures that cost far more to build than to use. A `MapIndex` holds them:

- `segments`: the packed segment arrays every projection kernel reads;
- `segment_tree`: a KD tree over segment midpoints and half the longest segment (m), for
  the nearest-segment search of `project_onto_map`;
- `gate(max_lateral)`: the association grid and packed segment tables of `associate`,
  one per lateral limit (built on first use, at most `_GATES` kept);
- `routes`: the `RouteStore` (route enumerations with their exact length intervals, and
  one append-only `RouteBatch` of every route returned).

Whoever owns the scenes owns the index (a predictor, the replay env, the bench, the joint
`glk_env.predictors.predict_together` call) and passes it on; no module keeps one. Nothing
in it changes a result: a query with an index returns what the same query builds for
itself without one.
"""

from __future__ import annotations

from scipy.spatial import cKDTree

from glk_env.geometry.association import AssociationGate, build_gate
from glk_env.geometry.lane_map import LaneMap
from glk_env.geometry.projection import lane_segment_offsets, lane_segment_pack, segment_tree
from glk_env.geometry.route_store import RouteStore

__all__ = ["MapIndex"]

_GATES = 8  # distinct max_lateral values kept before the gates start over


class MapIndex:
    """Search structures of one `LaneMap` (see the module docstring); `MapIndex.build(m)`.

    Attributes:
        lane_map: the map (the very object: `index.lane_map is scene.lanes`).
        seg_offsets: `[L + 1]` int, lane `i` owns segments `seg_offsets[i]:seg_offsets[i+1]`.
        segments: the map's segments packed for `glk_env.geometry.kernels` (`lane_segment_pack`).
        routes: the map's `RouteStore`.
    """

    def __init__(self, lane_map: LaneMap) -> None:
        if not isinstance(lane_map, LaneMap):
            raise TypeError(f"MapIndex: expected a LaneMap, got {type(lane_map).__name__}")
        self.lane_map = lane_map
        self.seg_offsets = lane_segment_offsets(lane_map)
        self.seg_offsets.flags.writeable = False
        self.routes = RouteStore(lane_map)
        self.segments = lane_segment_pack(lane_map)
        self._tree: tuple[cKDTree, float] | None = None
        self._gates: dict[float | None, AssociationGate] = {}

    @staticmethod
    def build(lane_map: LaneMap) -> MapIndex:
        """The index of `lane_map` (KD tree and gates are built on first use)."""
        return MapIndex(lane_map)

    @staticmethod
    def of(lane_map: LaneMap, index: MapIndex | None) -> MapIndex:
        """`index` when it indexes `lane_map`, a new index when None; ValueError when it
        indexes another map."""
        if index is None:
            return MapIndex(lane_map)
        index.check(lane_map)
        return index

    @staticmethod
    def reuse(index: MapIndex | None, lane_map: LaneMap) -> MapIndex:
        """`index` when it indexes this very map, else a new index (for holders that see
        scenes of one map after another: keep the result)."""
        if index is not None and index.lane_map is lane_map:
            return index
        return MapIndex(lane_map)

    def check(self, lane_map: object) -> None:
        """ValueError unless this index was built for this very map object."""
        if lane_map is not self.lane_map:
            raise ValueError("MapIndex: the index was built for another lane map "
                             "(build one per map: MapIndex.build(scene.lanes))")

    @property
    def segment_tree(self) -> tuple[cKDTree, float]:
        """KD tree over segment midpoints, and half the longest segment (m)."""
        if self._tree is None:
            self._tree = segment_tree(self.lane_map)
        return self._tree

    def gate(self, max_lateral: float | None) -> AssociationGate:
        """`build_gate(lane_map, max_lateral)`, kept (`max_lateral` m; None = per lane)."""
        key = None if max_lateral is None else float(max_lateral)
        hit = self._gates.get(key)
        if hit is None:
            if len(self._gates) >= _GATES:  # bounded: callers sweeping max_lateral
                self._gates.clear()
            hit = build_gate(self.lane_map, key)
            self._gates[key] = hit
        return hit

    def __repr__(self) -> str:
        lm = self.lane_map
        return (f"MapIndex({lm.num_lanes} lanes, {lm.num_segments} segments, "
                f"{len(self.routes.row)} routes stored)")

