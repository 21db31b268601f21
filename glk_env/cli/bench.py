"""`glk-bench`: evaluate predictors on recordings with the paper's protocol and write reports.

    glk-bench                                  # the embedded default recording, paper's models
    glk-bench --recording a.csv --recording b.csv --lanes lanes.json --ignore-first 2
    glk-bench --recording scenario_x.parquet --models cv,glk-cv --duration 20 --out results/av2
    glk-bench --recording a10hz.csv b.csv --fps 10 30 --lanes-from other.csv
    glk-bench --recording mine.csv --lanes-split 0.5   # lanes of the first half, score the rest
    glk-bench --recording av2/val/ --workers 2 --out results/av2   # one folder per scenario
    glk-bench --recording recordings/ --ray auto --out results/many # on a running Ray cluster

Thin: options -> `Protocol` and `BenchTask`s (`glk_env.bench.tasks`), tasks run by
`glk_env.bench.runner` (serial, process pool or Ray; cached per task in `<out>/tasks`), output
in `glk_env.bench.report`. Exit status: 0; 1 when a model failed on a recording; 2 when a
recording could not be read or an argument is wrong (the others are evaluated all the same).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from glk_env.bench.protocol import PAPER_MODELS, Protocol
from glk_env.bench.report import MAX_WIDE_RECORDINGS, console_summary, write_results
from glk_env.cli.protocol_args import add_protocol_args, protocol_from_args
from glk_env.data.state_estimation import DEFAULT_ESTIMATOR, ESTIMATORS

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    d = Protocol()
    p = argparse.ArgumentParser(
        prog="glk-bench",
        description="ADE/FDE tables and sorted-error plots of trajectory predictors on "
        "recordings (Isele et al., Gaussian Lane Keeping, Section Evaluation).",
    )
    p.add_argument("--recording", action="extend", nargs="+", type=Path, metavar="PATH",
                   help="CitySim CSV(.gz) or AV2 scenario parquet; several paths (a shell "
                   "glob) or repeated (one ADE/FDE column pair each); a folder stands for the "
                   "recordings in it and in the folders directly below it (AV2: one folder "
                   "per scenario). Default: the embedded synthetic recording.")
    p.add_argument("--lanes", action="extend", nargs="+", metavar="PATH",
                   help="glk-lanes/1 JSON, or 'from_tracks' to derive the lanes; one for all "
                   "recordings or one per recording. Default: the recording's own map, else "
                   "lanes derived from the tracks.")
    p.add_argument("--lanes-from", action="extend", nargs="+", type=Path, metavar="PATH",
                   help="derive the lanes from the tracks of another recording (not the scored "
                   "one); one for all recordings or one per recording")
    p.add_argument("--lanes-split", type=float, default=None, metavar="FRACTION",
                   help="derive the lanes from the first FRACTION of each recording's time "
                   "span and score only after it (the evaluated window starts there)")
    p.add_argument("--fps", action="extend", nargs="+", type=float, metavar="FPS",
                   help="frame rate of a CSV; one for all recordings or one per recording. "
                   "Default: from the file's time or speed column, else 30 (with a warning)")
    p.add_argument("--estimator", choices=ESTIMATORS, default=DEFAULT_ESTIMATOR,
                   help="state estimate from the positions: causal (default; a fit over the "
                   "last 0.7 s, uses no future frame), centred (the old centred "
                   "Savitzky-Golay filter: looks 0.35 s ahead) or dataset (the file's own "
                   "speed/heading columns)")
    p.add_argument("--min-history", type=float, default=d.min_history_s, metavar="S",
                   help="s of contiguous track before an agent is predicted (default "
                   "%(default)s)")
    add_protocol_args(p)
    p.add_argument("--models", type=str, default=None,
                   help=f"comma list of registry names (default: {','.join(PAPER_MODELS)}, "
                   "those available)")
    p.add_argument("--params", type=Path, default=None, metavar="FILE",
                   help="glk-params/1 JSON (from glk-fit): parameters of the models it names; "
                   "the others keep their defaults. Recorded in results.json.")
    p.add_argument("--out", type=Path, default=Path("results/bench"),
                   help="output directory (default %(default)s)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--npz", action="store_true", help="also save per-prediction errors (.npz)")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary")
    p.add_argument("--workers", type=int, default=1, metavar="N",
                   help="local processes that run tasks: this one and N - 1 spawned ones "
                   "(default 1: in this process only); with --ray and no address, the CPUs "
                   "of the local Ray instance")
    p.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                   help="run the tasks on Ray: the cluster at ADDRESS ('auto', HOST:6379 or "
                   "ray://HOST:10001), or a local instance when no address is given "
                   "(pip install 'glk-env[ray]')")
    p.add_argument("--shard", type=float, default=None, metavar="SECONDS",
                   help="split each recording's window into tasks of this many seconds of "
                   "issue instants (same numbers as unsplit; default: one task per recording)")
    return p


def _lanes_arg(value: str) -> str | Path:
    from glk_env.data.io import FROM_TRACKS

    return FROM_TRACKS if value == FROM_TRACKS else Path(value)


def _per_recording(
    values: list[Any] | None, n: int, option: str, parser: argparse.ArgumentParser
) -> list[Any]:
    """One value per recording: `values` of length 1 (for all) or n; None when not given."""
    if not values:
        return [None] * n
    if len(values) == 1:
        return list(values) * n
    if len(values) != n:
        parser.error(f"give one {option} for all recordings or one per recording ({n}), got "
                     f"{len(values)}")
    return list(values)


def _inputs(args: argparse.Namespace, parser: argparse.ArgumentParser) -> list[dict[str, Any]]:
    """Per recording: {"path", "lanes", "lanes_from", "fps"} (lanes/lanes_from/fps may be None)."""
    lanes: list[str | Path] = [_lanes_arg(v) for v in (args.lanes or [])]
    if args.recording:
        from glk_env.data.io import recording_files

        recordings = []
        for given_path in args.recording:
            try:
                recordings += recording_files(given_path)
            except (OSError, ValueError) as exc:
                parser.error(str(exc))
    else:
        from glk_env.data.synthetic import default_recording_paths

        csv_path, default_lanes = default_recording_paths()
        recordings = [csv_path]
        if not (lanes or args.lanes_from or args.lanes_split is not None):
            lanes = [default_lanes]
    n = len(recordings)
    given = [o for o, v in (("--lanes", lanes), ("--lanes-from", args.lanes_from),
                            ("--lanes-split", args.lanes_split)) if v]
    if len(given) > 1:
        parser.error(f"give only one of {' / '.join(given)}")
    if args.lanes_split is not None and not 0.0 < args.lanes_split < 1.0:
        parser.error(f"--lanes-split must be a fraction in (0, 1), got {args.lanes_split!r}")
    for fps in args.fps or []:
        if not (math.isfinite(fps) and fps > 0):
            parser.error(f"--fps must be > 0, got {fps!r}")
    items = [
        {"path": path, "lanes": lane, "lanes_from": other, "fps": fps}
        for path, lane, other, fps in zip(
            recordings, _per_recording(lanes, n, "--lanes", parser),
            _per_recording(args.lanes_from, n, "--lanes-from", parser),
            _per_recording(args.fps, n, "--fps", parser), strict=True)
    ]
    # every input file exists before the first (maybe long) evaluation starts
    for item in items:
        for key, what in (("path", "recording"), ("lanes", "lanes"),
                          ("lanes_from", "--lanes-from recording")):
            value = item[key]
            if isinstance(value, Path) and not value.is_file():
                parser.error(f"{value}: {what} file not found")
    return items


def _output_dir(out: Path, parser: argparse.ArgumentParser) -> None:
    """Create `out` now, so that an unwritable place fails before the evaluation."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        parser.error(f"--out {out}: cannot create the output directory ({exc.strerror})")


