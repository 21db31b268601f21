"""The one place that touches highway-env's insides; everything else calls the functions here.

The rest of the project (glk_env, agents, experiments, benchmarks) reaches highway-env only
through this package or through its public face: `gymnasium.make("<id>")` of a registered id,
a bare `import highway_env` to register the ids, an env's `config` dict and `default_config()`.
`tests/test_highway_boundary.py` checks that rule; `docs/scene_source.md` states it.

Frame: highway-env's world frame, unchanged (x, y in m; headings in rad counter-clockwise from
+x, i.e. `atan2(vy, vx)`). Vehicles and road objects are handed out as opaque handles (`Any`)
that callers keep, compare by `id()` and pass back, never read.

One file per job (import them from here):
- `lanes`: `sample_lane`, `road_lanes` (a `RoadNetwork` sampled, with highway-env's
  successor rule), for `glk_env.wrappers.highway_scene.lane_map_from_road`;
- `vehicles`: the env, its road and vehicles (`road_of`, `scene_vehicles`, `vehicle_states`,
  and `VehicleReader`, the two with less Python per vehicle), and small pieces for agents/,
  experiments/ and benchmarks/ (`idle_action`, `static_parts`, `replace_ego_by_idm`,
  `circle_road_vehicles`, `predict_constant_speed`);
- `observation`: the Kinematics observation and the viewer (`kinematics_options`,
  `kinematics_rows`, `hook_listing`, `listed_objects`, `viewer_transform`), for `HighwaySource`;
- `intersection`: the IDM intersection of `glk_env.data.synthetic` (`intersection_road`).
"""

from glk_env.sim.highway_env.intersection import IntersectionRoad, intersection_road
from glk_env.sim.highway_env.lanes import LaneIndex, RoadLanes, road_lanes, sample_lane
from glk_env.sim.highway_env.observation import (
    KinematicsOptions,
    hook_listing,
    kinematics_options,
    kinematics_rows,
    listed_objects,
    observation_features,
    viewer_transform,
)
from glk_env.sim.highway_env.vehicles import (
    VehicleReader,
    circle_road_vehicles,
    ego_of,
    has_road,
    idle_action,
    is_crashed,
    lane_index_of,
    object_motion,
    perception_distance,
    positions,
    predict_constant_speed,
    replace_ego_by_idm,
    road_object_ids,
    road_of,
    road_vehicle_ids,
    road_vehicles,
    scene_vehicles,
    sim_time,
    static_parts,
    vehicle_states,
)

__all__ = [
    "IntersectionRoad",
    "KinematicsOptions",
    "LaneIndex",
    "RoadLanes",
    "VehicleReader",
    "circle_road_vehicles",
    "ego_of",
    "has_road",
    "hook_listing",
    "idle_action",
    "intersection_road",
    "is_crashed",
    "kinematics_options",
    "kinematics_rows",
    "lane_index_of",
    "listed_objects",
    "object_motion",
    "observation_features",
    "perception_distance",
    "positions",
    "predict_constant_speed",
    "replace_ego_by_idm",
    "road_lanes",
    "road_object_ids",
    "road_of",
    "road_vehicle_ids",
    "road_vehicles",
    "sample_lane",
    "scene_vehicles",
    "sim_time",
    "static_parts",
    "vehicle_states",
    "viewer_transform",
]
