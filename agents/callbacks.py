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

`ProgressCallback` prints one plain line per tenth of the budget (steps, steps/s, ETA, and the
return and crash rate of the episodes finished since the last line): readable in a terminal
and in a log file alike, as it never rewrites a line.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Mapping
from typing import Any, TextIO

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from glk_env.wrappers.prediction import EPISODE_INFO_KEY, INFO_KEY

__all__ = ["EpisodeMetricsCallback", "ProgressCallback", "episode_prediction_metrics"]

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


class ProgressCallback(BaseCallback):
    """Prints training progress as plain lines, `lines` times over the run (and at the end).

    Args:
        total_timesteps: the run's budget (`algo.total_timesteps`), env steps.
        lines: how many progress lines over the budget (>= 1).
        stream: where to print; default `sys.stdout` at the time of each line.

    A line: `steps 2048/20000 (10%) | 310 steps/s | elapsed 7 s | ETA 58 s | episodes 31 |
    return 13.2 | crashed 0.26`; return and crash rate are over the episodes finished since
    the previous line (left out when none finished).
    """

    def __init__(self, total_timesteps: int, lines: int = 10, stream: TextIO | None = None) -> None:
        super().__init__(0)
        if int(lines) != lines or lines < 1:
            raise ValueError(f"lines must be an integer >= 1, got {lines!r}")
        self.total = max(int(total_timesteps), 1)
        self.lines = int(lines)
        self.stream = stream
        self.printed = 0
        self._next = 1
        self._t0 = 0.0
        self._ret = np.zeros(0)
        self._episodes = 0
        self._returns: list[float] = []
        self._crashes: list[float] = []

    def _on_training_start(self) -> None:
        self._t0 = time.perf_counter()
        self._ret = np.zeros(self.training_env.num_envs)

    def _on_step(self) -> bool:
        rewards = np.asarray(self.locals["rewards"], dtype=np.float64).reshape(-1)
        dones = np.asarray(self.locals["dones"]).reshape(-1)
        self._ret += rewards
        for i in np.flatnonzero(dones):
            self._episodes += 1
            self._returns.append(float(self._ret[i]))
            self._crashes.append(float(bool(self.locals["infos"][i].get("crashed", False))))
            self._ret[i] = 0.0
        # line k is due once k / lines of the budget is done
        if self.num_timesteps * self.lines >= self._next * self.total:
            self._print()
            self._next = self.num_timesteps * self.lines // self.total + 1
        return True

    def _on_training_end(self) -> None:
        if self._returns or self.printed == 0:
            self._print()

    def _print(self) -> None:
        elapsed = time.perf_counter() - self._t0
        n = self.num_timesteps
        rate = n / elapsed if elapsed > 0 else float("nan")
        eta = max(self.total - n, 0) / rate if rate > 0 else float("nan")
        parts = [f"steps {n}/{self.total} ({100.0 * n / self.total:.0f}%)",
                 f"{rate:.0f} steps/s", f"elapsed {elapsed:.0f} s", f"ETA {eta:.0f} s",
                 f"episodes {self._episodes}"]
        if self._returns:
            parts.append(f"return {np.mean(self._returns):.2f}")
            parts.append(f"crashed {np.mean(self._crashes):.2f}")
        self._returns, self._crashes = [], []
        print(" | ".join(parts), file=self.stream or sys.stdout, flush=True)
        self.printed += 1
