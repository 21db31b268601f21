"""Lane geometry: packed centre lines, batched Frenet projection, association, routes."""

from glk_env.geometry.association import Association, associate
from glk_env.geometry.lane_map import DEFAULT_LANE_WIDTH, LaneMap
from glk_env.geometry.map_index import MapIndex
from glk_env.geometry.projection import (
    LanePoint,
    Projection,
    cartesian_velocity_to_frenet,
    frenet_velocity_to_cartesian,
    lane_frenet_to_cartesian,
    lane_segment_offsets,
    project_onto_lanes,
    project_onto_map,
    project_onto_segments,
)
from glk_env.geometry.route_store import (
    RouteStore,
    build_route_templates,
    build_routes,
    enumerate_routes,
)
from glk_env.geometry.routes import (
    RouteBatch,
    RouteProjection,
    frenet_to_cartesian,
    locate_on_routes,
    point_on_routes,
    project_on_routes,
)

__all__ = [
    "DEFAULT_LANE_WIDTH",
    "Association",
    "LaneMap",
    "LanePoint",
    "MapIndex",
    "Projection",
    "RouteBatch",
    "RouteProjection",
    "RouteStore",
    "associate",
    "build_route_templates",
    "build_routes",
    "cartesian_velocity_to_frenet",
    "enumerate_routes",
    "frenet_to_cartesian",
    "frenet_velocity_to_cartesian",
    "lane_frenet_to_cartesian",
    "lane_segment_offsets",
    "locate_on_routes",
    "point_on_routes",
    "project_on_routes",
    "project_onto_lanes",
    "project_onto_map",
    "project_onto_segments",
]
