"""The evaluation protocol of the paper (Section "Evaluation") as a pure function of one recording.

`evaluate_recording(recording, models, protocol)` returns a `BenchResult`: a plain,
JSON-ready `record` dict plus the per-prediction error arrays (kept in memory for the plots,
optionally saved as `.npz`). Each recording is an independent task: nothing is shared between
calls, so recordings can be spread over processes or a cluster without touching the models.

The protocol (paper defaults; `Protocol` documents every choice):

- issue instants t0 = start + k * interval_s, k = 0, 1, ..., with t0 < start + duration_s
  (half-open window "first 100 s of each" recording; the ground truth of a prediction issued
  near the end of the window may lie after it), each matched to the nearest frame; `start` is
  the recording's first frame, or `start_s` when given (e.g. the window of a replay episode);
- each prediction covers horizon_s; errors are taken at step_s, 2 step_s, ..., horizon_s
  (12 points for 6 s / 0.5 s) and only for agents of `agent_types` whose ground truth exists
  at all of those points ("complete future");
- an agent is predicted only once it has min_history_s of contiguous history (present at every
  frame step of the last min_history_s, the issue frame included): before that the causal
  state estimate (`glk_env.data.state_estimation`) rests on a few frames only;
- predictions issued less than ignore_first_s after an agent first appears
  (`Recording.first_time`) are dropped (Table 2 uses 2 s);
- ground truth at t0 + j step_s is the recording's nearest frame (`Recording.positions_at`;
  exact when step_s is a whole number of frames, e.g. 0.5 s at 10 or 30 fps);
- predictors run at predict_dt (must divide step_s) and are sampled at the step points;
- stateful predictors (those overriding `Predictor.observe`, e.g. the IDM particle filter) are
  `reset()` at `start` and fed `observe(recording.scene_at(t))` on the frames
  t = start + k * observe_dt (plus every issue instant) in time order, up to and including the
  instant of each prediction, before it is made;
- scenes carry `history_s` of history at `history_dt` spacing (default one frame).

`docs/consistency.md` shows how the same numbers come out of the replay env with
`PredictionWrapper` (`tests/test_consistency.py`).

Definitions of the numbers (see `glk_env.metrics`): "ade"/"fde" use each prediction's most
probable mode (the only one for unimodal models); "min_ade"/"min_fde" the best mode (the paper:
"the prediction closest to the ground truth is used"); "miss_rate" is the fraction with
minFDE > miss_threshold_m; "nll" is the Gaussian-mixture NLL of the true positions, averaged over
the step points and then over predictions; "coverage" gives, at `coverage_horizons_s`, the
fraction of true positions inside the p-ellipse of the most probable mode ("mode_68" for
p = 0.68) and, for multimodal models, inside the mixture's p highest-density region
("mixture_68"; `glk_env.metrics.calibration` defines both). A model with no prediction has
count 0 and NaN values (written as null in JSON).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time as _time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from glk_env.data.recording import Recording
from glk_env.geometry.map_index import MapIndex
from glk_env.metrics.calibration import (
    DEFAULT_HDR_SAMPLES,
    DEFAULT_HDR_SEED,
    coverage,
    ellipse_level,
    mixture_hdr_level,
)
from glk_env.metrics.displacement import (
    DEFAULT_MISS_THRESHOLD_M,
    ade,
    masked_mean,
    min_ade,
    min_fde,
    weighted_ade,
    weighted_fde,
)
from glk_env.metrics.probabilistic import mixture_nll
from glk_env.predictors.base import Prediction, Predictor, available, make, time_grid
from glk_env.predictors.joint import predict_together_timed

__all__ = [
    "DEFAULT_AGENT_TYPES",
    "PAPER_MODELS",
    "BenchResult",
    "ModelErrors",
    "Protocol",
    "aligned_prediction",
    "drop_first_seconds",
    "evaluate_path",
    "evaluate_recording",
    "frame_step",
    "has_history",
    "is_stateful",
    "protocol_for",
    "resolve_models",
    "score_sample_index",
    "show_progress",
]

PAPER_MODELS: tuple[str, ...] = ("cv", "ls-cv", "glk-cv", "ls-idm", "glk-idm")
"""The five baselines of the paper's Tables 1 and 2."""

DEFAULT_AGENT_TYPES: tuple[str, ...] = (
    "vehicle", "car", "truck", "bus", "motorcycle", "motorcyclist",
)
"""Agent types evaluated by default: the paper evaluates "vehicle trajectories" only."""

_EPS = 1e-9


