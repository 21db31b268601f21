"""highway-env -> glk_env: the public names of the highway-env adapter, in one place.

- `lane_map_from_road(network)`, `HighwaySceneAdapter(env)`, `scene_from_env(env)`: the road
  as a `LaneMap`, the vehicles as `Scene`s with stable ids and a short history
  (`glk_env.wrappers.highway_scene`).
- `HighwaySource(env)`: the env as a `glk_env.wrappers.source.SceneSource` for
  `PredictionWrapper` (`glk_env.wrappers.highway_source`).
- `sample_lane(lane)`: one highway-env lane's centre line (`glk_env.sim.highway_env`).

None of these modules reads highway-env's live objects itself: `glk_env.sim.highway_env` is
the only place that does (`tests/test_highway_boundary.py`).
"""

from __future__ import annotations

from glk_env.sim.highway_env import LaneIndex, sample_lane
from glk_env.wrappers.highway_scene import (
    KNOWN_MAPS_MAX,
    HighwaySceneAdapter,
    lane_id_of,
    lane_map_from_road,
    reuse_equal_map,
    scene_from_env,
)
from glk_env.wrappers.highway_source import HighwaySource

__all__ = [
    "KNOWN_MAPS_MAX",
    "HighwaySceneAdapter",
    "HighwaySource",
    "LaneIndex",
    "lane_id_of",
    "lane_map_from_road",
    "reuse_equal_map",
    "sample_lane",
    "scene_from_env",
]
