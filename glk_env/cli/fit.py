"""`glk-fit`: choose sigma_cv^2 and sigma_ls^2 (and the GLK models' CV fallback variance
sigma_fallback2) by maximum likelihood on one recording.

    glk-fit                                          # the embedded default recording
    glk-fit --recording scenario.parquet --out params/av2.json --components pos-vel
    glk-fit --objective ade-scale                    # GLK gain by ADE, then the scale by ML
    glk-fit --fallback shared                        # no sigma_fallback2 (the blend's sigma_cv2)
    glk-bench --recording other.csv --params params/av2.json

Thin: options -> `Protocol`, the file -> `Recording`, the fit in `glk_env.bench.fit`, the
parameter file (`glk-params/1`) in `glk_env.predictors.param_file`.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from glk_env.bench.fit import (
    COMPONENTS,
    DEFAULT_FALLBACK,
    DEFAULT_OBJECTIVE,
    FALLBACKS,
    FIT_PARAMS,
    OBJECTIVES,
    fit_recording,
    fitted_params,
)
from glk_env.cli.protocol_args import add_protocol_args, protocol_from_args
from glk_env.predictors.param_file import ParamFile, write_params

__all__ = ["DEFAULT_FIT_MODELS", "build_parser", "main"]

DEFAULT_FIT_MODELS = ("cv", "ls-cv", "glk-cv")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="glk-fit",
        description="Fit the per-step variances sigma_cv2 and sigma_ls2 (and so the GLK gain "
        "of Theorem 1) by maximum likelihood: the NLL glk-bench reports, on one recording. "
        "Writes a glk-params/1 JSON file for glk-bench --params.",
    )
    p.add_argument("--recording", type=Path, default=None, metavar="PATH",
                   help="CitySim CSV(.gz) or AV2 scenario parquet (default: the embedded "
                   "synthetic recording)")
    p.add_argument("--lanes", default=None, metavar="PATH",
                   help="glk-lanes/1 JSON or 'from_tracks' (default: the recording's own map)")
    p.add_argument("--fps", type=float, default=None, help="override the file's frame rate")
    p.add_argument("--models", default=",".join(DEFAULT_FIT_MODELS),
                   help="comma list of stateless models to fit (default %(default)s)")
    p.add_argument("--components", choices=COMPONENTS, default="scalar",
                   help="one variance per parameter (scalar, the paper's) or positions and "
                   "velocities apart (pos-vel) (default %(default)s)")
    p.add_argument("--objective", choices=list(OBJECTIVES), default=DEFAULT_OBJECTIVE,
                   help="nll: every variance by maximum likelihood; ade-scale: the GLK gain "
                   "(the ratio sigma_ls2 / sigma_cv2, which alone sets the mean) by the bench "
                   "ADE, then one common scale of both variances (which scales the covariance "
                   "and leaves the mean) by maximum likelihood; models without a gain (cv, "
                   "ls-cv) are fitted by nll either way (default %(default)s)")
    p.add_argument("--fallback", choices=list(FALLBACKS), default=DEFAULT_FALLBACK,
                   help="separate: the GLK models' CV fallback (agents without a usable lane) "
                   "gets its own variance sigma_fallback2, fitted by maximum likelihood on "
                   "those rows, and the lane parameters are fitted on the lane rows; shared: "
                   "the fallback takes the blend's sigma_cv2 (default %(default)s)")
    p.add_argument("--start", action="append", default=[], metavar="NAME=VALUE",
                   help=f"start value of {' or '.join(FIT_PARAMS)} (default: the package "
                   "defaults); repeatable")
    p.add_argument("--max-evals", type=int, default=60,
                   help="objective evaluations per model (default %(default)s)")
    add_protocol_args(p)
    p.add_argument("--out", type=Path, default=Path("params.json"),
                   help="parameter file to write (default %(default)s)")
    p.add_argument("--quiet", action="store_true", help="no summary")
    return p


def _start(values: Sequence[str], parser: argparse.ArgumentParser) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in values:
        name, sep, raw = item.partition("=")
        if not sep or name not in FIT_PARAMS:
            parser.error(f"--start {item!r}: expected NAME=VALUE with NAME in {list(FIT_PARAMS)}")
        try:
            value = float(raw)
        except ValueError:
            parser.error(f"--start {item!r}: {raw!r} is not a number")
        if not value > 0 or value == float("inf"):
            parser.error(f"--start {item!r}: a variance must be a finite number > 0")
        out[name] = value
    return out


def _models(text: str, parser: argparse.ArgumentParser) -> list[str]:
    from glk_env.predictors import available

    models = [m.strip() for m in text.split(",") if m.strip()]
    if not models:
        parser.error(f"--models {text!r} names no model")
    unknown = [m for m in models if m not in available()]
    if unknown:
        parser.error(f"unknown model(s) {unknown}; available: {', '.join(available())}")
    for m in models:
        try:
            fitted_params(m)
        except ValueError as exc:
            parser.error(str(exc))
    return list(dict.fromkeys(models))


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    protocol = protocol_from_args(args, parser)
    if args.max_evals < 1:
        parser.error(f"--max-evals must be >= 1, got {args.max_evals}")
    models = _models(args.models, parser)
    start = _start(args.start, parser)

    from glk_env.data.io import FROM_TRACKS, load_recording
    from glk_env.data.synthetic import default_recording_paths

    path, lanes = args.recording, args.lanes
    if path is None:
        path, default_lanes = default_recording_paths()
        lanes = lanes or default_lanes
    lanes_arg = None if lanes is None else (FROM_TRACKS if lanes == FROM_TRACKS else Path(lanes))
    try:
        recording = load_recording(path, fps=args.fps, lanes=lanes_arg)
        tic = time.perf_counter()
        fits = fit_recording(recording, models, protocol, start=start,
                             components=args.components, max_evals=args.max_evals,
                             objective=args.objective, fallback=args.fallback)
    except (OSError, ValueError, EOFError) as exc:
        parser.exit(2, f"{parser.prog}: error: {exc}\n")
    params = ParamFile(
        models={m: f.params for m, f in fits.items()},
        predict_dt=protocol.predict_dt,
        fit={"recording": recording.name, "path": str(path),
             "lanes_path": None if lanes is None else str(lanes),
             "protocol": protocol.to_dict(), "objective": args.objective,
             "objective_text": OBJECTIVES[args.objective],
             "fallback": args.fallback, "fallback_text": FALLBACKS[args.fallback],
             "models": {m: f.to_json() for m, f in fits.items()}},
    )
    written = write_params(args.out, params)
    if not args.quiet:
        for m, f in fits.items():
            gain = "" if f.gain is None else f"  K = {[round(k, 4) for k in f.gain]}"
            if f.scale is not None:
                gain += f"  ADE {f.ade:.3f} m, scale c {f.scale:.4g}"
            print(f"{m:<10} NLL {f.nll_start:8.3f} -> {f.nll:8.3f} nats in {f.evaluations} "
                  f"evaluations  {f.params}{gain}")
        print(f"fit {time.perf_counter() - tic:.1f} s; wrote {written}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
