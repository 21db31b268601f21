"""Bench tasks: plain, picklable records in and out, run the same way by every backend.

A `BenchTask` names one recording file, or one time shard of it, with everything needed to
evaluate it (models by registry name, a frozen `Protocol`, lanes, fps); `run_task(task)` loads
the file in the process that runs it, evaluates it and returns a `TaskOutcome`, catching any
error so that one bad recording never stops the others. A serial loop, a process pool and Ray
call the same `run_task` (`glk_env.bench.runner`); the parent only ever holds paths and results.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import time
import traceback
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from glk_env.bench.protocol import BenchResult, Protocol

__all__ = ["BenchTask", "TaskOutcome", "plan_tasks", "run_task", "shard_windows"]


@dataclass(frozen=True)
class BenchTask:
    """One unit of bench work (a picklable record).

    Attributes:
        path: the recording file (CitySim CSV(.gz) or AV2 parquet), as given.
        lanes: a glk-lanes/1 path, "from_tracks", or None (the loader's rules).
        models: registry names; None for the paper's five that are registered.
        protocol: the evaluation protocol.
        fps: frame rate override of a CSV, or None.
        shard: `(a, b)` s after the window start (see `evaluate_recording`), or None for the
            whole recording.
        shard_index, shard_count: position of the shard among its recording's shards.
        input_index: position of the recording in the input list (the merge order).
        fingerprint: size and mtime of the input files when planned, so a cached result of
            an edited file is not reused.
        params: a `glk-params/1` file (`glk-fit`) the models are built with, or None for
            the registry defaults.
    """

    path: str
    lanes: str | None
    models: tuple[str, ...] | None
    protocol: Protocol
    fps: float | None = None
    shard: tuple[float, float] | None = None
    shard_index: int = 0
    shard_count: int = 1
    input_index: int = 0
    fingerprint: tuple[tuple[str, int, int], ...] = ()
    lanes_from: str | None = None
    estimator: str = "causal"
    lanes_split: float | None = None
    params: str | None = None

    @property
    def label(self) -> str:
        """The recording's file name, with the shard when there are several."""
        name = Path(self.path).name
        if self.shard_count == 1:
            return name
        return f"{name} [shard {self.shard_index + 1}/{self.shard_count}]"

    @property
    def size_bytes(self) -> int:
        """Bytes of the input files when planned: the runner starts the biggest first."""
        return sum(size for _, size, _ in self.fingerprint)

    @property
    def key(self) -> str:
        """A file-name-safe id, unique for the task's inputs and options (the cache key)."""
        doc = {
            "path": str(Path(self.path).resolve()), "lanes": self.lanes, "models": self.models,
            "protocol": self.protocol.to_dict(), "fps": self.fps, "shard": self.shard,
            "fingerprint": self.fingerprint, "lanes_from": self.lanes_from,
            "estimator": self.estimator, "lanes_split": self.lanes_split,
        }
        digest = hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]
        stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", Path(self.path).name.split(".")[0])[:48]
        return f"{stem or 'recording'}-{self.shard_index:04d}-{digest}"


@dataclass(frozen=True)
class TaskOutcome:
    """What `run_task` returns (a picklable record).

    Attributes:
        task: the task.
        result: the `BenchResult` (None when it failed); record["path"] and
            record["lanes_path"] are set.
        error: `"<ExceptionType>: <message>"` when it failed, else None.
        stage: "load" (the file could not be read) or "evaluate" (a model failed).
        seconds: wall time of the task, s.
        pid: the process that ran it.
        peak_rss_bytes: that process's peak resident set size so far, bytes (0 when the
            platform does not say).
        detail: the traceback of a failure (for a log), else "".
        started, finished: `time.time()` of the task's start and end in the process that ran
            it, s since the epoch (the runner's timeline of where the parallel time went;
            on a cluster they include the clock offsets between machines).
    """

    task: BenchTask
    result: BenchResult | None
    error: str | None = None
    stage: str = "evaluate"
    seconds: float = 0.0
    pid: int = 0
    peak_rss_bytes: int = 0
    detail: str = field(default="", repr=False)
    started: float = 0.0
    finished: float = 0.0

    @property
    def ok(self) -> bool:
        return self.error is None


def peak_rss_bytes() -> int:
    """This process's peak RSS, bytes (ru_maxrss is KiB on Linux, bytes on macOS)."""
    try:
        import resource
        import sys
    except ImportError:  # Windows
        return 0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak if sys.platform == "darwin" else peak * 1024)


def task_models(task: BenchTask) -> tuple[list[Any] | None, dict[str, Any] | None]:
    """(the models `evaluate_path` gets, the "params" record) of a task.

    Without a params file: the registry names (fresh defaults). With one: fresh instances
    built with the file's parameters, and the record of what was used (with "skipped", the
    paper models that are not registered)."""
    names = None if task.models is None else list(task.models)
    if task.params is None:
        return names, None
    from glk_env.bench.protocol import PAPER_MODELS
    from glk_env.predictors import available
    from glk_env.predictors.param_file import load_params, make_with_params

    params = load_params(task.params)
    chosen = names or [m for m in PAPER_MODELS if m in available()]
    skipped = [] if names else [m for m in PAPER_MODELS if m not in available()]
    used = {n: params.to_json()["models"][n] for n in chosen if n in params.models}
    record = {"path": task.params, "predict_dt": params.predict_dt, "models": used,
              "skipped": skipped}
    return [make_with_params(n, params) for n in chosen], record


