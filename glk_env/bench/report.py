"""Reports of `glk-bench`: results.json, results.md (Table-1-like), sorted-error PNGs, a summary.

All functions take the `BenchResult`s of `glk_env.bench.protocol.evaluate_recording` and do no
evaluation of their own. JSON has no NaN: undefined numbers (a model with no prediction) are
written as null.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from glk_env.bench.protocol import BenchResult

__all__ = [
    "MAX_WIDE_RECORDINGS",
    "PAIRED_REFERENCE",
    "SCORED_LANES_WARNING",
    "console_summary",
    "data_notes",
    "json_ready",
    "results_json",
    "results_markdown",
    "write_plots",
    "write_results",
]

PAIRED_REFERENCE = "ls-cv"
"""The paper sorts the paired error plots by LS-CV."""

MAX_WIDE_RECORDINGS = 12
"""Above this many recordings results.md keeps only the pooled table (per-recording numbers
in per_recording.csv) and only the pooled plots are drawn."""


def json_ready(value: Any) -> Any:
    """A copy of `value` with numpy scalars/arrays as Python objects and NaN/inf as None."""
    if isinstance(value, dict):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_ready(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def results_json(
    results: Sequence[BenchResult], failures: Sequence[dict[str, Any]] = ()
) -> dict[str, Any]:
    """`{"recordings": [record, ...]}`, plus the single record's own keys when there is one,
    "pooled" (`merge.pooled_record`) when there are several, and "failed" (the runner's
    failures: recording, path, task, stage, error) when any failed."""
    from glk_env.bench.merge import pooled_record
    from glk_env.versions import installed_versions, machine

    records = [json_ready(r.record) for r in results]
    doc: dict[str, Any] = {"recordings": records}
    if len(records) == 1:
        doc.update({k: v for k, v in records[0].items() if k != "recordings"})
    elif len(records) > 1:
        doc["pooled"] = json_ready(pooled_record(results))
    if failures:
        doc["failed"] = [dict(f) for f in failures]
    doc["machine"] = {**machine(), "versions": installed_versions()}
    return doc


def _fmt(value: Any, digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    if isinstance(value, int):
        return str(value)
    return f"{value:.{digits}f}"


def _model_order(results: Sequence[BenchResult]) -> list[str]:
    names: list[str] = []
    for r in results:
        names.extend(n for n in r.record["models"] if n not in names)
    return names


def _short(name: str, width: int = 24) -> str:
    """A table label: the file name without suffixes, cut to `width` characters."""
    stem = Path(name).name.split(".")[0] or name
    return stem if len(stem) <= width else stem[: width - 1] + "…"


def _label(result: BenchResult, index: int, results: Sequence[BenchResult]) -> str:
    name = _short(result.name)
    dupes = sum(_short(r.name) == name for r in results)
    return f"{name} #{index + 1}" if dupes > 1 else name


SCORED_LANES_WARNING = (
    "lanes derived from the scored tracks themselves: this flatters every lane model (use a "
    "lane map, --lanes-from another recording or --lanes-split)"
)


def _fps_text(record: dict[str, Any]) -> str:
    prov = record.get("provenance", {})
    text = f"{record['fps']:g} fps ({prov.get('fps_source', 'as given')}"
    data = prov.get("fps_from_data")
    if prov.get("fps_source") == "given" and isinstance(data, float) and math.isfinite(data):
        text += f"; the file's {prov.get('fps_data_source')} says {data:g}"
    return text + ")"


def data_notes(record: dict[str, Any]) -> list[str]:
    """Plain lines on how a recording was read: fps, lanes, state estimate (and a warning
    when the lanes come from the scored tracks)."""
    prov = record.get("provenance", {})
    proto = record["protocol"]
    lines = [f"frame rate {_fps_text(record)}",
             f"lanes: {prov.get('lanes_source', 'the recording’s own')}",
             f"state estimator {proto.get('state_estimator', 'unknown')}, predicted after "
             f"{proto.get('min_history_s', 0)} s of history"]
    if proto.get("start_s") is not None:
        lines.append(f"scored from {proto['start_s']:.2f} s")
    if prov.get("lanes_from_scored_tracks"):
        lines.append(f"WARNING: {SCORED_LANES_WARNING}")
    return lines


def results_markdown(results: Sequence[BenchResult]) -> str:
    """Table-1-like markdown: rows = models, an ADE/FDE column pair per recording (m), then a
    table of counts, NLL and, for multimodal models, minADE/minFDE/miss rate."""
    lines: list[str] = ["# glk-bench results", ""]
    if not results:
        return "\n".join([*lines, "No recordings evaluated.", ""])
    proto = results[0].record["protocol"]
    lines.append(
        f"Protocol: horizon {proto['horizon_s']} s, predictions every {proto['interval_s']} s, "
        f"errors every {proto['step_s']} s, first {proto['duration_s']} s of each recording, "
        f"predictions in an agent's first {proto['ignore_first_s']} s ignored, "
        f"models stepped at {proto['predict_dt']} s. ADE/FDE in m (most probable mode)."
    )
    lines.append("")
    labels = [_label(r, i, results) for i, r in enumerate(results)]
    for lab, r in zip(labels, results, strict=True):
        lines.append(f"- {lab}: " + "; ".join(data_notes(r.record)) + ".")
    lines.append("")
    models = _model_order(results)
    head = "| Model | " + " | ".join(f"{lab} ADE | {lab} FDE" for lab in labels) + " |"
    lines += [head, "|---|" + "---:|---:|" * len(results)]
    for name in models:
        cells = []
        for r in results:
            m = r.record["models"].get(name, {})
            cells += [_fmt(m.get("ade")), _fmt(m.get("fde"))]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", "| Recording | Model | n | NLL (nats) | minADE | minFDE | miss rate |",
              "|---|---|---:|---:|---:|---:|---:|"]
    for lab, r in zip(labels, results, strict=True):
        for name, m in r.record["models"].items():
            lines.append(
                f"| {lab} | {name} | {m['n_predictions']} | {_fmt(m.get('nll'))} | "
                f"{_fmt(m.get('min_ade'))} | {_fmt(m.get('min_fde'))} | "
                f"{_fmt(m.get('miss_rate'), 3)} |"
            )
    lines += _coverage_markdown(labels, results)
    skipped = sorted({s for r in results for s in r.record.get("skipped_models", [])})
    lines.append("")
    if skipped:
        lines.append(f"Skipped (not registered): {', '.join(skipped)}.")
    lines.append("minADE/minFDE/miss rate (minFDE > "
                 f"{proto['miss_threshold_m']} m) only for multimodal models.")
    lines.append("")
    return "\n".join(lines)


def _coverage_markdown(labels: Sequence[str], results: Sequence[BenchResult]) -> list[str]:
    """The calibration table: per recording and model, the fraction of true positions inside
    the p-regions at each coverage horizon (the mode's ellipse; the mixture's HDR for -mm)."""
    proto = results[0].record["protocol"]
    levels = [f"{100 * p:g}" for p in proto.get("coverage_levels", [])]
    horizons: list[float] = next((m["coverage"]["horizons_s"] for r in results
                     for m in r.record["models"].values() if "coverage" in m), [])
    if not levels or not horizons:
        return []
    cols = [f"{lev} % @ {h:g} s" for lev in levels for h in horizons]
    lines = ["", "Coverage: fraction of true positions inside the most probable mode's p-ellipse "
             "(\"mode\") and, for multimodal models, the mixture's p highest-density region "
             "(\"mixture\"); calibrated = p.", "",
             "| Recording | Model | region | " + " | ".join(cols) + " |",
             "|---|---|---|" + "---:|" * len(cols)]
    for lab, r in zip(labels, results, strict=True):
        for name, m in r.record["models"].items():
            cov = m.get("coverage", {})
            for kind in ("mode", "mixture"):
                if f"{kind}_{levels[0]}" not in cov:
                    continue
                cells = [_fmt(v, 3) for lev in levels for v in cov[f"{kind}_{lev}"]]
                lines.append(f"| {lab} | {name} | {kind} | " + " | ".join(cells) + " |")
    return lines


def _slug(text: str) -> str:
    stem = Path(text).name.split(".")[0]  # "x.csv.gz" -> "x"
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", stem).strip("_") or "recording"


def write_plots(
    result: BenchResult, out_dir: str | Path, *, tag: str | None = None
) -> list[Path]:
    """Sorted ADE, sorted FDE and paired sorted ADE/FDE PNGs of one recording; returns paths.

    The paired plots use `PAIRED_REFERENCE` (ls-cv) when evaluated, else the first model.
    File names: `sorted_ade_<tag>.png`, `sorted_fde_<tag>.png`, `paired_ade_<tag>.png`,
    `paired_fde_<tag>.png`, and the per-prediction densities against the reference
    `paired_density_ade_<tag>.png`, `paired_density_fde_<tag>.png` (tag defaults to the
    recording's file name without suffixes).
    """
    from glk_env.metrics.plots import (
        paired_error_density,
        paired_sorted_error_curve,
        sorted_error_curve,
    )

    out = Path(out_dir)
    tag = tag or _slug(result.name)
    paths: list[Path] = []
    if not result.models:
        return paths
    label = Path(result.name).name
    ref = PAIRED_REFERENCE if PAIRED_REFERENCE in result.models else next(iter(result.models))
    for metric in ("ade", "fde"):
        errs = {n: getattr(m, metric) for n, m in result.models.items()}
        paths.append(sorted_error_curve(
            errs, out / f"sorted_{metric}_{tag}.png",
            title=f"Sorted {metric.upper()} – {label}", ylabel=f"{metric.upper()} (m)"))
        paths.append(paired_sorted_error_curve(
            errs, ref, out / f"paired_{metric}_{tag}.png",
            title=f"{metric.upper()} sorted by {ref} – {label}", ylabel=f"{metric.upper()} (m)"))
        if len(errs) > 1:
            paths.append(paired_error_density(
                errs, ref, out / f"paired_density_{metric}_{tag}.png",
                title=f"{metric.upper()} per prediction against {ref} – {label}",
                label=metric.upper()))
    return paths


def console_summary(results: Sequence[BenchResult], out_dir: str | Path | None = None) -> str:
    """A one-screen text summary: per recording, per model ADE / FDE / n."""
    lines: list[str] = []
    for lab, r in zip([_label(r, i, results) for i, r in enumerate(results)], results,
                      strict=True):
        rec = r.record
        lines.append(f"{lab}: {rec['n_predictions']} predictions at {rec['n_issue_times']} "
                     f"instants, {rec['num_agents']} agents")
        lines += [f"  {note}" for note in data_notes(rec)]
        lines.append(f"  {'model':<12} {'ADE':>7} {'FDE':>7} {'NLL':>8} {'n':>6} "
                     f"{'pred s':>7} {'obs s':>6}")
        for name, m in rec["models"].items():
            lines.append(f"  {name:<12} {_fmt(m['ade']):>7} {_fmt(m['fde']):>7} "
                         f"{_fmt(m['nll']):>8} {m['n_predictions']:>6} "
                         f"{_fmt(m['predict_s'], 1):>7} {_fmt(m.get('observe_s'), 1):>6}")
        if rec.get("skipped_models"):
            lines.append(f"  skipped (not registered): {', '.join(rec['skipped_models'])}")
    if out_dir is not None:
        lines.append(f"results in {out_dir}")
    return "\n".join(lines)


def write_results(
    results: Sequence[BenchResult],
    out_dir: str | Path,
    *,
    plots: bool = True,
    npz: bool = False,
    failures: Sequence[dict[str, Any]] = (),
) -> dict[str, Any]:
    """Write results.json, results.md, and (optionally) PNG plots and per-recording .npz.

    With several recordings results.md starts with the pooled table and per_recording.csv
    (`glk_env.bench.pooled`) goes beside it.

    Returns `{"json": Path, "markdown": Path, "plots": [Path], "npz": [Path]}`.
    """
    from glk_env.bench.pooled import per_recording_csv, pooled_markdown

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    doc = results_json(results, failures)
    json_path = out / "results.json"
    json_path.write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")
    md_path = out / "results.md"
    markdown = results_markdown(results)
    many = len(results) > MAX_WIDE_RECORDINGS
    if "pooled" in doc:
        head, _, rest = markdown.partition("\n\n")
        proto, _, rest = rest.partition("\n\n")
        parts = [head, proto, pooled_markdown(doc["pooled"]).rstrip()]
        markdown = "\n\n".join([*parts, "## Per recording", rest] if not many else parts)
        markdown = markdown.rstrip() + "\n"
        per_recording_csv(results, out / "per_recording.csv")
    md_path.write_text(markdown)
    tags: list[str] = []
    for r in results:
        tag = _slug(r.name)
        if tag in tags:
            tag = f"{tag}_{len(tags) + 1}"
        tags.append(tag)
    plot_paths: list[Path] = []
    npz_paths: list[Path] = []
    if plots and len(results) > 1:
        from glk_env.bench.merge import pooled_result

        plot_paths += write_plots(pooled_result(results), out, tag="pooled")
    for r, tag in zip(results, tags, strict=True):
        if plots and not many:
            plot_paths += write_plots(r, out, tag=tag)
        if npz:
            npz_paths.append(r.save_npz(out / f"errors_{tag}.npz"))
    return {"json": json_path, "markdown": md_path, "plots": plot_paths, "npz": npz_paths}
