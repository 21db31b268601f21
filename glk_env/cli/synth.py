"""`glk-synth`: write a synthetic CitySim-format intersection recording and its lane map.

Examples::

    glk-synth --out recordings/ --seed 3 --duration 300
    glk-synth --out many/ --count 24 --duration 60   # seeds 0..23: many/intersection_s000.csv
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="glk-synth",
        description=(
            "Simulate highway-env IDM traffic at a four-way intersection and write it as a "
            "CitySim-format CSV (<name>.csv, gzipped when large) plus a glk-lanes/1 lane map "
            "(<name>.lanes.json)."
        ),
    )
    parser.add_argument("--out", required=True, help="output directory (created if missing)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument(
        "--count", type=int, default=1,
        help="recordings to write, seeds --seed .. --seed + count - 1, each named "
        "<name>_s<seed> (default 1: one recording named <name>)",
    )
    parser.add_argument(
        "--duration", type=float, default=120.0, help="recorded duration, s (default 120)"
    )
    parser.add_argument("--fps", type=float, default=30.0, help="frames per second (default 30)")
    parser.add_argument("--name", default="intersection", help="file stem (default intersection)")
    parser.add_argument(
        "--noise",
        type=float,
        default=0.05,
        help="position noise standard deviation per axis, m (default 0.05; 0 for none)",
    )
    parser.add_argument(
        "--headway",
        type=float,
        default=10.0,
        help="mean time between arrivals at each entry, s (default 10)",
    )
    parser.add_argument(
        "--warmup",
        type=float,
        default=20.0,
        help="simulated time before the first frame, s (default 20)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run `glk-synth`; returns the process exit code (2 on bad arguments)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    from glk_env.data.synthetic import generate_default

    if args.count < 1:
        parser.error(f"--count must be >= 1, got {args.count}")
    for seed in range(args.seed, args.seed + args.count):
        name = args.name if args.count == 1 else f"{args.name}_s{seed:03d}"
        try:
            csv_path, lanes_path = generate_default(
                args.out,
                seed=seed,
                duration_s=args.duration,
                fps=args.fps,
                name=name,
                position_noise_m=args.noise,
                mean_headway_s=args.headway,
                warmup_s=args.warmup,
                allow_empty=False,
            )
        except ValueError as exc:
            parser.error(f"seed {seed}: {exc}" if args.count > 1 else str(exc))
        print(f"wrote {csv_path}")
        print(f"wrote {lanes_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
