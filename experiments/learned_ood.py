"""The paper's deep-learning row, on our data: a learned predictor scored out of distribution.

The paper scores GATraj (trained elsewhere) on CitySim and finds it about twice as bad as the
physics baselines. Here the learned model is our own (`glk_env.predictors.learned`, trained
with `glk-train --gatraj-protocol`: 8 observed and 12 predicted steps at 0.5 s):

1. out of distribution: the shipped checkpoint (trained on glk-synth seeds 1-3, synthetic
   highway-env intersection traffic) scored on the real Argoverse 2 scenario in data/av2/;
2. in-distribution control: a model trained on the first `--train-fraction` of one synthetic
   recording (the shipped default, glk-synth seed 0) and scored on the rest of it, beside
   the shipped model (same generator, unseen recording).

CV, GLK-CV and GLK-IDM are scored on the same predictions, with the same protocol
(glk-bench's defaults except `history_s`, raised to the 3.5 s the model reads).

    .venv/bin/python experiments/learned_ood.py [--checkpoint PATH] [--out DIR]

Writes `<out>/learned_ood.md` and `.json` (both tables, protocols, checkpoints), `<out>/av2/`
and `<out>/control/` (glk-bench's results.json, results.md, sorted and paired sorted ADE/FDE
plots) and `<out>/control/timesplit.pt` (+ .json), the control model.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from glk_env.bench import Protocol, evaluate_recording
from glk_env.bench.protocol import BenchResult
from glk_env.bench.report import json_ready, write_results
from glk_env.data.io import load_recording
from glk_env.data.recording import Recording
from glk_env.data.synthetic import default_recording_paths
from glk_env.predictors import make
from glk_env.predictors.learned import DEFAULT_CHECKPOINT, LearnedConfig, LearnedPredictor
from glk_env.predictors.learned.train import TrainSettings

REPO = Path(__file__).resolve().parents[1]
BASELINES = ("cv", "glk-cv", "glk-idm")
PAPER_ROW = ("Paper, CitySim Intersection B-01 (6 s): GATraj ADE/FDE 6.15/12.64 against GLK-CV "
             "2.26/5.47 and CV 2.98/7.75.")


def train_time_split(recording: Recording, t_split: float, cfg: LearnedConfig, epochs: int,
                     seed: int, out: Path) -> Path:
    """Train on the rows with time <= t_split (validation: its own last 20 %); save to `out`."""
    from glk_env.predictors.learned.checkpoint import save_checkpoint
    from glk_env.predictors.learned.dataset import samples_from_recording, split_by_time
    from glk_env.predictors.learned.train import fit
    from glk_env.versions import installed_versions

    start = recording.start_time
    part = recording.select_time(start, t_split)
    inner = start + 0.8 * (t_split - start)
    train, val = split_by_time(samples_from_recording(part, cfg), inner, cfg.horizon_s)
    settings = TrainSettings(seed=seed, epochs=epochs)
    state, logs, best = fit(train, val, cfg, settings, progress=True)
    record = {"protocol": "time split of one recording", "recording": recording.name,
              "train_until_s": t_split, "inner_val_from_s": inner, "n_train": train.size,
              "n_val": val.size, "horizon_s": cfg.horizon_s, "history_s": cfg.history_s,
              "config": cfg.to_dict(), "settings": settings.to_dict(), "best_epoch": best,
              "epochs": [json_ready(vars(e)) for e in logs], "versions": installed_versions()}
    return save_checkpoint(out, cfg, state, record)


def _named(name: str, checkpoint: Path) -> LearnedPredictor:
    model = make("learned", checkpoint=checkpoint)
    model.name = name
    assert isinstance(model, LearnedPredictor)
    return model


def _rows(result: BenchResult) -> list[str]:
    lines = ["| model | ADE | FDE | minADE (K) | NLL | n |", "|---|---:|---:|---:|---:|---:|"]
    for name, m in result.record["models"].items():
        min_ade = m.get("min_ade")
        mm = f"{min_ade:.2f} ({m['num_modes']})" if min_ade is not None else "-"
        nll = "-" if m["nll"] is None or not math.isfinite(m["nll"]) else f"{m['nll']:.2f}"
        lines.append(f"| {name} | {m['ade']:.2f} | {m['fde']:.2f} | {mm} | {nll} | "
                     f"{m['n_predictions']} |")
    return lines


def markdown(av2: BenchResult, control: BenchResult, info: dict[str, Any]) -> str:
    out = ["# Learned predictor out of distribution (issue 19)", "",
           f"Protocol: glk-bench defaults (6 s horizon, errors every 0.5 s, predictions every "
           f"0.5 s), history {info['history_s']:g} s; `learned-synth` = "
           f"`{info['checkpoint']}`. ADE/FDE of the most probable mode; minADE over K modes.",
           "", f"## Out of distribution: trained on synthetic, scored on AV2 ({av2.name})", "",
           *_rows(av2), "",
           f"## In-distribution control: time split of {Path(control.name).name} (train until "
           f"{info['t_split']:.1f} s, scored from there for {info['control_duration_s']:.1f} s)",
           "", *_rows(control), "", PAPER_ROW, ""]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", type=Path, default=DEFAULT_CHECKPOINT,
                   help="the synthetic-trained model (default: the shipped one)")
    p.add_argument("--av2", type=Path, default=None, help="AV2 scenario parquet (default: "
                   "the first in data/av2/)")
    p.add_argument("--train-fraction", type=float, default=0.7,
                   help="control: fraction of the recording trained on (default %(default)s)")
    p.add_argument("--epochs", type=int, default=TrainSettings().epochs,
                   help="control model epochs (default %(default)s, as the shipped model)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--baselines", default=",".join(BASELINES),
                   help="comma list of physics models scored beside (default %(default)s)")
    p.add_argument("--duration", type=float, default=100.0, help="s scored per recording")
    p.add_argument("--out", type=Path, default=REPO / "experiments" / "results" / "learned_ood")
    args = p.parse_args(argv)
    av2_path = args.av2 or next(iter(sorted((REPO / "data" / "av2").glob("scenario_*.parquet"))),
                                None)
    if av2_path is None or not Path(av2_path).is_file():
        p.error(f"no AV2 scenario found ({av2_path})")
    baselines = [m.strip() for m in args.baselines.split(",") if m.strip()]
    tic = time.perf_counter()
    synth = _named("learned-synth", args.checkpoint)
    cfg = synth.config
    protocol = Protocol(history_s=cfg.history_s, duration_s=args.duration)
    av2 = evaluate_recording(load_recording(av2_path), [synth, *baselines], protocol,
                             progress=True)

    rec = load_recording(default_recording_paths()[0])
    t_split = rec.start_time + args.train_fraction * rec.duration
    ckpt = train_time_split(rec, t_split, cfg, args.epochs, args.seed,
                            args.out / "control" / "timesplit.pt")
    rest = min(args.duration, rec.end_time - t_split)
    control_protocol = Protocol(history_s=cfg.history_s, start_s=t_split, duration_s=rest)
    control = evaluate_recording(rec, [_named("learned-timesplit", ckpt), synth, *baselines],
                                 control_protocol, progress=True)

    write_results([av2], args.out / "av2")
    write_results([control], args.out / "control")
    info = {"checkpoint": str(Path(args.checkpoint).relative_to(REPO)
                              if Path(args.checkpoint).is_relative_to(REPO) else args.checkpoint),
            "history_s": cfg.history_s, "t_split": t_split, "control_duration_s": rest,
            "train_fraction": args.train_fraction, "epochs": args.epochs, "seed": args.seed,
            "baselines": baselines}
    (args.out / "learned_ood.md").write_text(markdown(av2, control, info))
    doc = {"info": info, "av2": av2.record, "control": control.record,
           "wall_s": round(time.perf_counter() - tic, 1)}
    (args.out / "learned_ood.json").write_text(json.dumps(json_ready(doc), indent=2) + "\n")
    print(markdown(av2, control, info))
    return 0


if __name__ == "__main__":
    sys.exit(main())
