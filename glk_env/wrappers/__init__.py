"""Adapters between simulators and glk_env: highway-env -> `Scene`, prediction wrappers."""

from glk_env.wrappers.highway import (
    HighwaySceneAdapter,
    lane_id_of,
    lane_map_from_road,
    sample_lane,
    scene_from_env,
)

__all__ = [
    "HighwaySceneAdapter",
    "lane_id_of",
    "lane_map_from_road",
    "sample_lane",
    "scene_from_env",
]

# PredictionWrapper / OnlineScorer (the "highway-env plug-in")
from glk_env.metrics.online import OnlineScorer
from glk_env.wrappers.prediction import EPISODE_INFO_KEY, INFO_KEY, PredictionWrapper

__all__ += ["EPISODE_INFO_KEY", "INFO_KEY", "OnlineScorer", "PredictionWrapper"]
