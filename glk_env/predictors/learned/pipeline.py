"""Recordings in, checkpoint out: what one `glk-train` run does, as a function.

`train_on_recordings` loads every recording with `glk_env.data.io.load_recording` (the
files glk-bench reads), turns them into `dataset.Samples`, splits them (by recording when
validation recordings are given, else by time at 1 - val_fraction of each recording), trains
(`train.fit`) and writes the checkpoint and its JSON record (`checkpoint.save_checkpoint`).
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from glk_env.predictors.learned.checkpoint import FORMAT, VERSION, save_checkpoint
from glk_env.predictors.learned.config import LearnedConfig
from glk_env.predictors.learned.dataset import Samples, samples_from_recording, split_by_time
from glk_env.predictors.learned.train import TrainSettings, fit

__all__ = ["DataSpec", "train_on_recordings"]


@dataclass(frozen=True)
class DataSpec:
    """Which recordings and how they are cut into samples.

    Attributes:
        train: recording files (CitySim CSV(.gz) or AV2 parquet).
        val: validation recordings; empty for a time split of `train`.
        val_fraction: with no `val`, the last fraction of each recording validates (0.2).
        interval_s: s between issue instants of the samples (0.5).
        fps: frame rate of CSV files (None: the reader's 30).
    """

    train: tuple[Path, ...]
    val: tuple[Path, ...] = ()
    val_fraction: float = 0.2
    interval_s: float = 0.5
    fps: float | None = None

    def validate(self) -> None:
        if not self.train:
            raise ValueError("no training recording given")
        for path in (*self.train, *self.val):
            if not Path(path).is_file():
                raise ValueError(f"{path}: recording file not found")
        if not self.val and not (0.0 < self.val_fraction < 1.0):
            raise ValueError(f"val_fraction must be in (0, 1), got {self.val_fraction!r}")


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _load(paths: Sequence[Path], cfg: LearnedConfig, spec: DataSpec, first: int
          ) -> tuple[list[Samples], list[dict[str, Any]], list[tuple[float, float]]]:
    from glk_env.data.io import load_recording

    parts, info, spans = [], [], []
    for i, path in enumerate(paths):
        rec = load_recording(path, fps=spec.fps)
        parts.append(samples_from_recording(rec, cfg, interval_s=spec.interval_s,
                                            index=first + i))
        info.append({"path": str(path), "sha256": _sha256(path), "fps": rec.fps,
                     "start_time_s": rec.start_time, "end_time_s": rec.end_time,
                     "num_agents": int(rec.agent_ids.size)})
        spans.append((rec.start_time, rec.end_time))
    return parts, info, spans


def _split(spec: DataSpec, cfg: LearnedConfig
           ) -> tuple[Samples, Samples, dict[str, Any]]:
    parts, info, spans = _load(spec.train, cfg, spec, 0)
    if spec.val:
        val_parts, val_info, _ = _load(spec.val, cfg, spec, len(spec.train))
        train, val = Samples.concat(parts, cfg), Samples.concat(val_parts, cfg)
        split: dict[str, Any] = {"by": "recording", "val": val_info}
    else:
        trains, vals = [], []
        for samples, (t0, t1), entry in zip(parts, spans, info, strict=True):
            t_split = t0 + (1.0 - spec.val_fraction) * (t1 - t0)
            a, b = split_by_time(samples, t_split, cfg.horizon_s)
            trains.append(a)
            vals.append(b)
            entry["split_time_s"] = t_split
        train, val = Samples.concat(trains, cfg), Samples.concat(vals, cfg)
        split = {"by": "time", "val_fraction": spec.val_fraction}
    split.update(train_recordings=info, n_train=train.size, n_val=val.size,
                 interval_s=spec.interval_s)
    return train, val, split


def train_on_recordings(
    spec: DataSpec,
    cfg: LearnedConfig,
    settings: TrainSettings,
    out: str | Path,
    *,
    protocol: str = "custom",
    command: str = "",
    progress: bool = True,
    tensorboard_dir: str | Path | None = None,
) -> dict[str, Any]:
    """Train on `spec` and write `out` (.pt) plus `out` with .json; returns the JSON record.

    The record holds the data (paths, sha256, split), the horizon and history, the config,
    the settings, the per-epoch losses, the best epoch and the installed versions; the JSON
    file adds `command` and the wall time.
    """
    from glk_env.versions import installed_versions

    spec.validate()
    cfg.validate()
    settings.validate()
    tic = time.perf_counter()
    train, val, split = _split(spec, cfg)
    state, logs, best = fit(train, val, cfg, settings, progress=progress,
                            tensorboard_dir=tensorboard_dir)
    record: dict[str, Any] = {
        "format": FORMAT, "version": VERSION, "protocol": protocol,
        "horizon_s": cfg.horizon_s, "history_s": cfg.history_s,
        "config": cfg.to_dict(), "settings": settings.to_dict(), "data": split,
        "epochs": [{k: (None if v != v else v) for k, v in vars(e).items()} for e in logs],
        "best_epoch": best, "versions": installed_versions(),
    }
    # the command and the wall time go to the JSON only: the checkpoint's bytes then depend
    # on the data, the config, the settings and the output file name, not on --quiet etc.
    extra = {"command": command, "wall_s": round(time.perf_counter() - tic, 1)}
    save_checkpoint(out, cfg, state, record, json_extra=extra)
    return {**record, **extra}
