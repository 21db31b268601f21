"""Training samples from recordings: the learned model's inputs and the true futures.

A sample is one agent at one issue instant t0 (every `interval_s` from the recording's first
frame): its features (`features.history_features` of `Recording.scene_at(t0)`, the very path
`LearnedPredictor.predict` takes) and its true positions at t0 + j pred_dt, j = 1..P, in its
own frame (`features.to_agent_frame`, units of POS_SCALE). Only agents of `agent_types`
whose future is observed at all P points are kept (glk-bench's "complete future").

Splits (`split_by_time`): a sample belongs to the training part when its whole future ends
by the split instant (t0 + horizon <= t_split) and to the validation part when it is issued
at or after it (t0 >= t_split), so no training target lies in the validation window.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from glk_env.bench.protocol import DEFAULT_AGENT_TYPES
from glk_env.data.recording import Recording
from glk_env.predictors.learned.config import LearnedConfig
from glk_env.predictors.learned.features import (
    POS_SCALE,
    agent_frames,
    history_features,
    to_agent_frame,
)

__all__ = ["Samples", "samples_from_recording", "split_by_time"]


@dataclass(frozen=True)
class Samples:
    """S samples: features `[S, H, F]` float32, target `[S, P, 2]` float32 (agent frame,
    units of POS_SCALE), t0 `[S]` s, agent `[S]` int64, recording `[S]` int (index)."""

    features: np.ndarray
    target: np.ndarray
    t0: np.ndarray
    agent: np.ndarray
    recording: np.ndarray

    @property
    def size(self) -> int:
        return int(self.t0.shape[0])

    def subset(self, keep: np.ndarray) -> Samples:
        return Samples(self.features[keep], self.target[keep], self.t0[keep], self.agent[keep],
                       self.recording[keep])

    @staticmethod
    def concat(parts: list[Samples], cfg: LearnedConfig) -> Samples:
        if not parts:
            h, p = cfg.obs_steps, cfg.pred_steps
            return Samples(np.zeros((0, h, 5), np.float32), np.zeros((0, p, 2), np.float32),
                           np.zeros(0), np.zeros(0, np.int64), np.zeros(0, np.int64))
        return Samples(*(np.concatenate([getattr(s, f) for s in parts]) for f in
                         ("features", "target", "t0", "agent", "recording")))


def samples_from_recording(
    recording: Recording,
    cfg: LearnedConfig,
    *,
    interval_s: float = 0.5,
    index: int = 0,
    agent_types: tuple[str, ...] | None = DEFAULT_AGENT_TYPES,
) -> Samples:
    """Every sample of one recording (see the module docstring); `index` tags its rows."""
    if not (math.isfinite(interval_s) and interval_s > 0):
        raise ValueError(f"interval_s must be a finite number > 0, got {interval_s!r}")
    future = cfg.pred_dt * np.arange(1, cfg.pred_steps + 1)
    last = recording.end_time - cfg.horizon_s
    if recording.num_rows == 0 or last < recording.start_time:
        return Samples.concat([], cfg)
    t0s = recording.start_time + interval_s * np.arange(
        math.floor((last - recording.start_time) / interval_s + 1e-9) + 1)
    parts: list[Samples] = []
    for t0 in t0s:
        scene = recording.scene_at(float(t0), history_s=cfg.history_s, history_dt=cfg.obs_dt,
                                   agent_types=None)
        if scene.num_agents == 0:
            continue
        truth, found = recording.positions_at(scene.ids, scene.time + future)
        keep = found.all(axis=1)
        if agent_types is not None:
            rows, _ = recording.rows_at(scene.ids, np.full(scene.ids.shape,
                                                           recording.frame_at(scene.time)))
            keep &= np.isin(recording.agent_type[rows], np.asarray(agent_types))
        idx = np.flatnonzero(keep)
        if idx.size == 0:
            continue
        sub = scene.select(idx)
        origin, rot = agent_frames(sub)
        target = to_agent_frame(truth[idx], origin, rot) / POS_SCALE
        parts.append(Samples(history_features(sub, cfg), target.astype(np.float32),
                             np.full(idx.size, scene.time), sub.ids.copy(),
                             np.full(idx.size, index, dtype=np.int64)))
    return Samples.concat(parts, cfg)


def split_by_time(
    samples: Samples, t_split: float, horizon_s: float
) -> tuple[Samples, Samples]:
    """(train: t0 + horizon_s <= t_split, validation: t0 >= t_split)."""
    train = samples.t0 + horizon_s <= t_split + 1e-9
    val = samples.t0 >= t_split - 1e-9
    return samples.subset(train), samples.subset(val)
