"""`glk-train`: train the learned predictor on recordings (the files glk-bench reads).

    glk-train --recording a.csv b.csv --out model.pt                  # time split 80/20
    glk-train --recording a.csv --val-recording b.csv --out model.pt  # split by recording
    glk-train --recording a.csv --gatraj-protocol --out model.pt      # 8 obs / 12 pred at 0.5 s

Thin: options -> `LearnedConfig`, `TrainSettings`, `DataSpec`; the work is in
`glk_env.predictors.learned.pipeline`. Writes the checkpoint, `<out stem>.json` beside it and
TensorBoard logs (default `runs/<out stem>`). The command that made the shipped checkpoint is
in docs/learned.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    from glk_env.predictors.learned.config import DEFAULT
    from glk_env.predictors.learned.train import TrainSettings

    s = TrainSettings()
    p = argparse.ArgumentParser(prog="glk-train", description="Train the learned trajectory "
                                "predictor (registry name 'learned') on recordings.")
    p.add_argument("--recording", action="extend", nargs="+", type=Path, required=True,
                   metavar="PATH", help="training recordings: CitySim CSV(.gz) or AV2 parquet")
    p.add_argument("--val-recording", action="extend", nargs="+", type=Path, default=[],
                   metavar="PATH", help="validation recordings (split by recording); default: "
                   "a time split of each training recording")
    p.add_argument("--val-fraction", type=float, default=0.2,
                   help="last fraction of each recording that validates (default %(default)s)")
    p.add_argument("--fps", type=float, default=None, help="override the CSV frame rate")
    p.add_argument("--interval", type=float, default=0.5,
                   help="s between sample issue instants (default %(default)s)")
    p.add_argument("--gatraj-protocol", action="store_true",
                   help="8 observed and 12 predicted steps at 0.5 s (the paper's GATraj row)")
    for name, help_ in (("obs_steps", "observed points"), ("obs_dt", "s between them"),
                        ("pred_steps", "predicted points"), ("pred_dt", "s between them"),
                        ("modes", "K modes"), ("hidden", "LSTM width")):
        kind = type(getattr(DEFAULT, name))
        p.add_argument("--" + name.replace("_", "-"), type=kind, default=None,
                       help=f"{help_} (default {getattr(DEFAULT, name)}; overrides "
                       "--gatraj-protocol)")
    p.add_argument("--epochs", type=int, default=s.epochs, help="default %(default)s")
    p.add_argument("--batch-size", type=int, default=s.batch_size, help="default %(default)s")
    p.add_argument("--lr", type=float, default=s.lr, help="Adam step (default %(default)s)")
    p.add_argument("--truncate-p", type=float, default=s.truncate_p,
                   help="probability of a truncated history (default %(default)s)")
    p.add_argument("--seed", type=int, default=s.seed, help="default %(default)s")
    p.add_argument("--threads", type=int, default=s.threads,
                   help="torch CPU threads (default %(default)s; fixed for repeatable runs)")
    p.add_argument("--device", default=s.device, help="cpu (default) or cuda")
    p.add_argument("--out", type=Path, required=True, help="checkpoint file (.pt)")
    p.add_argument("--tensorboard", type=Path, default=None,
                   help="TensorBoard log directory (default runs/<out stem>)")
    p.add_argument("--no-tensorboard", action="store_true", help="write no TensorBoard logs")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    from glk_env.predictors.learned.config import DEFAULT, GATRAJ
    from glk_env.predictors.learned.pipeline import DataSpec, train_on_recordings
    from glk_env.predictors.learned.train import TrainSettings

    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    base = GATRAJ if args.gatraj_protocol else DEFAULT
    overrides = {f.name: getattr(args, f.name) for f in dataclasses.fields(base)
                 if getattr(args, f.name, None) is not None}
    cfg = dataclasses.replace(base, **overrides)
    settings = TrainSettings(seed=args.seed, epochs=args.epochs, batch_size=args.batch_size,
                             lr=args.lr, truncate_p=args.truncate_p, threads=args.threads,
                             device=args.device)
    spec = DataSpec(train=tuple(args.recording), val=tuple(args.val_recording),
                    val_fraction=args.val_fraction, interval_s=args.interval, fps=args.fps)
    if args.out.suffix != ".pt":
        parser.error(f"--out {args.out}: the checkpoint must end in .pt")
    tb = None if args.no_tensorboard else (args.tensorboard or Path("runs") / args.out.stem)
    protocol = "gatraj" if args.gatraj_protocol and not overrides else (
        "default" if not overrides else "custom")
    try:
        for part in (cfg, settings, spec):
            part.validate()
        record = train_on_recordings(spec, cfg, settings, args.out, protocol=protocol,
                                     command=shlex.join(["glk-train", *argv]),
                                     progress=not args.quiet, tensorboard_dir=tb)
    except (OSError, ValueError, EOFError) as exc:
        parser.exit(2, f"{parser.prog}: error: {exc}\n")
    if not args.quiet:
        best = record["epochs"][record["best_epoch"]]
        print(f"wrote {args.out} (best epoch {record['best_epoch']}: val NLL "
              f"{best['val_nll']}, val ADE {best['val_ade']} m; {record['data']['n_train']} "
              f"training / {record['data']['n_val']} validation samples)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