@dataclass(frozen=True)
class Protocol:
    """How predictions are issued and scored (paper defaults).

    Attributes:
        horizon_s: prediction horizon, s (6).
        interval_s: time between issue instants, s (0.5).
        step_s: spacing of the scored points, s (0.5, so 12 points over 6 s).
        duration_s: length of the evaluated window from the recording's start, s (100).
        ignore_first_s: drop predictions issued within this time of an agent's first
            appearance, s (0; Table 2: 2).
        predict_dt: the predictors' internal step, s; must divide step_s (0.1).
        observe_dt: spacing of the scenes fed to stateful predictors, s (0.1; rounded to
            whole frames, at least one frame).
        miss_threshold_m: miss when the best mode's FDE exceeds it, m (2).
        agent_types: evaluated agent types (None: all). Scenes given to the predictors
            always hold every agent (leaders for IDM may be of any type).
        history_s: length of the `AgentHistory` attached to the scenes, s (1).
        start_s: start of the evaluated window (first issue instant, reset and first scene of
            the stateful predictors), s on the recording's clock; None: the recording's first
            frame. Matched to the nearest frame.
        history_dt: spacing of that history, s; None: one frame (a replay env at
            `policy_frequency` f gives 1 / f).
        min_history_s: an agent is predicted only when it has been present at every frame
            step of the last min_history_s before the issue instant, s (0.5: the state
            estimate then rests on 0.5 s of track; 0 predicts from the first frame).
        coverage_horizons_s: times after the issue instant at which the calibration of the
            predicted distributions is reported, s ((1, 3, 6)); each a multiple of step_s,
            those beyond horizon_s are left out.
        coverage_levels: probabilities p of the reported regions ((0.68, 0.95)): the
            fraction of truths inside the p-ellipse of the most probable mode and inside the
            mixture's p highest-density region (`glk_env.metrics.calibration`).
        hdr_samples: Monte Carlo draws per component for the mixture's HDR level (1000).
        hdr_seed: seed of those draws (0).
    """

    horizon_s: float = 6.0
    interval_s: float = 0.5
    step_s: float = 0.5
    duration_s: float = 100.0
    ignore_first_s: float = 0.0
    predict_dt: float = 0.1
    observe_dt: float = 0.1
    miss_threshold_m: float = DEFAULT_MISS_THRESHOLD_M
    agent_types: tuple[str, ...] | None = DEFAULT_AGENT_TYPES
    history_s: float = 1.0
    start_s: float | None = None
    history_dt: float | None = None
    min_history_s: float = 0.5
    coverage_horizons_s: tuple[float, ...] = (1.0, 3.0, 6.0)
    coverage_levels: tuple[float, ...] = (0.68, 0.95)
    hdr_samples: int = DEFAULT_HDR_SAMPLES
    hdr_seed: int = DEFAULT_HDR_SEED

    def validate(self) -> None:
        """Raise ValueError naming the parameter when the protocol is inconsistent."""
        for name in ("horizon_s", "interval_s", "step_s", "duration_s", "predict_dt",
                     "observe_dt"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"Protocol.{name} must be a finite number > 0, got {value!r}")
        for name in ("ignore_first_s", "miss_threshold_m", "history_s", "min_history_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"Protocol.{name} must be a finite number >= 0, got {value!r}")
        if self.start_s is not None and not (
            isinstance(self.start_s, (int, float)) and math.isfinite(self.start_s)
        ):
            raise ValueError(f"Protocol.start_s must be None or a finite number, got "
                             f"{self.start_s!r}")
        if self.history_dt is not None and not (
            isinstance(self.history_dt, (int, float)) and math.isfinite(self.history_dt)
            and self.history_dt > 0
        ):
            raise ValueError(f"Protocol.history_dt must be None or a finite number > 0, got "
                             f"{self.history_dt!r}")
        try:
            time_grid(self.horizon_s, self.step_s)
        except ValueError as exc:
            raise ValueError(f"Protocol: horizon_s must be a multiple of step_s ({exc})") from None
        self._validate_coverage()
        ratio = self.step_s / self.predict_dt
        if abs(ratio - round(ratio)) > 1e-6 * max(1.0, ratio) or round(ratio) < 1:
            raise ValueError(
                f"Protocol.predict_dt={self.predict_dt} must divide step_s={self.step_s}"
            )

    def _validate_coverage(self) -> None:
        for h in self.coverage_horizons_s:
            ok = isinstance(h, (int, float)) and math.isfinite(h) and h > 0
            k = h / self.step_s if ok else math.nan
            if not (ok and abs(k - round(k)) <= 1e-6 * max(1.0, k)):
                raise ValueError(f"Protocol.coverage_horizons_s: {h!r} is not a positive "
                                 f"multiple of step_s={self.step_s}")
        for p in self.coverage_levels:
            if not (isinstance(p, (int, float)) and 0 < p < 1):
                raise ValueError(f"Protocol.coverage_levels: {p!r} is not a probability in "
                                 "(0, 1)")
        for name, lo in (("hdr_samples", 1), ("hdr_seed", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < lo:
                raise ValueError(f"Protocol.{name} must be an integer >= {lo}, got {value!r}")

    @property
    def coverage_index(self) -> np.ndarray:
        """`[H]` indices into `score_times` of the coverage horizons within horizon_s."""
        times = self.score_times
        wanted = [h for h in self.coverage_horizons_s if h <= self.horizon_s + _EPS]
        return np.array([int(np.argmin(np.abs(times - h))) for h in wanted], dtype=np.int64)

    @property
    def score_times(self) -> np.ndarray:
        """`[T]` s after the issue instant: step_s, 2 step_s, ..., horizon_s."""
        return time_grid(self.horizon_s, self.step_s)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["agent_types"] = None if self.agent_types is None else list(self.agent_types)
        d["coverage_horizons_s"] = [float(h) for h in self.coverage_horizons_s]
        d["coverage_levels"] = [float(p) for p in self.coverage_levels]
        return d


@dataclass(frozen=True)
class ModelErrors:
    """Per-prediction numbers of one model, aligned with `BenchResult.agent` / `.t0`.

    Attributes (P predictions, T score points):
        errors: `[P, T]` m, displacement of the most probable mode at each score point.
        ade, fde: `[P]` m, of the most probable mode.
        min_ade, min_fde: `[P]` m, over valid modes.
        weighted_ade, weighted_fde: `[P]` m, probability-weighted over modes.
        miss: `[P]` 1.0 / 0.0, minFDE > threshold.
        nll: `[P]` nats, mixture NLL averaged over the score points.
        mode_level: `[P, H]` level u = 1 - exp(-r2 / 2) of the truth in the most probable
            mode's Gaussian at the protocol's coverage horizons (inside the p-ellipse iff
            u <= p).
        mixture_level: `[P, H]` the truth's level in the mixture's highest-density regions
            (equal to mode_level for a single mode).
        num_modes: the largest number of modes the model returned.
        predict_s: wall time spent predicting, s (the models predict each scene together,
            `predict_together_timed`: a plan shared by several models is charged to each in
            equal shares).
        observe_s: wall time spent in `observe`, s (0 for stateless models).
    NaN marks a prediction the model did not return (no valid mode for that agent).
    """

    errors: np.ndarray
    ade: np.ndarray
    fde: np.ndarray
    min_ade: np.ndarray
    min_fde: np.ndarray
    weighted_ade: np.ndarray
    weighted_fde: np.ndarray
    miss: np.ndarray
    nll: np.ndarray
    mode_level: np.ndarray
    mixture_level: np.ndarray
    num_modes: int
    predict_s: float
    observe_s: float = 0.0


@dataclass(frozen=True)
class BenchResult:
    """One recording's evaluation.

    Attributes:
        record: JSON-ready summary (see `evaluate_recording`).
        agent: `[P]` int64 agent id of each prediction.
        t0: `[P]` s, issue instant of each prediction.
        models: model name -> its `ModelErrors` (same P for every model).
    """

    record: dict[str, Any]
    agent: np.ndarray
    t0: np.ndarray
    models: dict[str, ModelErrors] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return str(self.record["recording"])

    def save_npz(self, path: str | Path) -> Path:
        """Write the per-prediction arrays as `<model>/<field>` entries of one .npz file."""
        arrays: dict[str, np.ndarray] = {"agent": self.agent, "t0": self.t0}
        for name, m in self.models.items():
            for f in dataclasses.fields(m):
                value = getattr(m, f.name)
                if isinstance(value, np.ndarray):
                    arrays[f"{name}/{f.name}"] = value
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, **arrays)  # type: ignore[arg-type]
        return path


def drop_first_seconds(
    result: BenchResult, recording: Recording, ignore_first_s: float
) -> BenchResult:
    """The result `evaluate_recording` gives with `ignore_first_s` raised, without re-running.

    Dropping predictions issued in an agent's first seconds only filters the scored set (the
    models, their state and what they observe are unchanged), so Table 2 is a subset of
    Table 1: keep the predictions with t0 - first_time(agent) >= ignore_first_s. The record's
    protocol and summaries are recomputed; "predict_s"/"observe_s" stay those of the full run.

    Raises:
        ValueError: when `ignore_first_s` is below the protocol the result was made with.
    """
    done = float(result.record["protocol"]["ignore_first_s"])
    if not (math.isfinite(ignore_first_s) and ignore_first_s >= done):
        raise ValueError(f"ignore_first_s must be >= the result's own {done}, got "
                         f"{ignore_first_s!r}")
    keep = result.t0 - recording.first_time(result.agent) >= ignore_first_s - _EPS
    fields = set(_FIELDS)
    models = {
        name: dataclasses.replace(m, **{f: getattr(m, f)[keep] for f in fields})
        for name, m in result.models.items()
    }
    proto = dict(result.record["protocol"], ignore_first_s=float(ignore_first_s))
    t_count = round(proto["horizon_s"] / proto["step_s"])
    record = dict(result.record, protocol=proto, n_predictions=int(keep.sum()),
                  models={n: _summary(m, t_count, proto) for n, m in models.items()})
    return BenchResult(record=record, agent=result.agent[keep], t0=result.t0[keep],
                       models=models)


def is_stateful(predictor: Predictor) -> bool:
    """True when the predictor overrides `Predictor.observe` (it needs every scene)."""
    return type(predictor).observe is not Predictor.observe


def resolve_models(
    models: Sequence[str | Predictor] | None,
) -> tuple[list[tuple[str, Predictor]], list[str]]:
    """Names or instances -> ([(name, predictor)], skipped names).

    `None` means the paper's five (`PAPER_MODELS`) restricted to the registered ones; the
    missing ones are returned as skipped. Explicit unknown names raise ValueError listing the
    available ones; duplicated names raise ValueError.
    """
    skipped: list[str] = []
    if models is None:
        known = set(available())
        skipped = [m for m in PAPER_MODELS if m not in known]
        models = [m for m in PAPER_MODELS if m in known]
    out: list[tuple[str, Predictor]] = []
    for m in models:
        if isinstance(m, Predictor):
            out.append((m.name or type(m).__name__, m))
        elif isinstance(m, str):
            out.append((m, make(m)))
        else:
            raise ValueError(f"a model must be a registry name or a Predictor, got {m!r}")
    names = [n for n, _ in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"duplicated model names {dup}; give instances distinct .name values")
    return out, skipped


def _window_start(recording: Recording, protocol: Protocol) -> float:
    """s, the first issue instant: `protocol.start_s` or the recording's first frame."""
    return recording.start_time if protocol.start_s is None else float(protocol.start_s)


def _issue_frames(recording: Recording, protocol: Protocol) -> np.ndarray:
    """Frames of the issue instants that can still have a complete future."""
    start = _window_start(recording, protocol)
    last = min(start + protocol.duration_s - _EPS, recording.end_time - protocol.horizon_s + _EPS)
    if recording.num_rows == 0 or last < start - _EPS:
        return np.zeros(0, dtype=np.int64)
    k = np.arange(math.floor((last - start) / protocol.interval_s + 1e-9) + 1)
    t = start + k * protocol.interval_s
    t = t[t < start + protocol.duration_s - _EPS]
    return np.unique(recording.frame_at(t))


def _shard_frames(
    recording: Recording, protocol: Protocol, issue: np.ndarray,
    shard: tuple[float, float] | None,
) -> np.ndarray:
    """The issue frames whose time lies in `[a, b)` s after the window start (all when None).

    Shards `[-inf, S), [S, 2 S), ..., [k S, inf)` partition the issue frames, whatever the
    frame rounding: every issue instant falls in exactly one shard.
    """
    if shard is None:
        return issue
    a, b = float(shard[0]), float(shard[1])
    if not a < b:
        raise ValueError(f"shard must be (a, b) s with a < b, got {shard!r}")
    since = issue / recording.fps - _window_start(recording, protocol)
    return issue[(since >= a - _EPS) & (since < b - _EPS)]


def _observe_frames(recording: Recording, protocol: Protocol, issue: np.ndarray) -> np.ndarray:
    if issue.size == 0:
        return issue
    step = max(1, round(protocol.observe_dt * recording.fps))
    f0 = int(recording.frame_at(_window_start(recording, protocol)))
    grid = np.arange(f0, int(issue[-1]) + 1, step, dtype=np.int64)
    return np.union1d(np.intersect1d(grid, recording.frames), issue)


def frame_step(recording: Recording) -> int:
    """The recording's frame step: the most common frame difference inside tracks (1 if none)."""
    same = recording.agent[1:] == recording.agent[:-1]
    diffs = np.diff(recording.frame)[same]
    diffs = diffs[diffs > 0]
    if diffs.size == 0:
        return 1
    values, counts = np.unique(diffs, return_counts=True)
    return int(values[np.argmax(counts)])


def has_history(
    recording: Recording, ids: np.ndarray, frame: int, min_history_s: float, step: int
) -> np.ndarray:
    """`[n]` bool: agent present at frame, frame - step, ..., back over min_history_s.

    Uses only frames up to `frame` (the past)."""
    n_back = round(min_history_s * recording.fps / step)
    if n_back <= 0 or ids.size == 0:
        return np.ones(ids.shape[0], dtype=bool)
    back = frame - step * np.arange(n_back + 1, dtype=np.int64)
    _, found = recording.rows_at(ids[:, None], back[None, :])
    return np.asarray(found.all(axis=1))


def _eligible(
    recording: Recording, scene_ids: np.ndarray, frame: int, protocol: Protocol,
    step: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """(index into the scene `[n]`, truth `[n, T, 2]`) of the agents scored at `frame`;
    `step` is the recording's `frame_step`."""
    t0 = frame / recording.fps
    ids = scene_ids
    keep = has_history(recording, ids, frame, protocol.min_history_s, step)
    if protocol.agent_types is not None and ids.size:
        rows, _ = recording.rows_at(ids, np.full(ids.shape, frame))
        keep &= np.isin(recording.agent_type[rows], np.asarray(protocol.agent_types))
    if protocol.ignore_first_s > 0 and ids.size:
        keep &= t0 - recording.first_time(ids) >= protocol.ignore_first_s - _EPS
    truth, found = recording.positions_at(ids, t0 + protocol.score_times)
    keep &= found.all(axis=1)  # complete future: every score point observed
    idx = np.flatnonzero(keep)
    return idx, truth[idx]


def score_sample_index(protocol: Protocol) -> np.ndarray:
    """`[T]` indices into the predictions' time grid (`predict_dt` steps) of the score points."""
    pred_times = time_grid(protocol.horizon_s, protocol.predict_dt)
    return np.array([int(np.argmin(np.abs(pred_times - s))) for s in protocol.score_times])


def aligned_prediction(
    pred: Prediction, ids: np.ndarray, sample: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """`pred` matched to the scored agents `ids [n]` and sampled at the score points
    `sample [T]` (indices into `pred.times`): `(xy [n, M, T, 2], cov [n, M, T, 2, 2],
    prob [n, M], mode_valid [n, M])`, with zeros in the modes that are not valid (a model may
    return its agents in any order, leave some out, or give non-finite padding)."""
    n, t = ids.shape[0], sample.shape[0]
    # match by id
    if pred.ids.size:
        order = np.argsort(pred.ids, kind="stable")
        pos = np.clip(np.searchsorted(pred.ids[order], ids), 0, pred.ids.size - 1)
        found = pred.ids[order][pos] == ids
        row = order[pos]
    else:
        found, row = np.zeros(n, bool), np.zeros(n, np.int64)
    m = max(pred.num_modes, 1)
    if pred.ids.size and pred.num_modes:
        xy = pred.xy[row][:, :, sample]  # [n, M, T, 2]
        cov = pred.position_cov[row][:, :, sample]  # [n, M, T, 2, 2]
        prob = pred.prob[row]
        mode_valid = pred.valid[row] & found[:, None]
    else:
        xy, cov = np.zeros((n, m, t, 2)), np.zeros((n, m, t, 2, 2))
        prob, mode_valid = np.zeros((n, m)), np.zeros((n, m), bool)
    finite = np.isfinite(xy).all(axis=(2, 3))
    mode_valid = mode_valid & finite
    xy = np.where(mode_valid[:, :, None, None], xy, 0.0)
    cov = np.where(mode_valid[:, :, None, None, None], cov, 0.0)
    return xy, cov, prob, mode_valid


def _score(
    pred: Prediction, ids: np.ndarray, truth: np.ndarray, sample: np.ndarray, protocol: Protocol
) -> dict[str, np.ndarray]:
    """Per-prediction numbers of `pred` for agents `ids [n]` against `truth [n, T, 2]`."""
    xy, cov, prob, mode_valid = aligned_prediction(pred, ids, sample)
    per_mode_ade = ade(xy, truth)  # [n, M]
    best = np.argmax(np.where(mode_valid, prob, -1.0), axis=1)  # most probable valid mode
    has = np.any(mode_valid, axis=1)
    diff = np.take_along_axis(xy, best[:, None, None, None], axis=1)[:, 0] - truth
    errors = np.where(has[:, None], np.hypot(diff[..., 0], diff[..., 1]), np.nan)
    take = np.take_along_axis
    mfde = min_fde(xy, truth, None, mode_valid)
    return {
        "errors": errors,
        "ade": np.where(has, take(per_mode_ade, best[:, None], axis=1)[:, 0], np.nan),
        "fde": errors[:, -1],
        "min_ade": min_ade(xy, truth, None, mode_valid),
        "min_fde": mfde,
        "weighted_ade": weighted_ade(xy, truth, prob, None, mode_valid),
        "weighted_fde": weighted_fde(xy, truth, prob, None, mode_valid),
        "miss": np.where(np.isfinite(mfde), (mfde > protocol.miss_threshold_m) * 1.0, np.nan),
        "nll": mixture_nll(xy, cov, truth, prob, None, mode_valid),
        **_levels(xy, cov, truth, prob, mode_valid, best, has, protocol),
    }


def _levels(
    xy: np.ndarray,
    cov: np.ndarray,
    truth: np.ndarray,
    prob: np.ndarray,
    mode_valid: np.ndarray,
    best: np.ndarray,
    has: np.ndarray,
    protocol: Protocol,
) -> dict[str, np.ndarray]:
    """`mode_level`, `mixture_level` `[n, H]` at the coverage horizons (NaN: no prediction)."""
    h = protocol.coverage_index
    take = np.take_along_axis
    mean_b = take(xy[:, :, h], best[:, None, None, None], axis=1)[:, 0]  # [n, H, 2]
    cov_b = take(cov[:, :, h], best[:, None, None, None, None], axis=1)[:, 0]
    mode = np.where(has[:, None], ellipse_level(mean_b, cov_b, truth[:, h]), np.nan)
    if xy.shape[1] == 1:
        return {"mode_level": mode, "mixture_level": mode.copy()}
    mixture = mixture_hdr_level(xy[:, :, h], cov[:, :, h], truth[:, h], prob, None, mode_valid,
                                samples=protocol.hdr_samples, seed=protocol.hdr_seed)
    return {"mode_level": mode, "mixture_level": mixture}


_FIELDS = ("errors", "ade", "fde", "min_ade", "min_fde", "weighted_ade", "weighted_fde", "miss",
           "nll", "mode_level", "mixture_level")


def _coverage_summary(m: ModelErrors, protocol: dict[str, Any]) -> dict[str, Any]:
    """`{"horizons_s": [H], "mode_68": [H], "mode_95": [H], ...}`: fractions of truths inside
    the p-regions (p from the protocol; "mixture_*" only for multimodal models)."""
    horizon = float(protocol["horizon_s"])
    hs = [float(h) for h in protocol["coverage_horizons_s"] if h <= horizon + _EPS]
    out: dict[str, Any] = {"horizons_s": hs}
    kinds = ("mode", "mixture") if m.num_modes > 1 else ("mode",)
    for kind in kinds:
        levels = getattr(m, f"{kind}_level")
        for p in protocol["coverage_levels"]:
            out[f"{kind}_{100 * p:g}"] = [coverage(levels[:, j], p) for j in range(len(hs))]
    return out


def _summary(m: ModelErrors, t: int, protocol: dict[str, Any]) -> dict[str, Any]:
    mean_ade, count = masked_mean(m.ade)
    out: dict[str, Any] = {
        "ade": mean_ade,
        "fde": masked_mean(m.fde)[0],
        "n_predictions": count,
        "ade_per_horizon": [masked_mean(m.errors[:, j])[0] for j in range(t)],
        "nll": masked_mean(m.nll)[0],
        "num_modes": m.num_modes,
        "predict_s": m.predict_s,
        "observe_s": m.observe_s,
        "coverage": _coverage_summary(m, protocol),
    }
    if m.num_modes > 1:
        out["min_ade"] = masked_mean(m.min_ade)[0]
        out["min_fde"] = masked_mean(m.min_fde)[0]
        out["weighted_ade"] = masked_mean(m.weighted_ade)[0]
        out["weighted_fde"] = masked_mean(m.weighted_fde)[0]
        out["miss_rate"] = masked_mean(m.miss)[0]
    return out


def _empty_shape(field_name: str, t: int, protocol: Protocol) -> tuple[int, ...]:
    if field_name == "errors":
        return (0, t)
    if field_name.endswith("_level"):
        return (0, protocol.coverage_index.shape[0])
    return (0,)


def _warn_about_timing(recording: Recording, protocol: Protocol) -> None:
    """Warn where the protocol's times do not fit the recording (the results stay defined)."""
    name, fps = recording.name, recording.fps
    for what, value in (("step_s", protocol.step_s), ("interval_s", protocol.interval_s)):
        frames = value * fps
        if abs(frames - round(frames)) > 1e-6:
            warnings.warn(
                f"{name}: {what}={value:g} s is {frames:.3g} frames at {fps:g} fps; times are "
                "matched to the nearest frame, so some are off by up to half a frame",
                stacklevel=3,
            )
    if recording.num_rows:
        span = (float(recording.frame.max()) - float(recording.frame.min())) / fps
        if span < protocol.horizon_s:
            warnings.warn(
                f"{name}: the recording spans {span:.3g} s, less than the {protocol.horizon_s:g}"
                " s horizon: no prediction can have a complete future",
                stacklevel=3,
            )


def show_progress(requested: bool, stream: Any = None) -> bool:
    """Whether a requested tqdm bar is drawn: only on a terminal (or in a notebook, where
    tqdm.auto draws a widget). In a log file or a pipe a bar's carriage-return updates
    pile up into one huge line, so there it stays off.

    Args:
        requested: the caller asked for progress.
        stream: the bar's stream; default `sys.stderr` (tqdm's).
    """
    if not requested:
        return False
    stream = sys.stderr if stream is None else stream
    isatty = getattr(stream, "isatty", None)
    return bool(callable(isatty) and isatty()) or "ipykernel" in sys.modules


def evaluate_recording(
    recording: Recording,
    models: Sequence[str | Predictor] | None = None,
    protocol: Protocol | None = None,
    *,
    progress: bool = False,
    shard: tuple[float, float] | None = None,
) -> BenchResult:
    """Evaluate `models` on one recording under `protocol` (see the module docstring).

    Args:
        recording: the recording (its own lane map is used by the predictors).
        models: registry names and/or `Predictor` instances; None for the paper's five
            restricted to the registered ones.
        protocol: default `Protocol()` (the paper's Table 1).
        progress: show a tqdm progress bar (on a terminal only: see `show_progress`).
        shard: `(a, b)` s after the window start: score only the predictions issued in
            `[a, b)` (a time shard of a long recording, see `glk_env.bench.tasks`). Stateful
            models still observe every scene from the window start, so each prediction is the
            one the whole run makes; concatenating the shards in time order
            (`glk_env.bench.merge.merge_shards`) gives the whole run's arrays exactly.

    Returns:
        A `BenchResult` whose `record` is
        `{"recording": name, "protocol": {...}, "models": {name: {"ade", "fde",
        "n_predictions", "ade_per_horizon" [T], "nll", "num_modes", "predict_s", "observe_s",
        "coverage" {"horizons_s" [H], "mode_68" [H], "mode_95" [H], and for multimodal
        models "mixture_68", "mixture_95"}, and for multimodal models "min_ade", "min_fde",
        "weighted_ade", "weighted_fde", "miss_rate"}}, "skipped_models": [...],
        "n_issue_times": int, "n_predictions": int, "fps": float, "start_time_s": float,
        "end_time_s": float, "num_agents": int,
        "provenance": {how the file was read: "fps_source", "lanes_source", "estimator", ...}}`;
        the protocol dict also holds "state_estimator" (the recording's estimator).
    """
    protocol = protocol or Protocol()
    protocol.validate()
    _warn_about_timing(recording, protocol)
    resolved, skipped = resolve_models(models)
    for _, p in resolved:
        p.reset()
    stateful = [(n, p) for n, p in resolved if is_stateful(p)]
    issue, frames = _frame_schedule(recording, protocol, shard, bool(stateful))
    tally = _Tally.for_models([n for n, _ in resolved])
    bar = tqdm(frames, desc=f"bench {recording.name}", unit="frame",
               disable=not show_progress(progress), leave=False)
    index: MapIndex | None = None  # of the scenes' lane map, kept across frames
    scoring = _Scoring.of(recording, resolved, protocol)
    for frame, issuing in zip(bar, np.isin(frames, issue), strict=True):
        scene = recording.scene_at(float(frame) / recording.fps, history_s=protocol.history_s,
                                   history_dt=protocol.history_dt)
        tally.observe(stateful, scene)
        if issuing:
            index = scoring.predict_and_score(int(frame), scene, index, tally)
    bar.close()
    results = tally.model_errors(protocol)
    agent = _concat(tally.agents, np.zeros(0, np.int64))
    record = _result_record(recording, protocol, results, skipped, int(issue.size),
                            int(agent.size))
    return BenchResult(record=record, agent=agent, t0=_concat(tally.t0s, np.zeros(0)),
                       models=results)


def _frame_schedule(
    recording: Recording, protocol: Protocol, shard: tuple[float, float] | None, stateful: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """(issue frames of this shard, the frames visited in order).

    Without stateful models only the issue frames are visited; with them, the whole run's
    observation schedule up to this shard's last issue instant (so each prediction is the one
    the whole run makes)."""
    every = _issue_frames(recording, protocol)
    issue = _shard_frames(recording, protocol, every, shard)
    if not stateful:
        return issue, issue
    frames = _observe_frames(recording, protocol, every)
    return issue, (frames[frames <= issue[-1]] if issue.size else issue)


def _concat(parts: list[np.ndarray], empty: np.ndarray) -> np.ndarray:
    return np.concatenate(parts) if parts else empty


@dataclass
class _Tally:
    """What `evaluate_recording` gathers over the frames, per model: the per-prediction
    arrays of each issue instant (`parts[name][field]`), the most modes seen, the seconds
    spent in predict and observe; and the scored agents and issue times."""

    parts: dict[str, dict[str, list[np.ndarray]]]
    modes: dict[str, int]
    seconds: dict[str, float]
    observe_seconds: dict[str, float]
    agents: list[np.ndarray] = field(default_factory=list)
    t0s: list[np.ndarray] = field(default_factory=list)

    @classmethod
    def for_models(cls, names: list[str]) -> _Tally:
        return cls({n: {f: [] for f in _FIELDS} for n in names}, dict.fromkeys(names, 1),
                   dict.fromkeys(names, 0.0), dict.fromkeys(names, 0.0))

    def observe(self, stateful: list[tuple[str, Predictor]], scene: Any) -> None:
        """Every stateful model observes the scene (timed)."""
        for name, p in stateful:
            tic = _time.perf_counter()
            p.observe(scene)
            self.observe_seconds[name] += _time.perf_counter() - tic

    def model_errors(self, protocol: Protocol) -> dict[str, ModelErrors]:
        """Each model's `ModelErrors` (empty arrays of the right shape when nothing scored)."""
        t_count = protocol.score_times.shape[0]
        out: dict[str, ModelErrors] = {}
        for name, fields in self.parts.items():
            arrays = {f: _concat(v, np.zeros(_empty_shape(f, t_count, protocol)))
                      for f, v in fields.items()}
            out[name] = ModelErrors(**arrays, num_modes=self.modes[name],
                                    predict_s=self.seconds[name],
                                    observe_s=self.observe_seconds[name])
        return out


@dataclass(frozen=True)
class _Scoring:
    """What is fixed while one recording is evaluated: the models, the protocol, the
    recording's frame step, the predictions' time grid `[P]` and the score points' indices
    into it `[T]`."""

    recording: Recording
    resolved: list[tuple[str, Predictor]]
    protocol: Protocol
    step: int
    pred_times: np.ndarray
    sample: np.ndarray

    @classmethod
    def of(cls, recording: Recording, resolved: list[tuple[str, Predictor]],
           protocol: Protocol) -> _Scoring:
        return cls(recording, resolved, protocol, frame_step(recording),
                   time_grid(protocol.horizon_s, protocol.predict_dt),
                   score_sample_index(protocol))

    def predict_and_score(self, frame: int, scene: Any, index: MapIndex | None,
                          tally: _Tally) -> MapIndex | None:
        """At an issue frame: every model predicts the scene (together, timed) and is scored
        on the eligible agents, into `tally`. Returns the lane-map index to reuse."""
        protocol, recording = self.protocol, self.recording
        idx, truth = _eligible(recording, scene.ids, frame, protocol, self.step)
        if idx.size == 0:
            return index
        ids = scene.ids[idx]
        tally.agents.append(ids)
        tally.t0s.append(np.full(ids.shape, float(frame) / recording.fps))
        if scene.lanes is not None:
            index = MapIndex.reuse(index, scene.lanes)
        preds, spent = predict_together_timed([p for _, p in self.resolved], scene,
                                              protocol.horizon_s, protocol.predict_dt,
                                              index=index)
        for (name, _), pred, sec in zip(self.resolved, preds, spent, strict=True):
            tally.seconds[name] += sec
            if (pred.times.shape != self.pred_times.shape
                    or not np.allclose(pred.times, self.pred_times)):
                raise ValueError(f"model {name!r} returned times {pred.times[:3]}..., expected "
                                 f"time_grid({protocol.horizon_s}, {protocol.predict_dt})")
            tally.modes[name] = max(tally.modes[name], pred.num_modes)
            for f, v in _score(pred, ids, truth, self.sample, protocol).items():
                tally.parts[name][f].append(v)
        return index


def _result_record(
    recording: Recording, protocol: Protocol, results: dict[str, ModelErrors],
    skipped: list[str], n_issue_times: int, n_predictions: int,
) -> dict[str, Any]:
    """`evaluate_recording`'s record (see its docstring)."""
    t_count = protocol.score_times.shape[0]
    return {
        "recording": recording.name,
        # the state estimator is the reader's choice; recorded with the protocol it belongs to
        "protocol": {**protocol.to_dict(),
                     "state_estimator": recording.provenance.get("estimator", "unknown")},
        "provenance": dict(recording.provenance),
        "models": {n: _summary(m, t_count, protocol.to_dict()) for n, m in results.items()},
        "skipped_models": skipped,
        "n_issue_times": n_issue_times,
        "n_predictions": n_predictions,
        "fps": recording.fps,
        "start_time_s": recording.start_time,
        "end_time_s": recording.end_time,
        "num_agents": int(recording.agent_ids.size),
    }


def evaluate_path(
    path: str | Path,
    models: Sequence[str | Predictor] | None = None,
    protocol: Protocol | None = None,
    *,
    lanes: str | Path | None = None,
    fps: float | None = None,
    progress: bool = False,
    estimator: str = "causal",
    lanes_from: str | Path | None = None,
    lanes_split: float | None = None,
    shard: tuple[float, float] | None = None,
) -> BenchResult:
    """Load a recording file with `glk_env.data.io.load_recording` and evaluate it.

    The task form for spreading recordings over workers: only paths, names and a frozen
    `Protocol` cross the boundary. The record gets an extra key "path". With `lanes_split`
    the evaluated window starts at the split (`Protocol.start_s`): nothing scored went into
    the lanes.
    """
    from glk_env.data.io import load_recording  # the loaders pull in pandas/pyarrow

    recording = load_recording(path, fps=fps, lanes=lanes, estimator=estimator,
                               lanes_from=lanes_from, lanes_split=lanes_split)
    result = evaluate_recording(recording, models, protocol_for(recording, protocol),
                                progress=progress, shard=shard)
    result.record["path"] = str(path)
    return result


def protocol_for(recording: Recording, protocol: Protocol | None) -> Protocol:
    """The protocol a loaded recording is evaluated with (`evaluate_path`'s rule): `protocol`
    (default `Protocol()`) with the window starting at the lanes split when the recording's
    lanes were estimated from its first part (`lanes_split`), so nothing scored went into
    the lanes."""
    protocol = protocol or Protocol()
    split_s = recording.provenance.get("lanes_split_s")
    if split_s is not None:
        protocol = dataclasses.replace(protocol, start_s=float(split_s))
    return protocol
