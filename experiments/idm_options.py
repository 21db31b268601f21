"""The effect of the IDM protocol options on the data we have (issue 15, part 2).

The options of `ls-idm` / `glk-idm` (+ `-mm`), each against the paper's default:

- `min_observations` (default 0, the paper: IDM from the first prediction): informative filter
  updates a vehicle needs before its IDM is used; 20 (2 s at 0.1 s) was the old default, under
  which a vehicle is predicted by the CV counterpart until then.
- `clip_desired_gap` (default False, `s*` as the paper prints it): `max(0, s*)`.

Every option set runs through glk-bench's own evaluation (`glk_env.bench.evaluate_recording`,
the paper's protocol) on the embedded synthetic intersection and the shipped AV2 scenario;
Table 2 (`--ignore-first 2`) is the same run with each vehicle's first 2 s dropped
(`drop_first_seconds`). ls-cv and glk-cv are the references (no IDM).

    .venv/bin/python experiments/idm_options.py [--models ls-idm,glk-idm] [--out DIR]

Writes `<out>/idm_options.md` (ADE / FDE / NLL per model, option set, recording and table)
and `<out>/idm_options.json`.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "experiments"))

from paper_tables import shipped_recordings  # noqa: E402

from glk_env.bench import Protocol, drop_first_seconds, evaluate_recording  # noqa: E402
from glk_env.predictors import make  # noqa: E402

OPTION_SETS: dict[str, dict[str, Any]] = {  # explicit, so a change of defaults cannot hide
    "paper (default)": {"min_observations": 0, "clip_desired_gap": False},
    "min_observations=20": {"min_observations": 20, "clip_desired_gap": False},
    "clip_desired_gap": {"min_observations": 0, "clip_desired_gap": True},
    "min_observations=20, clip_desired_gap": {"min_observations": 20, "clip_desired_gap": True},
}
REFERENCES = ("ls-cv", "glk-cv")


def _instances(models: list[str]) -> tuple[list[Any], dict[str, tuple[str, str]]]:
    """Predictors named `model | option set`, and name -> (model, option set)."""
    out, label = [], {}
    for ref in REFERENCES:
        out.append(make(ref))
        label[ref] = (ref, "-")
    for model in models:
        for opt, params in OPTION_SETS.items():
            p = make(model, **params)
            p.name = f"{model} | {opt}"
            out.append(p)
            label[p.name] = (model, opt)
    return out, label


def _rows(result: Any, label: dict[str, tuple[str, str]]) -> list[dict[str, Any]]:
    rec = result.record
    rows = []
    for name, m in rec["models"].items():
        model, opt = label[name]
        rows.append({"model": model, "options": opt, "ade": m["ade"], "fde": m["fde"],
                     "nll": m["nll"], "n": m["n_predictions"]})
    return rows


def _markdown(tables: dict[str, dict[str, list[dict[str, Any]]]]) -> list[str]:
    lines = []
    for table, per_rec in tables.items():
        names = list(per_rec)
        lines += [f"### {table}", "",
                  "| model | options | " + " | ".join(f"{r} ADE / FDE | NLL" for r in names)
                  + " |",
                  "|---|---|" + "---|---:|" * len(names)]
        first = per_rec[names[0]]
        for i, row in enumerate(first):
            cells = []
            for r in names:
                x = per_rec[r][i]
                cells.append(f"{x['ade']:.3f} / {x['fde']:.3f} | {x['nll']:.2f}")
            lines.append(f"| {row['model']} | {row['options']} | " + " | ".join(cells) + " |")
        counts = ", ".join(f"{r}: {per_rec[r][0]['n']}" for r in names)
        lines += ["", f"Scored predictions per model: {counts}.", ""]
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--models", default="ls-idm,glk-idm,glk-idm-mm", help="comma list")
    p.add_argument("--out", type=Path, default=REPO / "experiments" / "results")
    p.add_argument("--duration", type=float, default=100.0, help="s per recording")
    args = p.parse_args(argv)
    models = [m.strip() for m in args.models.split(",") if m.strip()]
    if not models or any("idm" not in m for m in models):
        p.error(f"--models must name IDM models, got {args.models!r}")
    if not args.duration > 0:
        p.error(f"--duration must be > 0 s, got {args.duration}")

    recordings = shipped_recordings()
    tic = time.perf_counter()
    tables: dict[str, dict[str, list[dict[str, Any]]]] = {}
    protocol = Protocol(duration_s=args.duration)
    for rec_name, rec in recordings.items():
        instances, label = _instances(models)
        full = evaluate_recording(rec, instances, protocol)
        for table, ignore in (("Table 1 (--ignore-first 0)", 0.0),
                              ("Table 2 (--ignore-first 2)", 2.0)):
            res = drop_first_seconds(full, rec, ignore)
            tables.setdefault(table, {})[rec_name] = _rows(res, label)
    args.out.mkdir(parents=True, exist_ok=True)
    md = ["# IDM protocol options", "", "`python experiments/idm_options.py` "
          f"({time.perf_counter() - tic:.0f} s). ADE / FDE in m (most probable mode), NLL of "
          "the true position in nats.", "", *_markdown(tables)]
    (args.out / "idm_options.md").write_text("\n".join(md))
    (args.out / "idm_options.json").write_text(json.dumps(tables, indent=2))
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
