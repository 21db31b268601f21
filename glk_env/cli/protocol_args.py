"""The evaluation-protocol options shared by glk-bench and glk-fit (one definition of each)."""

from __future__ import annotations

import argparse
from typing import Any

from glk_env.bench.protocol import Protocol

__all__ = ["add_protocol_args", "protocol_from_args"]


def add_protocol_args(p: argparse.ArgumentParser) -> None:
    """--horizon, --interval, --step, --duration, --ignore-first, --predict-dt (s), with the
    paper's defaults of `Protocol`."""
    d = Protocol()
    p.add_argument("--horizon", type=float, default=d.horizon_s, help="s (default %(default)s)")
    p.add_argument("--interval", type=float, default=d.interval_s,
                   help="s between predictions (default %(default)s)")
    p.add_argument("--step", type=float, default=d.step_s,
                   help="s between scored points (default %(default)s)")
    p.add_argument("--duration", type=float, default=d.duration_s,
                   help="s of each recording evaluated from its start (default %(default)s)")
    p.add_argument("--ignore-first", type=float, default=d.ignore_first_s,
                   help="s after an agent appears without scored predictions (Table 2: 2)")
    p.add_argument("--predict-dt", type=float, default=d.predict_dt,
                   help="s, the models' internal step (their variances are per step); must "
                   "divide --step (default %(default)s)")


def protocol_from_args(args: argparse.Namespace, parser: argparse.ArgumentParser,
                       **extra: Any) -> Protocol:
    """The validated `Protocol` of the parsed options (plus `extra` fields); a usage error
    naming the bad value otherwise."""
    protocol = Protocol(horizon_s=args.horizon, interval_s=args.interval, step_s=args.step,
                        duration_s=args.duration, ignore_first_s=args.ignore_first,
                        predict_dt=args.predict_dt, **extra)
    try:
        protocol.validate()
    except ValueError as exc:
        parser.error(str(exc))
    return protocol
