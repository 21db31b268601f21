"""highway-env lanes -> sampled centre lines, widths and successors (`road_lanes`)."""

from __future__ import annotations

import math
from collections.abc import Hashable
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["LaneIndex", "RoadLanes", "road_lanes", "sample_lane"]

LaneIndex = tuple[Hashable, Hashable, int]
"""highway-env's lane index `(from_node, to_node, lane_number)`."""


# Heading change allowed between two consecutive samples of a curved lane (rad). With a chord
# of angle dphi the polyline's turning-angle curvature is dphi / (2 r sin(dphi / 2)), which
# overestimates 1/r by dphi^2 / 24: 0.01 % at 0.05 rad.
_MAX_TURN_PER_SAMPLE = 0.05


def _sample_count(length: float, spacing: float) -> int:
    return max(1, math.ceil(length / spacing - 1e-9))


def _check_spacing(spacing_m: float, straight_spacing_m: float | None) -> None:
    if not (np.isfinite(spacing_m) and spacing_m > 0):
        raise ValueError(f"spacing_m must be > 0, got {spacing_m!r}")
    if straight_spacing_m is not None and not (
        np.isfinite(straight_spacing_m) and straight_spacing_m > 0
    ):
        raise ValueError(f"straight_spacing_m must be > 0, got {straight_spacing_m!r}")


def sample_lane(
    lane: Any,
    spacing_m: float = 1.0,
    straight_spacing_m: float | None = None,
) -> np.ndarray:
    """`[K, 2]` m, the centre line `lane.position(s, 0)` of one highway-env lane.

    Samples are evenly spaced in s at most `spacing_m` apart and always include both ends
    (s = 0 and s = lane.length). Curved lanes are sampled more densely where needed so that
    consecutive samples differ by at most 0.05 rad of heading (arcs: spacing <= 0.05 r), which
    keeps the polyline's turning-angle curvature within 0.01 % of the lane's.

    Args:
        lane: a highway-env `AbstractLane` (needs `length`, `position(s, lateral)`;
            `heading_at(s)` is used to refine curved lanes of unknown type).
        spacing_m: maximum sample spacing along s, m (> 0).
        straight_spacing_m: spacing for exact `StraightLane`s (which need only their two
            ends for exact geometry); default `spacing_m`.
    """
    from highway_env.road.lane import CircularLane, StraightLane

    _check_spacing(spacing_m, straight_spacing_m)
    length = float(lane.length)
    if not np.isfinite(length):
        raise ValueError(f"lane {lane!r} has non-finite length {length!r}")
    kind = type(lane)
    if length <= 0.0:
        # A zero-length StraightLane has a NaN direction, so position() is NaN: use its start.
        point = lane.start if kind is StraightLane else lane.position(0.0, 0.0)
        point = np.asarray(point, dtype=np.float64).reshape(1, 2)
        if not np.all(np.isfinite(point)):
            raise ValueError(f"lane {lane!r} of length {length} has no finite position")
        return point

    if kind is StraightLane:
        step = spacing_m if straight_spacing_m is None else straight_spacing_m
        s = np.linspace(0.0, length, _sample_count(length, step) + 1)
        # position(s, 0) = start + s * direction
        return lane.start[None, :] + s[:, None] * lane.direction[None, :]  # type: ignore[no-any-return]
    if kind is CircularLane:
        radius = float(lane.radius)
        step = min(spacing_m, _MAX_TURN_PER_SAMPLE * radius) if radius > 0 else spacing_m
        s = np.linspace(0.0, length, _sample_count(length, step) + 1)
        # position(s, 0) = center + r (cos phi, sin phi), phi = direction s / r + start_phase
        phi = lane.direction * s / radius + lane.start_phase
        return lane.center[None, :] + radius * np.stack([np.cos(phi), np.sin(phi)], axis=1)  # type: ignore[no-any-return]

    # Any other lane type: sample through its own API, refining until the heading change
    # between consecutive samples is small (SineLane, PolyLane, user lanes).
    count = _sample_count(length, spacing_m)
    for _ in range(6):
        s = np.linspace(0.0, length, count + 1)
        heading = np.array([float(lane.heading_at(si)) for si in s])
        turn = np.abs((np.diff(heading) + np.pi) % (2 * np.pi) - np.pi)
        worst = float(turn.max()) if turn.size else 0.0
        if worst <= _MAX_TURN_PER_SAMPLE or not np.isfinite(worst):
            break
        count = math.ceil(count * min(8.0, worst / _MAX_TURN_PER_SAMPLE * 1.05))
    return np.array([lane.position(si, 0.0) for si in s], dtype=np.float64).reshape(-1, 2)


