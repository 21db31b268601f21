"""Fit the variances on one recording, score on the other: does maximum likelihood transfer?

    python experiments/calibration_cross.py [--out experiments/results] [--duration 100]
        [--max-evals 80] [--max-evals-pos-vel 200] [--components scalar pos-vel]
        [--objectives nll ade-scale] [--fallbacks separate shared]

`glk-fit` (`glk_env.bench.fit`) on the embedded synthetic recording and on the shipped
Argoverse 2 scenario, with one variance per model (scalar, the paper's) and with positions and
velocities apart (pos-vel), under each fit objective (`nll`: every variance by maximum
likelihood; `ade-scale`: the GLK gain by ADE, then a common scale of the variances by maximum
likelihood, `glk_env.bench.fit_gain_scale`), with glk-cv's CV fallback variance fitted apart
(`separate`: `sigma_fallback2` by maximum likelihood on the fallback rows, the lane parameters on
the lane rows, `glk_env.bench.fit_fallback`) or shared with the blend (`shared`: the fallback
takes sigma_cv2, as before the option); then every parameter set, the package defaults and
the former hand-set values are scored on both recordings under the paper's protocol (Table 1).
The -mm model takes glk-cv's fit. Everything is computed from the code it runs with (no cached
numbers), so after a change to the models the whole table is one command again.

Targets (issue 15, part 4), on the recording a set was *not* fitted on: the 95 % coverage of
glk-cv at 3 s within 90-98 %, and glk-cv ADE no worse than ls-cv. Writes
`calibration_cross.json`, `calibration_cross.md` and the fitted parameter files
`params_<set>.json` (glk-params/1).
"""

from __future__ import annotations

import argparse
import json
import sys
from itertools import product
from pathlib import Path
from typing import Any

import numpy as np

from glk_env.bench import Protocol, evaluate_recording
from glk_env.bench.fit import (
    COMPONENTS,
    FALLBACKS,
    OBJECTIVES,
    StackedInstants,
    fit_instants,
    fit_recording,
    stack_instants,
)
from glk_env.bench.fit_gain_scale import AlignedPrediction
from glk_env.bench.protocol import aligned_prediction, score_sample_index
from glk_env.bench.report import json_ready
from glk_env.data.io import load_recording
from glk_env.data.recording import Recording
from glk_env.data.synthetic import default_recording_paths
from glk_env.metrics.calibration import coverage, ellipse_level
from glk_env.predictors.param_file import ParamFile, make_with_params, write_params

REPO = Path(__file__).resolve().parents[1]
AV2 = REPO / "data" / "av2" / "scenario_0a1e6f0a-1817-4a98-b02e-db8c9327d151.parquet"
SCORED = ("cv", "ls-cv", "glk-cv", "glk-cv-mm")
TARGET_COVERAGE = (0.90, 0.98)  # 95 % region at 3 s
HAND_SET = ParamFile(models={  # the hand-set values every model had before glk-fit existed
    "cv": {"sigma_cv2": 0.2}, "ls-cv": {"sigma_cv2": 0.2, "sigma_ls2": 0.2},
    "glk-cv": {"sigma_cv2": 0.2, "sigma_ls2": 1.8},
    "glk-cv-mm": {"sigma_cv2": 0.2, "sigma_ls2": 1.8},
}, predict_dt=0.1)


def _params(fits: dict[str, Any], protocol: Protocol, name: str, objective: str,
            fallback: str) -> ParamFile:
    models = {m: f.params for m, f in fits.items()}
    models["glk-cv-mm"] = dict(models["glk-cv"])  # the multimodal GLK takes glk-cv's fit
    return ParamFile(models=models, predict_dt=protocol.predict_dt,
                     fit={"recording": name, "protocol": protocol.to_dict(),
                          "objective": objective, "objective_text": OBJECTIVES[objective],
                          "fallback": fallback, "fallback_text": FALLBACKS[fallback],
                          "models": {m: f.to_json() for m, f in fits.items()}})


