"""Reports over many recordings: the pooled table, and the per-recording table beside it.

With dozens of recordings (a folder of CitySim files, or Argoverse 2 scenarios by the
thousand) a column pair per recording no longer reads, so `glk-bench` adds:

- `pooled_markdown`: one row per model over every prediction of every recording
  (`glk_env.bench.merge.pooled_record`);
- `per_recording_csv`: one row per (recording, model), `per_recording.csv` beside results.md.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from glk_env.bench.protocol import BenchResult

__all__ = ["PER_RECORDING_COLUMNS", "per_recording_csv", "pooled_console", "pooled_markdown"]

PER_RECORDING_COLUMNS = ("recording", "path", "model", "n_predictions", "ade", "fde", "nll",
                         "min_ade", "min_fde", "miss_rate")


def _fmt(value: Any, digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    if isinstance(value, int):
        return str(value)
    return f"{value:.{digits}f}"


def pooled_markdown(pooled: dict[str, Any]) -> str:
    """A markdown section: the pooled record as one row per model."""
    lines = [f"## Pooled over {pooled['n_recordings']} recordings", "",
             f"{pooled['n_predictions']} predictions at {pooled['n_issue_times']} instants; "
             "every prediction weighs the same. Per recording: per_recording.csv.", "",
             "| Model | n | ADE | FDE | NLL (nats) | minADE | minFDE | miss rate |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for name, m in pooled["models"].items():
        lines.append(
            f"| {name} | {m['n_predictions']} | {_fmt(m.get('ade'))} | {_fmt(m.get('fde'))} | "
            f"{_fmt(m.get('nll'))} | {_fmt(m.get('min_ade'))} | {_fmt(m.get('min_fde'))} | "
            f"{_fmt(m.get('miss_rate'), 3)} |")
    return "\n".join([*lines, ""])


def pooled_console(pooled: dict[str, Any]) -> str:
    """A few lines for the terminal: pooled ADE / FDE / n per model."""
    lines = [f"pooled over {pooled['n_recordings']} recordings "
             f"({pooled['n_predictions']} predictions)",
             f"  {'model':<12} {'ADE':>7} {'FDE':>7} {'NLL':>8} {'n':>7}"]
    for name, m in pooled["models"].items():
        lines.append(f"  {name:<12} {_fmt(m['ade']):>7} {_fmt(m['fde']):>7} "
                     f"{_fmt(m['nll']):>8} {m['n_predictions']:>7}")
    return "\n".join(lines)


def per_recording_csv(results: Sequence[BenchResult], path: str | Path) -> Path:
    """Write one row per (recording, model) with `PER_RECORDING_COLUMNS`; empty cell = NaN."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(PER_RECORDING_COLUMNS)
    for r in results:
        for name, m in r.record["models"].items():
            cells = [r.name, r.record.get("path", ""), name]
            for key in PER_RECORDING_COLUMNS[3:]:
                v = m.get(key)
                ok = v is not None and not (isinstance(v, float) and not math.isfinite(v))
                cells.append(repr(v) if ok and isinstance(v, float) else (v if ok else ""))
            writer.writerow(cells)
    path = Path(path)
    path.write_text(buf.getvalue())
    return path
