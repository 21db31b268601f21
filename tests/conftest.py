"""Shared test fixtures: paths of the data that ships with the repository."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from glk_env.predictors.base import Prediction, Predictor, time_grid
from glk_env.scene import Scene

REPO = Path(__file__).resolve().parents[1]
AV2_DIR = REPO / "data" / "av2"
AV2_SCENARIO = AV2_DIR / "scenario_0a1e6f0a-1817-4a98-b02e-db8c9327d151.parquet"
AV2_MAP = AV2_DIR / "log_map_archive_0a1e6f0a-1817-4a98-b02e-db8c9327d151.json"


class ExactCV(Predictor):
    """Test stand-in: constant velocity, position variance t (m^2) per axis: x_t = x + v t."""

    label = "test-cv"

    def predict(self, scene: Scene, horizon_s: float, dt: float) -> Prediction:
        t = time_grid(horizon_s, dt)
        n = scene.num_agents
        mean = np.zeros((n, 1, t.size, 4))
        mean[:, 0, :, :2] = scene.position[:, None, :] + t[None, :, None] * scene.velocity[:, None]
        mean[:, 0, :, 2:] = scene.velocity[:, None, :]
        cov = np.zeros((n, 1, t.size, 4, 4))
        cov[..., 0, 0] = cov[..., 1, 1] = t
        return Prediction(scene.ids, t, mean, cov, np.ones((n, 1)), np.ones((n, 1), bool),
                          np.full((n, 1), -1), self.label)