def _score(rec: Recording, params: ParamFile | None, protocol: Protocol) -> dict[str, Any]:
    models = [make_with_params(m, params) for m in SCORED]
    res = evaluate_recording(rec, models, protocol)
    out = {}
    for m, s in res.record["models"].items():
        cov = s["coverage"]
        j = cov["horizons_s"].index(3.0)
        out[m] = {"ade": s["ade"], "fde": s["fde"], "nll": s["nll"], "min_ade": s.get("min_ade"),
                  "n": s["n_predictions"], "coverage": cov,
                  "mode_68_3s": cov["mode_68"][j], "mode_95_3s": cov["mode_95"][j]}
        if "mixture_95" in cov:
            out[m]["mixture_95_3s"] = cov["mixture_95"][j]
    return out


def _glk_rows(
    stacked: StackedInstants, params: ParamFile | None, protocol: Protocol
) -> tuple[AlignedPrediction, np.ndarray]:
    """glk-cv with the set's values on the stacked instants, and `[R]` bool: the rows on its
    CV fallback (no usable lane)."""
    pred = make_with_params("glk-cv", params).predict(stacked.scene, protocol.horizon_s,
                                                      protocol.predict_dt)
    aligned = aligned_prediction(pred, stacked.scene.ids, score_sample_index(protocol))
    return aligned, pred.lane[:, 0] < 0


def _coverage_3s(aligned: AlignedPrediction, truth: np.ndarray, protocol: Protocol,
                 rows: np.ndarray) -> float | None:
    """95 % coverage at 3 s of the most probable (only) mode on `rows`."""
    if not rows.any():
        return None
    j = int(np.argmin(np.abs(protocol.score_times - 3.0)))
    xy, cov = aligned[0][rows, 0, j], aligned[1][rows, 0, j]
    return coverage(ellipse_level(xy, cov, truth[rows, j]), 0.95)


def _fallback_diagnostic(
    stacked: dict[str, StackedInstants], params: ParamFile | None, protocol: Protocol,
) -> dict[str, Any]:
    """Per scored recording: glk-cv's share of CV-fallback predictions and its 95 % coverage
    at 3 s on its lane rows and on its fallback rows."""
    out: dict[str, Any] = {}
    for name, st in stacked.items():
        aligned, fallback = _glk_rows(st, params, protocol)
        out[name] = {
            "fallback_share": float(fallback.mean()),
            "lane_95_3s": _coverage_3s(aligned, st.truth, protocol, ~fallback),
            "fallback_95_3s": _coverage_3s(aligned, st.truth, protocol, fallback)}
    return out


def _verdict(scores: dict[str, Any]) -> dict[str, Any]:
    glk, ls = scores["glk-cv"], scores["ls-cv"]
    lo, hi = TARGET_COVERAGE
    return {"coverage_95_3s_in_90_98": lo <= glk["mode_95_3s"] <= hi,
            "glk_ade_le_ls_ade": glk["ade"] <= ls["ade"],
            "glk_minus_ls_ade": glk["ade"] - ls["ade"]}


def _fmt(v: Any, digits: int = 3) -> str:
    return "–" if v is None else (f"{v:.{digits}f}" if isinstance(v, float) else str(v))


