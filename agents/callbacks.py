"""SB3 callback: episode return, crash rate, mean speed and online prediction errors.

Keys recorded with `logger.record_mean` (averaged over each logging interval, written by the
algorithm's own dumps to every configured output, e.g. TensorBoard and progress.csv):

- `episode/return`, `episode/length`, `episode/crashed` (0/1, its mean is the crash rate),
  `episode/mean_speed` (m/s, from `info["speed"]`),
- `prediction/<model>/ade`, `prediction/<model>/fde`, `prediction/<model>/miss_rate`,
  `prediction/<model>/nll` from `info["prediction_episode"][model]` at episode end
  (`glk_env.wrappers.PredictionWrapper`), NaN values skipped,
- `prediction/<model>/running_ade`, `running_fde`: the within-episode running values of the
  last step, logged with `record` (last value wins).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from glk_env.wrappers.prediction import EPISODE_INFO_KEY, INFO_KEY

__all__ = ["EpisodeMetricsCallback", "episode_prediction_metrics"]

_EPISODE_KEYS = ("ade", "fde", "miss_rate", "nll")


def _finite(value: Any) -> float | None:
    try:
        x = float(value)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def episode_prediction_metrics(info: Mapping[str, Any]) -> dict[str, float]:
    """`{"<model>/<metric>": value}` of an episode's final info (finite values only)."""
    episode = info.get(EPISODE_INFO_KEY)
    out: dict[str, float] = {}
    if not isinstance(episode, Mapping):
        return out
    for model, metrics in episode.items():
        if not isinstance(metrics, Mapping):
            continue
        for key in _EPISODE_KEYS:
            x = _finite(metrics.get(key))
            if x is not None:
                out[f"{model}/{key}"] = x
    return out


class EpisodeMetricsCallback(BaseCallback):
    """Accumulates per-env episode statistics from `rewards`, `dones` and `infos`.

    Works with any VecEnv (each env's episode is tracked apart). Rewards are the env's own
    (before any VecNormalize). `episodes` counts finished episodes.
    """

    def __init__(self, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.episodes = 0
        self._ret = np.zeros(0)
        self._len = np.zeros(0, dtype=np.int64)
        self._speed = np.zeros(0)
        self._speed_n = np.zeros(0, dtype=np.int64)

    def _on_training_start(self) -> None:
        n = self.training_env.num_envs
        self._ret = np.zeros(n)
        self._len = np.zeros(n, dtype=np.int64)
        self._speed = np.zeros(n)
        self._speed_n = np.zeros(n, dtype=np.int64)

    def _on_step(self) -> bool:
        rewards = np.asarray(self.locals["rewards"], dtype=np.float64).reshape(-1)
        dones = np.asarray(self.locals["dones"]).reshape(-1)
        infos = self.locals["infos"]
        self._ret += rewards
        self._len += 1
        for i, info in enumerate(infos):
            speed = _finite(info.get("speed"))
            if speed is not None:
                self._speed[i] += speed
                self._speed_n[i] += 1
            running = info.get(INFO_KEY)
            if isinstance(running, Mapping):
                for model, metrics in running.items():
                    if not isinstance(metrics, Mapping):
                        continue
                    for key in ("ade", "fde"):
                        x = _finite(metrics.get(key))
                        if x is not None:
                            self.logger.record(f"prediction/{model}/running_{key}", x)
            if not dones[i]:
                continue
            self.episodes += 1
            self.logger.record_mean("episode/return", float(self._ret[i]))
            self.logger.record_mean("episode/length", float(self._len[i]))
            self.logger.record_mean("episode/crashed", float(bool(info.get("crashed", False))))
            if self._speed_n[i]:
                mean_speed = float(self._speed[i] / self._speed_n[i])
                self.logger.record_mean("episode/mean_speed", mean_speed)
            for key, x in episode_prediction_metrics(info).items():
                self.logger.record_mean(f"prediction/{key}", x)
            self._ret[i] = 0.0
            self._len[i] = 0
            self._speed[i] = 0.0
            self._speed_n[i] = 0
        return True
