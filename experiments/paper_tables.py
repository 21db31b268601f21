"""Reproduce the shape of the paper's Tables 1 and 2 on the data we have.

CitySim (the paper's data) is not public, so the tables are computed on
- the embedded synthetic intersection recording (`glk_env.data.synthetic.default_recording_paths`),
- the real Argoverse 2 scenario shipped with the project (`scenario_*.parquet`, 11 s at 10 Hz),
under both protocols: Table 1 (`ignore_first_s = 0`) and Table 2 (`ignore_first_s = 2`).

    .venv/bin/python experiments/paper_tables.py [--av2 PATH] [--out experiments/results]

Writes `<out>/paper_tables.md` (both tables, with the paper's own numbers for reference),
`<out>/table1/` and `<out>/table2/` (results.json, results.md and the sorted / paired sorted
ADE and FDE plots per recording).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from glk_env.bench import Protocol, drop_first_seconds, evaluate_recording
from glk_env.bench.report import console_summary, results_markdown, write_results
from glk_env.data.recording import Recording

REPO = Path(__file__).resolve().parents[1]
AV2_DIRS = (REPO / "data" / "av2",)

PAPER = """\
The paper's numbers on CitySim Intersection B (6 s horizon; not reproducible here):

| Model | B-01 ADE | B-01 FDE | B-02 ADE | B-02 FDE |
|---|---:|---:|---:|---:|
| CV | 2.98 | 7.75 | 2.60 | 6.91 |
| LS-CV | 2.42 | 5.90 | 2.38 | 6.19 |
| GLK-CV | 2.26 | 5.47 | 2.33 | 5.93 |
| LS-IDM | 2.99 | 7.07 | 2.69 | 6.68 |
| GLK-IDM | 2.84 | 6.54 | 2.69 | 6.39 |

Table 2 (first 2 s of each vehicle dropped): GLK-IDM best (3.78/9.17 and 5.13/12.03),
CV worst (8.30/23.74 and 9.54/28.92).
"""


def find_av2(explicit: Path | None) -> Path | None:
    """The AV2 scenario parquet: `explicit`, else the first `scenario_*.parquet` found."""
    if explicit is not None:
        if not explicit.is_file():
            raise FileNotFoundError(f"{explicit}: AV2 scenario not found")
        return explicit
    for d in AV2_DIRS:
        found = sorted(d.glob("scenario_*.parquet")) if d.is_dir() else []
        if found:
            return found[0]
    return None



def shipped_recordings() -> dict[str, Recording]:
    """The recordings that ship with the repository, loaded: `{"synthetic": ..., "AV2": ...}`
    (AV2 only when its scenario is found)."""
    from glk_env.data.io import load_recording
    from glk_env.data.synthetic import default_recording_paths

    csv_path, lanes_path = default_recording_paths()
    recordings = {"synthetic": load_recording(csv_path, lanes=lanes_path)}
    av2 = find_av2(None)
    if av2 is not None:
        recordings["AV2"] = load_recording(av2)
    return recordings

def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--av2", type=Path, default=None, help="AV2 scenario parquet")
    p.add_argument("--out", type=Path, default=REPO / "experiments" / "results")
    p.add_argument("--models", type=str, default=None, help="comma list (default: paper's five)")
    p.add_argument("--duration", type=float, default=100.0, help="s per recording")
    p.add_argument("--no-plots", action="store_true")
    args = p.parse_args(argv)
    models = [m.strip() for m in args.models.split(",")] if args.models else None
    from glk_env.predictors import available

    if models is not None and (unknown := [m for m in models if m not in available()]):
        p.error(f"--models: unknown {unknown}; available: {', '.join(available())}")
    if args.av2 is not None and not args.av2.is_file():
        p.error(f"--av2 {args.av2}: file not found")
    if not args.duration > 0:
        p.error(f"--duration must be > 0 s, got {args.duration}")

    from glk_env.data.io import load_recording
    from glk_env.data.synthetic import default_recording_paths

    csv_path, lanes_path = default_recording_paths()
    recordings = [load_recording(csv_path, lanes=lanes_path)]
    av2 = find_av2(args.av2)
    if av2 is not None:
        recordings.append(load_recording(av2))
    else:
        print("AV2 scenario not found; only the synthetic recording is evaluated")

    sections = ["# Paper tables on the project's data", ""]
    tic = time.perf_counter()
    # Table 2 only drops predictions, so it is a filter of Table 1's run (drop_first_seconds)
    protocol = Protocol(duration_s=args.duration)
    full = [evaluate_recording(r, models, protocol, progress=True) for r in recordings]
    for table, ignore in (("table1", 0.0), ("table2", 2.0)):
        results = [drop_first_seconds(res, rec, ignore)
                   for res, rec in zip(full, recordings, strict=True)]
        write_results(results, args.out / table, plots=not args.no_plots)
        title = f"## Table {table[-1]}: predictions in a vehicle's first {ignore:g} s ignored"
        md = results_markdown(results).replace("# glk-bench results", title)
        sections += [md, f"Plots: `{table}/sorted_*.png`, `{table}/paired_*.png`.", ""]
        print(console_summary(results))
    sections.append(PAPER)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "paper_tables.md").write_text("\n".join(sections))
    print(f"wrote {args.out / 'paper_tables.md'} in {time.perf_counter() - tic:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