def _markdown(doc: dict[str, Any]) -> str:
    lines = ["# Fit on one recording, score on the other", "",
             "Command: `python experiments/calibration_cross.py` "
             f"(duration {doc['protocol']['duration_s']} s, paper protocol). Parameter sets: the "
             "package defaults, and the fits (`glk-fit`) on each recording with scalar or "
             "pos-vel variances, named fit-<recording>-<components>-<objective>[-shared] (`nll`: "
             "every variance by maximum likelihood; `ade-scale`: the GLK gain by ADE, then one "
             "common scale of the variances by maximum likelihood; glk-cv's CV fallback "
             "variance `sigma_fallback2` fitted apart on the fallback rows, or with `-shared` "
             "the fallback takes the blend's sigma_cv2 as before the option); *hand-set* is what "
             "every model "
             "had before the fit existed (0.2 per step, glk-cv sigma_ls2 1.8), *defaults* the "
             "package "
             "defaults of this run. *held out* marks a set scored on the recording "
             "it was not fitted on.", "",
             "| set | scored on | held out | ls-cv ADE | glk-cv ADE | glk - ls ADE | glk-cv NLL | "
             "glk-cv 68 % @ 3 s | glk-cv 95 % @ 3 s | glk-cv-mm mixture 95 % @ 3 s | "
             "cv NLL | ls-cv NLL | coverage target | ADE target |",
             "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---|"]
    for row in doc["rows"]:
        s, v = row["scores"], row["verdict"]
        lines.append(
            f"| {row['set']} | {row['scored_on']} | {'yes' if row['held_out'] else ''} | "
            f"{_fmt(s['ls-cv']['ade'])} | {_fmt(s['glk-cv']['ade'])} | "
            f"{v['glk_minus_ls_ade']:+.4f} | {_fmt(s['glk-cv']['nll'])} | "
            f"{_fmt(s['glk-cv']['mode_68_3s'])} | "
            f"{_fmt(s['glk-cv']['mode_95_3s'])} | {_fmt(s['glk-cv-mm'].get('mixture_95_3s'))} | "
            f"{_fmt(s['cv']['nll'])} | {_fmt(s['ls-cv']['nll'])} | "
            f"{'met' if v['coverage_95_3s_in_90_98'] else 'NOT met'} | "
            f"{'met' if v['glk_ade_le_ls_ade'] else 'NOT met'} |")
    lines += ["", "glk-cv-mm (glk-cv's values, up to 6 modes):", "",
              "| set | scored on | held out | ADE (most probable) | minADE | NLL | "
              "mixture 95 % @ 3 s |", "|---|---|---|---:|---:|---:|---:|"]
    for row in doc["rows"]:
        mm = row["scores"]["glk-cv-mm"]
        lines.append(
            f"| {row['set']} | {row['scored_on']} | {'yes' if row['held_out'] else ''} | "
            f"{_fmt(mm['ade'])} | {_fmt(mm.get('min_ade'))} | {_fmt(mm['nll'])} | "
            f"{_fmt(mm.get('mixture_95_3s'))} |")
    lines += ["", "Fitted values (per 0.1 s step; K and Sigma of Theorem 1 for glk-cv; its "
              "fallback variance and the rows it was fitted on):", "",
              "| set | cv sigma_cv2 | ls-cv sigma_cv2 / sigma_ls2 | glk-cv sigma_cv2 | "
              "glk-cv sigma_ls2 | glk-cv K | glk-cv Sigma | scale c | glk-cv sigma_fallback2 "
              "(fitted on) | NLL start -> fit (glk-cv) |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for name, p in doc["fits"].items():
        m, f = p["models"], p["fit"]["models"]["glk-cv"]

        def r(v: Any) -> str:
            return (f"{v:.4g}" if isinstance(v, float)
                    else "[" + ", ".join(f"{x:.3g}" for x in v) + "]")
        fb = f.get("fallback")
        own = ("shared" if fb is None else
               f"{r(m['glk-cv']['sigma_fallback2'])} ({fb['fitted_on']}, {fb['rows']})")
        lines.append(
            f"| {name} | {r(m['cv']['sigma_cv2'])} | {r(m['ls-cv']['sigma_cv2'])} / "
            f"{r(m['ls-cv']['sigma_ls2'])} | {r(m['glk-cv']['sigma_cv2'])} | "
            f"{r(m['glk-cv']['sigma_ls2'])} | {r(f['gain'])} | {r(f['noise'])} | "
            f"{_fmt(f.get('scale'), 4)} | {own} | "
            f"{f['nll_start']:.3f} -> {f['nll']:.3f} |")
    lines += ["", "glk-cv's CV fallback (agents without a usable lane; CV with `sigma_fallback2`, "
              "or with the blend's sigma_cv2 = Sigma / (1 - K) when shared): its share of the "
              "predictions and the 95 % coverage at 3 s on lane and fallback rows.", "",
              "| set | scored on | held out | fallback share | lane rows 95 % @ 3 s | "
              "fallback rows 95 % @ 3 s |", "|---|---|---|---:|---:|---:|"]
    for row in doc["rows"]:
        f = row["fallback"]
        lines.append(
            f"| {row['set']} | {row['scored_on']} | {'yes' if row['held_out'] else ''} | "
            f"{f['fallback_share']:.2f} | {_fmt(f['lane_95_3s'])} | "
            f"{_fmt(f['fallback_95_3s'])} |")
    lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=REPO / "experiments" / "results")
    parser.add_argument("--duration", type=float, default=100.0, help="s of each recording")
    parser.add_argument("--max-evals", type=int, default=80, help="per model, scalar fits")
    parser.add_argument("--max-evals-pos-vel", type=int, default=200,
                        help="per model, pos-vel fits")
    parser.add_argument("--components", nargs="+", choices=COMPONENTS, default=list(COMPONENTS),
                        help="variance forms to fit (default: both)")
    parser.add_argument("--objectives", nargs="+", choices=list(OBJECTIVES),
                        default=list(OBJECTIVES), help="fit objectives (default: all)")
    parser.add_argument("--fallbacks", nargs="+", choices=list(FALLBACKS),
                        default=list(FALLBACKS),
                        help="glk-cv's CV fallback variance fitted apart (separate) or shared "
                        "with the blend (shared, named -shared) (default: both)")
    args = parser.parse_args(argv)
    if not args.duration > 0:
        parser.error(f"--duration must be > 0 s, got {args.duration}")
    if args.max_evals < 1 or args.max_evals_pos_vel < 1:
        parser.error("--max-evals and --max-evals-pos-vel must be >= 1")
    csv, lanes = default_recording_paths()
    recordings = {"synthetic": load_recording(csv, lanes=lanes), "av2": load_recording(AV2)}
    protocol = Protocol(duration_s=args.duration)
    args.out.mkdir(parents=True, exist_ok=True)
    sets: dict[str, tuple[str | None, ParamFile | None]] = {
        "hand-set": (None, HAND_SET), "defaults": (None, None)}
    fits_doc: dict[str, Any] = {}
    for rec_name, rec in recordings.items():
        for fallback, components, objective in product(args.fallbacks, args.components,
                                                       args.objectives):
            evals = args.max_evals if components == "scalar" else args.max_evals_pos_vel
            name = f"fit-{rec_name}-{components}-{objective}"
            name += "-shared" if fallback == "shared" else ""
            print(f"fitting {name}", file=sys.stderr)
            kw = {"components": components, "max_evals": evals, "objective": objective,
                  "fallback": fallback}
            # glk-cv starts from the hand-set values, not from the package defaults (which
            # came from these fits): the fits do not depend on what was decided from them
            fits = fit_recording(rec, ("cv", "ls-cv"), protocol, **kw)
            fits |= fit_recording(rec, ("glk-cv",), protocol, start=HAND_SET.models["glk-cv"],
                                  **kw)
            params = _params(fits, protocol, rec.name, objective, fallback)
            write_params(args.out / f"params_{name}.json", params)
            sets[name] = (rec_name, params)
            fits_doc[name] = params.to_json()
    rows = []
    stacked = {n: stack_instants(fit_instants(r, protocol)) for n, r in recordings.items()}
    for set_name, (fitted_on, params) in sets.items():
        diagnostic = _fallback_diagnostic(stacked, params, protocol)
        for rec_name, rec in recordings.items():
            print(f"scoring {set_name} on {rec_name}", file=sys.stderr)
            scores = _score(rec, params, protocol)
            rows.append({"set": set_name, "scored_on": rec_name,
                         "held_out": fitted_on is not None and fitted_on != rec_name,
                         "scores": scores, "verdict": _verdict(scores),
                         "fallback": diagnostic[rec_name]})
    doc = json_ready({"protocol": protocol.to_dict(), "target_coverage_95_3s": TARGET_COVERAGE,
                      "fits": fits_doc, "rows": rows})
    (args.out / "calibration_cross.json").write_text(json.dumps(doc, indent=2) + "\n")
    md = _markdown(doc)
    (args.out / "calibration_cross.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
