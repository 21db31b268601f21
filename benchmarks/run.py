"""Speed and memory figures of glk-env, measured side by side in one run.

    python benchmarks/run.py --json OUT.json [--quick] [--only SECTION,...]

(sections: predictors, idm, wrapper, replay, learned, scale; `--only bench_scale` is the
same as `--only scale`.)

Each section lives in `benchmarks/bench_<name>.py` and exposes `run(quick: bool) -> dict`;
the dicts are merged into one JSON document. Every figure is a ratio against something measured
in the same process (a per-agent reference loop, highway-env's own code, the memory-write
bound), so the numbers mean the same on a faster or slower machine. Not a test: nothing here
asserts; the targets are printed beside the figures.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
from pathlib import Path
from typing import Any

SECTIONS = ("predictors", "idm", "wrapper", "replay", "learned", "scale")


def _merge(into: dict[str, Any], new: dict[str, Any]) -> None:
    for key, value in new.items():
        if isinstance(value, dict) and isinstance(into.get(key), dict):
            _merge(into[key], value)
        else:
            into[key] = value


def _machine() -> dict[str, Any]:
    from glk_env.versions import installed_versions, machine

    return {**machine(), "versions": installed_versions()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", type=Path, required=True, help="where to write the figures")
    parser.add_argument("--quick", action="store_true", help="fewer sizes and repeats")
    parser.add_argument(
        "--only", default=",".join(SECTIONS), help=f"comma list of sections {SECTIONS}"
    )
    args = parser.parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    wanted = [s.strip().removeprefix("bench_") for s in args.only.split(",") if s.strip()]
    unknown = sorted(set(wanted) - set(SECTIONS))
    if unknown:
        parser.error(f"unknown sections {unknown}; choose from {SECTIONS}")

    doc: dict[str, Any] = {"machine": _machine(), "quick": bool(args.quick), "sections": {}}
    for name in wanted:
        module = importlib.import_module(f"bench_{name}")
        start = time.perf_counter()
        print(f"== {name} ...", flush=True)
        figures = module.run(quick=args.quick)
        elapsed = time.perf_counter() - start
        doc["sections"][name] = {"wall_s": round(elapsed, 2)}
        _merge(doc, figures)
        print(json.dumps(figures, indent=2), flush=True)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(doc, indent=2))
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
