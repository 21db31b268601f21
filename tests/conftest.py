"""Shared test fixtures: paths of the data that ships with the repository, and the glk-fit tests'
synthetic recording with its stacked fit instants over a short window."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from glk_env.bench import Protocol
from glk_env.bench.fit import StackedInstants, fit_instants, stack_instants
from glk_env.data.io import load_recording
from glk_env.data.recording import Recording
from glk_env.data.synthetic import default_recording_paths
from glk_env.predictors.base import Prediction, Predictor, time_grid
from glk_env.scene import Scene

REPO = Path(__file__).resolve().parents[1]
AV2_DIR = REPO / "data" / "av2"
AV2_SCENARIO = AV2_DIR / "scenario_0a1e6f0a-1817-4a98-b02e-db8c9327d151.parquet"
AV2_MAP = AV2_DIR / "log_map_archive_0a1e6f0a-1817-4a98-b02e-db8c9327d151.json"
# the glk-fit tests' window of the synthetic recording: short, so that fits take seconds
FIT_WINDOW = Protocol(duration_s=8.0, interval_s=1.0)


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


@pytest.fixture(scope="module")
def fit_synthetic() -> Recording:
    """The shipped synthetic recording, with its lanes."""
    csv, lanes = default_recording_paths()
    return load_recording(csv, lanes=lanes)


@pytest.fixture(scope="module")
def fit_stacked(fit_synthetic: Recording) -> StackedInstants:
    """The fit instants of `FIT_WINDOW` of `fit_synthetic`, stacked."""
    return stack_instants(fit_instants(fit_synthetic, FIT_WINDOW))