def run_task(task: BenchTask) -> TaskOutcome:
    """Load and evaluate one task; never raises for a bad file or a failing model.

    The recording is read once (stage "load": a file that cannot be read is the user's to
    fix), then evaluated as `evaluate_path` would (stage "evaluate")."""
    from glk_env.bench.protocol import evaluate_recording, protocol_for
    from glk_env.data.io import FROM_TRACKS, load_recording

    started, tic = time.time(), time.perf_counter()
    stage = "load"
    try:
        lanes: str | Path | None = task.lanes
        if lanes is not None and lanes != FROM_TRACKS:
            lanes = Path(lanes)
        recording = load_recording(task.path, fps=task.fps, lanes=lanes,
                                   estimator=task.estimator, lanes_from=task.lanes_from,
                                   lanes_split=task.lanes_split)
        stage = "evaluate"
        models, params_record = task_models(task)
        result = evaluate_recording(recording, models, protocol_for(recording, task.protocol),
                                    shard=task.shard)
        if params_record is not None:
            result.record["skipped_models"] = params_record.pop("skipped")
        result.record["params"] = params_record
        result.record["path"] = task.path
        result.record["lanes_path"] = task.lanes
    except Exception as exc:  # every failure is reported by recording, the others go on
        return TaskOutcome(task, None, f"{type(exc).__name__}: {exc}", stage,
                           time.perf_counter() - tic, os.getpid(), peak_rss_bytes(),
                           traceback.format_exc(), started, time.time())
    return TaskOutcome(task, result, None, stage, time.perf_counter() - tic, os.getpid(),
                       peak_rss_bytes(), "", started, time.time())


def shard_windows(duration_s: float, shard_s: float | None) -> list[tuple[float, float] | None]:
    """`[None]` without sharding, else `[(-inf, S), (S, 2 S), ..., ((k-1) S, inf)]`.

    k = ceil(duration_s / S); the open ends catch issue instants that frame rounding moves
    just outside the window, so the shards partition them.
    """
    if shard_s is None:
        return [None]
    if not (math.isfinite(shard_s) and shard_s > 0):
        raise ValueError(f"shard length must be a finite number of seconds > 0, got {shard_s!r}")
    k = max(1, math.ceil(duration_s / shard_s - 1e-9))
    if k == 1:
        return [None]
    edges = [-math.inf, *(i * shard_s for i in range(1, k)), math.inf]
    return [(edges[i], edges[i + 1]) for i in range(k)]


def _fingerprint(*paths: str | None) -> tuple[tuple[str, int, int], ...]:
    files = list(paths)
    for p in paths:
        if p is not None and p.lower().endswith((".csv", ".csv.gz")):
            from glk_env.data.io import lanes_sidecar

            files.append(str(lanes_sidecar(p)))  # read when no lanes are given
        if p is not None and p.lower().endswith(".parquet"):
            from glk_env.data.av2 import find_av2_map

            try:  # the map beside an AV2 scenario is an input too
                files.append(str(find_av2_map(p)))
            except FileNotFoundError:
                pass  # the task reports it
    out = []
    for p in files:
        if p is not None and os.path.isfile(p):
            st = os.stat(p)
            out.append((os.path.basename(p), st.st_size, st.st_mtime_ns))
    return tuple(out)


def plan_tasks(
    inputs: Sequence[tuple[str | Path, str | Path | None] | Mapping[str, Any]],
    models: Sequence[str] | None,
    protocol: Protocol,
    *,
    fps: float | None = None,
    shard_s: float | None = None,
    estimator: str = "causal",
    lanes_split: float | None = None,
    params: str | Path | None = None,
) -> list[BenchTask]:
    """The tasks of the inputs, without reading any recording.

    An input is `(recording, lanes)` or a mapping with "path" and optionally "lanes",
    "lanes_from", "fps" (per recording; `fps` is the default for all).

    Each recording gives `ceil(protocol.duration_s / shard_s)` shard tasks (one without
    `shard_s`), in input order then time order: the order the results are merged in.
    """
    windows = shard_windows(protocol.duration_s, shard_s)
    names = None if models is None else tuple(models)
    tasks = []
    for i, given in enumerate(inputs):
        item: dict[str, Any] = (dict(given) if isinstance(given, Mapping)
                                else {"path": given[0], "lanes": given[1]})
        lanes_s = None if item.get("lanes") is None else str(item["lanes"])
        other = None if item.get("lanes_from") is None else str(item["lanes_from"])
        rec_fps = fps if item.get("fps") is None else float(item["fps"])
        params_s = None if params is None else str(params)
        finger = _fingerprint(str(item["path"]), lanes_s, other, params_s)
        for j, window in enumerate(windows):
            tasks.append(BenchTask(str(item["path"]), lanes_s, names, protocol, rec_fps,
                                   window, j, len(windows), i, finger, other, estimator,
                                   lanes_split, params_s))
    return tasks
