"""Route probabilities from cues against the equal split (issue 15, part 3).

Every lane-following model with `route_model="equal"` (before issue 15: a lane's routes split
its probability equally, one-mode models take the straightest route) beside the default
(`route_model="cues"`, `glk_env.predictors.route_cues.DEFAULT_CUES`), and, for `ls-cv-mm`,
every cue alone and all three together. All through glk-bench's own evaluation
(`glk_env.bench.evaluate_recording`, the paper's protocol, Table 1) on the embedded synthetic
intersection and the shipped AV2 scenario, in one run per recording (side by side).

    .venv/bin/python experiments/route_cues.py [--out DIR] [--duration S]

Writes `<out>/route_cues.md` (most-probable-mode ADE / FDE, minADE / minFDE over the K <= 6
modes, mixture NLL) and `<out>/route_cues.json`.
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

from glk_env.bench import Protocol, evaluate_recording  # noqa: E402
from glk_env.predictors import make  # noqa: E402
from glk_env.predictors.route_cues import CUES, RouteCues  # noqa: E402

MODELS = ("ls-cv", "glk-cv", "ls-idm", "glk-idm", "ls-cv-mm", "glk-cv-mm", "ls-idm-mm",
          "glk-idm-mm")
OPTION_SETS: dict[str, dict[str, Any]] = {  # explicit, so a change of defaults cannot hide
    "equal (before)": {"route_model": "equal"},
    "cues (default)": {"route_model": "cues"},
}
CUE_SETS: dict[str, dict[str, Any]] = {  # ls-cv-mm only: what each cue does alone
    **{f"only {c}": {"route_cues": RouteCues(cues=(c,))} for c in CUES},
    "all three": {"route_cues": RouteCues(cues=CUES)},
}


def _instances() -> tuple[list[Any], dict[str, tuple[str, str]]]:
    out, label = [], {}
    for model in MODELS:
        sets = {**OPTION_SETS, **(CUE_SETS if model == "ls-cv-mm" else {})}
        for opt, params in sets.items():
            p = make(model, **params)
            p.name = f"{model} | {opt}"
            out.append(p)
            label[p.name] = (model, opt)
    return out, label


def _rows(result: Any, label: dict[str, tuple[str, str]]) -> list[dict[str, Any]]:
    rows = []
    for name, m in result.record["models"].items():
        model, opt = label[name]
        rows.append({"model": model, "options": opt, "ade": m["ade"], "fde": m["fde"],
                     "min_ade": m.get("min_ade"), "min_fde": m.get("min_fde"),
                     "nll": m["nll"], "n": m["n_predictions"]})
    return rows


def _cell(x: dict[str, Any]) -> str:
    mins = ("-" if x["min_ade"] is None else f"{x['min_ade']:.3f} / {x['min_fde']:.3f}")
    return f"{x['ade']:.3f} / {x['fde']:.3f} | {mins} | {x['nll']:.3f}"


def _markdown(per_rec: dict[str, list[dict[str, Any]]]) -> list[str]:
    names = list(per_rec)
    head = " | ".join(f"{r} ADE / FDE | minADE / minFDE | NLL" for r in names)
    lines = [f"| model | route probabilities | {head} |",
             "|---|---|" + "---|---|---:|" * len(names)]
    for i, row in enumerate(per_rec[names[0]]):
        cells = " | ".join(_cell(per_rec[r][i]) for r in names)
        lines.append(f"| {row['model']} | {row['options']} | {cells} |")
    counts = ", ".join(f"{r}: {per_rec[r][0]['n']}" for r in names)
    return [*lines, "", f"Scored predictions per model: {counts}.", ""]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=REPO / "experiments" / "results")
    p.add_argument("--duration", type=float, default=100.0, help="s per recording")
    args = p.parse_args(argv)
    if not args.duration > 0:
        p.error(f"--duration must be > 0 s, got {args.duration}")

    recordings = shipped_recordings()
    tic = time.perf_counter()
    protocol = Protocol(duration_s=args.duration)
    per_rec = {}
    for rec_name, rec in recordings.items():
        instances, label = _instances()
        per_rec[rec_name] = _rows(evaluate_recording(rec, instances, protocol), label)
    args.out.mkdir(parents=True, exist_ok=True)
    md = ["# Route probabilities: cues against the equal split", "",
          f"`python experiments/route_cues.py` ({time.perf_counter() - tic:.0f} s). ADE / FDE "
          "in m of the most probable mode, minADE / minFDE in m over the K <= 6 modes (-mm "
          "models), NLL of the true position in nats (the mixture for -mm models); Table 1 "
          "protocol.", "", *_markdown(per_rec)]
    (args.out / "route_cues.md").write_text("\n".join(md))
    (args.out / "route_cues.json").write_text(json.dumps(per_rec, indent=2))
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