def _check_params(args: argparse.Namespace, protocol: Protocol,
                  parser: argparse.ArgumentParser) -> None:
    """Read `--params` once here, so a bad file is a usage error before any task runs (the
    tasks read it again, each in its own process)."""
    if args.params is None:
        return
    from glk_env.predictors.param_file import load_params

    try:
        params = load_params(args.params)
    except (OSError, ValueError) as exc:
        parser.error(f"--params: {exc}")
    if params.predict_dt is not None and abs(params.predict_dt - protocol.predict_dt) > 1e-12:
        warnings.warn(f"{args.params}: the variances were fitted per {params.predict_dt} s "
                      f"step, the bench steps the models at {protocol.predict_dt} s",
                      stacklevel=2)


def _models(args: argparse.Namespace, parser: argparse.ArgumentParser) -> list[str] | None:
    if args.models is None:
        return None
    models = [m.strip() for m in args.models.split(",") if m.strip()]
    from glk_env.predictors import available

    if not models:
        parser.error(f"--models {args.models!r} names no model")
    unknown = [m for m in models if m not in available()]
    if unknown:
        parser.error(f"unknown model(s) {unknown}; available: {', '.join(available())}")
    dup = sorted({m for m in models if models.count(m) > 1})
    if dup:
        parser.error(f"--models names {dup} more than once")
    return models


