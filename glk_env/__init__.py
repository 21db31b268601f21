"""glk-env: Gaussian Lane Keeping prediction baselines for highway-env and recorded traffic."""

from glk_env.geometry import LaneMap
from glk_env.predictors import Prediction, Predictor, available, make
from glk_env.scene import AgentHistory, Scene

__version__ = "0.1.0"

__all__ = ["AgentHistory", "LaneMap", "Prediction", "Predictor", "Scene", "available", "make"]
import glk_env.envs  # noqa: F401  (registers glk_env/CitySimReplay-v0)
