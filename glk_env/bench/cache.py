"""Per-task result files: a finished task is never computed twice for the same `--out`.

A task's result is two files in the cache folder, named by `BenchTask.key`: `<key>.npz` (the
per-prediction arrays) and `<key>.json` (the record and each model's num_modes / timing),
written in that order, each to a temporary name and renamed, so a run stopped at any instant
leaves either a whole entry or none. Reading an entry back gives the same `BenchResult`: the
JSON keeps NaN and every float round-trips exactly.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from glk_env.bench.protocol import BenchResult, ModelErrors
from glk_env.bench.tasks import BenchTask

__all__ = ["TaskCache"]

_FORMAT = "glk-bench-task/1"


def _plain(value: Any) -> Any:
    """json.dumps `default`: numpy scalars and arrays as Python objects."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"cannot write {type(value).__name__} to a task cache file")


class TaskCache:
    """The cache folder of one output directory (`<out>/tasks`)."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)

    def _paths(self, task: BenchTask) -> tuple[Path, Path]:
        return self.folder / f"{task.key}.json", self.folder / f"{task.key}.npz"

    def has(self, task: BenchTask) -> bool:
        meta, arrays = self._paths(task)
        return meta.is_file() and arrays.is_file()

    def save(self, task: BenchTask, result: BenchResult) -> None:
        """Write the entry of `task` (atomic per file; the JSON last marks it whole)."""
        self.folder.mkdir(parents=True, exist_ok=True)
        meta_path, npz_path = self._paths(task)
        tmp = npz_path.with_name(npz_path.stem + f".tmp{os.getpid()}.npz")
        result.save_npz(tmp)
        os.replace(tmp, npz_path)
        meta = {
            "format": _FORMAT,
            "record": result.record,
            "models": {n: {"num_modes": m.num_modes, "predict_s": m.predict_s,
                           "observe_s": m.observe_s} for n, m in result.models.items()},
        }
        tmp = meta_path.with_name(meta_path.name + f".tmp{os.getpid()}")
        tmp.write_text(json.dumps(meta, default=_plain))  # NaN kept (allow_nan)
        os.replace(tmp, meta_path)

    def load(self, task: BenchTask) -> BenchResult | None:
        """The cached result of `task`, or None when there is none or it is unreadable."""
        meta_path, npz_path = self._paths(task)
        try:
            meta = json.loads(meta_path.read_text())
            if meta.get("format") != _FORMAT:
                return None
            with np.load(npz_path) as z:
                arrays = {k: z[k] for k in z.files}
        except (OSError, ValueError, KeyError):
            return None  # a damaged entry is recomputed
        fields = [f.name for f in dataclasses.fields(ModelErrors)
                  if f.name not in ("num_modes", "predict_s", "observe_s")]
        try:
            models = {
                name: ModelErrors(**{f: arrays[f"{name}/{f}"] for f in fields}, **info)
                for name, info in meta["models"].items()
            }
            return BenchResult(record=meta["record"], agent=arrays["agent"], t0=arrays["t0"],
                               models=models)
        except (KeyError, TypeError):
            return None
