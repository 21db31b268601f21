"""Deterministic merges of bench results: time shards into one recording, recordings into a pool.

Both merges concatenate the per-prediction arrays in a fixed order (shards in time order,
recordings in input order) and recompute the summaries from them with the protocol's own
`_summary`, so the numbers do not depend on which process computed which part, or when.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from glk_env.bench.protocol import _FIELDS, BenchResult, ModelErrors, _summary

__all__ = ["concat_models", "merge_shards", "pooled_record", "pooled_result"]


def _t_count(result: BenchResult) -> int:
    proto = result.record["protocol"]
    return round(proto["horizon_s"] / proto["step_s"])


def concat_models(parts: Sequence[BenchResult], name: str) -> ModelErrors:
    """Model `name`'s `ModelErrors` of `parts`, concatenated in the given order.

    `[P_1 + ... + P_k]` rows; num_modes is the largest, predict_s / observe_s the sums. Parts
    that did not run the model contribute nothing.
    """
    have = [r.models[name] for r in parts if name in r.models]
    t = _t_count(parts[0])
    arrays = {
        f: (np.concatenate([getattr(m, f) for m in have]) if have
            else np.zeros((0, t) if f == "errors" else 0))
        for f in _FIELDS
    }
    return ModelErrors(
        **arrays,
        num_modes=max((m.num_modes for m in have), default=1),
        predict_s=float(sum(m.predict_s for m in have)),
        observe_s=float(sum(m.observe_s for m in have)),
    )


def _model_names(parts: Sequence[BenchResult]) -> list[str]:
    names: list[str] = []
    for r in parts:
        names.extend(n for n in r.models if n not in names)
    return names


def merge_shards(parts: Sequence[BenchResult]) -> BenchResult:
    """One recording's result from its time shards, given in time order.

    The arrays are those of the unsharded run (the shards partition the issue instants and
    each prediction is made from the same scenes), so the record equals the unsharded one
    apart from the timing fields predict_s / observe_s (sums over the shards).

    Raises:
        ValueError: when `parts` is empty or mixes recordings.
    """
    if not parts:
        raise ValueError("merge_shards needs at least one shard")
    if len(parts) == 1:
        return parts[0]
    names = {r.name for r in parts}
    if len(names) != 1:
        raise ValueError(f"merge_shards got shards of several recordings: {sorted(names)}")
    first = parts[0]
    models = {n: concat_models(parts, n) for n in _model_names(parts)}
    agent = np.concatenate([r.agent for r in parts])
    t = _t_count(first)
    record = dict(
        first.record,
        models={n: _summary(m, t, first.record["protocol"]) for n, m in models.items()},
        n_issue_times=int(sum(r.record["n_issue_times"] for r in parts)),
        n_predictions=int(agent.size),
    )
    return BenchResult(record=record, agent=agent, t0=np.concatenate([r.t0 for r in parts]),
                       models=models)


def pooled_record(results: Sequence[BenchResult]) -> dict[str, Any]:
    """The summary over every prediction of every recording, in the order given.

    `{"n_recordings", "n_predictions", "n_issue_times", "models": {name: summary}}`; each
    summary is `evaluate_recording`'s over the concatenated predictions (so a recording
    weighs by its number of predictions, as in a pooled table of the paper's kind).
    """
    if not results:
        return {"n_recordings": 0, "n_predictions": 0, "n_issue_times": 0, "models": {}}
    t = _t_count(results[0])
    return {
        "n_recordings": len(results),
        "n_predictions": int(sum(r.agent.size for r in results)),
        "n_issue_times": int(sum(r.record["n_issue_times"] for r in results)),
        "models": {n: _summary(concat_models(results, n), t, results[0].record["protocol"])
                   for n in _model_names(results)},
    }


def pooled_result(results: Sequence[BenchResult]) -> BenchResult:
    """Every prediction of `results` as one `BenchResult` named "pooled" (for the plots).

    Its record is `pooled_record`'s plus "recording": "pooled"; agent ids repeat across
    recordings, so `agent` only tells predictions apart together with the recording.
    """
    if not results:
        raise ValueError("pooled_result needs at least one result")
    models = {n: concat_models(results, n) for n in _model_names(results)}
    record = {"recording": "pooled", **pooled_record(results)}
    return BenchResult(record=record, agent=np.concatenate([r.agent for r in results]),
                       t0=np.concatenate([r.t0 for r in results]), models=models)
