"""Rendering through gymnasium's RecordVideo: replay env and wrapped highway-env."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import RecordVideo

import glk_env  # noqa: F401  (registers the replay env)
from glk_env.wrappers import PredictionWrapper


def _record(env: gym.Env, folder: Path, steps: int) -> list[Path]:
    env = RecordVideo(env, str(folder), episode_trigger=lambda _: True, disable_logger=True)
    env.reset(seed=0)
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            break
    env.close()
    return sorted(folder.glob("*.mp4"))


def test_replay_env_with_predictions_records_a_video(tmp_path: Path) -> None:
    env = gym.make("glk_env/CitySimReplay-v0", render_mode="rgb_array", config={"duration": 4})
    videos = _record(PredictionWrapper(env, predictor="glk-cv", score=("cv",)), tmp_path, 15)
    assert len(videos) == 1 and videos[0].stat().st_size > 1000


def test_wrapped_frame_differs_from_the_bare_frame() -> None:
    """The wrapper draws predicted paths over the env's own frame."""
    bare = gym.make("glk_env/CitySimReplay-v0", render_mode="rgb_array")
    wrapped = PredictionWrapper(
        gym.make("glk_env/CitySimReplay-v0", render_mode="rgb_array"),
        predictor="glk-cv",
        score=("cv",),
    )
    bare.reset(seed=3)
    wrapped.reset(seed=3)
    a, b = bare.render(), wrapped.render()
    assert a.shape == b.shape and a.dtype == np.uint8
    assert np.count_nonzero(np.any(a != b, axis=-1)) > 50