def _lane_width(lane: Any) -> float | None:
    try:
        width = float(lane.width_at(0.0))
    except (AttributeError, TypeError, ValueError):
        return None
    return width if np.isfinite(width) and width > 0 else None


def _successors(graph: dict[Any, Any], indices: list[LaneIndex], lanes: list[Any],
                polylines: list[np.ndarray], max_gap_m: float,
                max_heading_change_rad: float) -> list[list[int]]:
    """Per lane, the indices of its successors by `RoadNetwork.next_lane`'s rule, kept when
    the joint is at most `max_gap_m` wide and turns at most `max_heading_change_rad`."""
    index = {li: k for k, li in enumerate(indices)}
    successors: list[list[int]] = []
    for (a, b, i), lane, poly in zip(indices, lanes, polylines, strict=True):
        end = poly[-1]
        end_heading = float(lane.heading_at(float(lane.length)))
        nexts: list[int] = []
        for c, next_lanes in graph.get(b, {}).items():
            if not next_lanes:
                continue
            if len(next_lanes) == len(graph[a][b]):
                j = i
            else:
                j = int(np.argmin([float(nl.distance(end)) for nl in next_lanes]))
            nxt = next_lanes[j]
            start = polylines[index[(b, c, j)]][0]
            turn = abs((float(nxt.heading_at(0.0)) - end_heading + np.pi) % (2 * np.pi) - np.pi)
            if float(np.hypot(*(start - end))) <= max_gap_m and turn <= max_heading_change_rad:
                nexts.append(index[(b, c, j)])
        successors.append(nexts)
    return successors


@dataclass(frozen=True)
class RoadLanes:
    """A road network's lanes in its graph order (lane k of every list is the same lane).

    Attributes:
        indices: `[L]` highway-env lane indices `(from, to, i)`.
        polylines: `[L]` centre lines `[P_k, 2]` m (`sample_lane`).
        widths: `[L]` `lane.width_at(0)` m, None where a lane has none.
        successors: `[L]` positions in these lists of each lane's successors.
    """

    indices: list[LaneIndex]
    polylines: list[np.ndarray]
    widths: list[float | None]
    successors: list[list[int]]


def road_lanes(road_network: Any, spacing_m: float = 1.0, *,
               straight_spacing_m: float | None = None, max_gap_m: float = 8.0,
               max_heading_change_rad: float = 0.5 * np.pi) -> RoadLanes:
    """The lanes of a `RoadNetwork` (or of a `Road`), sampled, with their successors.

    Successors follow `RoadNetwork.next_lane`: lane `(a, b, i)` continues into every road
    `(b, c)`; into lane `(b, c, i)` when both roads have the same lane count, else into the
    lane of `(b, c)` closest (`lane.distance`) to the end of `(a, b, i)`; kept when the
    successor starts within `max_gap_m` of the lane's end and the heading turns at most
    `max_heading_change_rad` across the joint (see `lane_map_from_road`).

    Raises:
        ValueError: naming the parameter: not a network, bad spacing or negative tolerance.
    """
    network = getattr(road_network, "network", road_network)
    graph = getattr(network, "graph", None)
    if not isinstance(graph, dict):
        raise ValueError(
            f"road_network must be a highway-env RoadNetwork (with a .graph dict), "
            f"got {type(road_network).__name__}"
        )
    if not (np.isfinite(max_gap_m) and max_gap_m >= 0):
        raise ValueError(f"max_gap_m must be >= 0, got {max_gap_m!r}")
    if not (max_heading_change_rad >= 0):
        raise ValueError(f"max_heading_change_rad must be >= 0, got {max_heading_change_rad!r}")
    indices: list[LaneIndex] = []
    lanes: list[Any] = []
    for a, to_dict in graph.items():
        for b, road_lanes_ab in to_dict.items():
            for i, lane in enumerate(road_lanes_ab):
                indices.append((a, b, i))
                lanes.append(lane)
    polylines = [sample_lane(lane, spacing_m, straight_spacing_m) for lane in lanes]
    return RoadLanes(
        indices=indices, polylines=polylines, widths=[_lane_width(lane) for lane in lanes],
        successors=_successors(graph, indices, lanes, polylines, max_gap_m,
                               max_heading_change_rad),
    )