def _backend(args: argparse.Namespace, parser: argparse.ArgumentParser) -> Any:
    import importlib.util

    from glk_env.bench.runner import make_backend

    if args.workers < 1:
        parser.error(f"--workers must be >= 1, got {args.workers}")
    if args.shard is not None and not args.shard > 0:
        parser.error(f"--shard must be > 0 s, got {args.shard}")
    if args.ray is not None and importlib.util.find_spec("ray") is None:
        parser.error("--ray needs Ray: pip install 'glk-env[ray]'")
    return make_backend(args.workers, args.ray or None, ray=args.ray is not None)


def _print_failure(failure: dict[str, Any]) -> None:
    print(f"glk-bench: error: {failure['task']}: {failure['error']}", file=sys.stderr,
          flush=True)


def _failure_summary(failures: list[dict[str, Any]], n_tasks: int) -> tuple[int, str]:
    """(exit status, text) for the failed tasks: 2 when a file could not be read, else 1."""
    lines = [f"glk-bench: {len(failures)} of {n_tasks} tasks failed (the others are in the "
             "results; a rerun with the same --out computes only what is missing):"]
    lines += [f"  {f['task']} ({f['path']}): {f['error']}" for f in failures]
    status = 2 if any(f["stage"] == "load" for f in failures) else 1
    return status, "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    from glk_env.bench.cache import TaskCache
    from glk_env.bench.pooled import pooled_console
    from glk_env.bench.runner import run_bench
    from glk_env.bench.tasks import plan_tasks

    parser = build_parser()
    args = parser.parse_args(argv)
    protocol = protocol_from_args(args, parser, min_history_s=args.min_history)
    models = _models(args, parser)
    _check_params(args, protocol, parser)
    backend = _backend(args, parser)
    inputs = _inputs(args, parser)
    _output_dir(args.out, parser)
    tasks = plan_tasks(inputs, models, protocol, shard_s=args.shard, estimator=args.estimator,
                       lanes_split=args.lanes_split, params=args.params)
    try:
        run = run_bench(tasks, backend, TaskCache(args.out / "tasks"),
                        progress=not args.quiet, on_failure=_print_failure)
    except RuntimeError as exc:
        parser.exit(2, f"{parser.prog}: error: {exc}\n")
    written = write_results(run.results, args.out, plots=not args.no_plots, npz=args.npz,
                            failures=run.failures)
    (args.out / "run.json").write_text(json.dumps(run.to_dict(), indent=2) + "\n")
    if not args.quiet:
        if len(run.results) > MAX_WIDE_RECORDINGS:
            from glk_env.bench.merge import pooled_record

            print(pooled_console(pooled_record(run.results)))
        else:
            print(console_summary(run.results, args.out))
        print(f"{run.tasks} tasks ({run.cached} from the cache) on {run.backend} x "
              f"{run.workers}: {run.wall_s:.1f} s (+ {run.startup_s:.1f} s start-up); wrote "
              f"{written['json']}, {written['markdown']} and {len(written['plots'])} plots")
    if run.failures:
        parser.exit(*_failure_summary(run.failures, run.tasks))
    return 0


if __name__ == "__main__":
    sys.exit(main())
