"""Lane geometry: packed centre lines, batched Frenet projection, association, routes."""

from glk_env.geometry.lane_map import DEFAULT_LANE_WIDTH, LaneMap

__all__ = ["DEFAULT_LANE_WIDTH", "LaneMap"]
