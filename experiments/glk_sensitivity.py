"""How GLK-CV's blend K trades CV against lane snapping, on the data we have.

    python experiments/glk_sensitivity.py [--out experiments/results] [--duration 100]

The paper gives no variances. GLK's per-step gain is `K = s_cv^2 / (s_cv^2 + s_ls^2)`
(Theorem 1): K -> 0 is CV, K -> 1 is LS-CV. This sweeps K at the package's `s_cv^2 = 0.2` per
step (dt = 0.1 s), with and without Remark 1 (lane variance grown with the initial lateral
offset and heading difference), on the embedded default recording and the shipped Argoverse 2
scenario under the paper's protocol (Table 1). Writes `glk_sensitivity.md` and
`glk_sensitivity.png` (ADE and FDE against K per recording, CV and LS-CV as reference lines).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from glk_env import make
from glk_env.bench import Protocol, evaluate_recording
from glk_env.data.io import load_recording
from glk_env.data.synthetic import default_recording_paths
from glk_env.metrics.plots import model_style
from glk_env.predictors.base import Predictor

REPO = Path(__file__).resolve().parents[1]
AV2 = REPO / "data" / "av2" / "scenario_0a1e6f0a-1817-4a98-b02e-db8c9327d151.parquet"
GAINS = (0.02, 0.05, 0.1, 0.2, 0.3, 0.5, 0.8, 0.95)
SIGMA_CV2 = 0.2  # per step, the package default


def glk_with_gain(k: float, remark1: bool) -> Predictor:
    """GLK-CV whose per-step gain is `k` (s_ls^2 = s_cv^2 (1 - k) / k)."""
    p = make("glk-cv", sigma_cv2=SIGMA_CV2, sigma_ls2=SIGMA_CV2 * (1.0 - k) / k, remark1=remark1)
    p.name = f"glk-cv K={k:g}" + (" R1" if remark1 else "")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=REPO / "experiments" / "results")
    parser.add_argument("--duration", type=float, default=100.0, help="s of each recording")
    args = parser.parse_args(argv)
    if not args.duration > 0:
        parser.error(f"--duration must be > 0 s, got {args.duration}")
    csv, lanes = default_recording_paths()
    recordings = {"synthetic intersection": load_recording(csv, lanes=lanes),
                  "AV2 scenario": load_recording(AV2)}
    protocol = Protocol(duration_s=args.duration)
    rows: dict[str, dict[str, dict[str, float]]] = {}
    for label, rec in recordings.items():
        models: list[str | Predictor] = ["cv", "ls-cv"]
        models += [glk_with_gain(k, r) for r in (False, True) for k in GAINS]
        res = evaluate_recording(rec, models, protocol)
        rows[label] = {n: m for n, m in res.record["models"].items()}
        print(f"{label}: {res.record['n_predictions']} predictions", file=sys.stderr)

    args.out.mkdir(parents=True, exist_ok=True)
    lines = [
        "# GLK-CV sensitivity to its gain K",
        "",
        "`python experiments/glk_sensitivity.py`; protocol of the paper's Table 1 (6 s horizon,",
        f"0.5 s interval and step, first {args.duration:g} s), `s_cv^2 = {SIGMA_CV2}` per 0.1 s "
        "step, `s_ls^2 = s_cv^2 (1 - K) / K`. R1: Remark 1 on. ADE / FDE in m, NLL in nats.",
        "",
    ]
    for label, models in rows.items():
        lines += [f"## {label}", "", "| model | ADE | FDE | NLL | n |", "|---|---:|---:|---:|---:|"]
        for name, m in models.items():
            lines.append(f"| {name} | {m['ade']:.3f} | {m['fde']:.3f} | {m['nll']:.2f} | "
                         f"{m['n_predictions']} |")
        best = min((n for n in models if n.startswith("glk")), key=lambda n: models[n]["ade"])
        lines += ["", f"Lowest GLK ADE: `{best}` ({models[best]['ade']:.3f} m); "
                  f"LS-CV {models['ls-cv']['ade']:.3f} m, CV {models['cv']['ade']:.3f} m.", ""]
    (args.out / "glk_sensitivity.md").write_text("\n".join(lines))

    fig, axes = plt.subplots(len(rows), 2, figsize=(10, 3.6 * len(rows)), squeeze=False)
    for i, (label, models) in enumerate(rows.items()):
        for j, metric in enumerate(("ade", "fde")):
            ax = axes[i, j]
            for r, marker, ls in ((False, "o", "-"), (True, "s", "--")):
                ys = [models[glk_with_gain(k, r).name][metric] for k in GAINS]
                ax.plot(GAINS, ys, marker=marker, linestyle=ls,
                        color=model_style("glk-cv")["color"],
                        label="glk-cv" + (" + Remark 1" if r else ""))
            # the reference models in their colours of every glk_env plot (dotted: constant)
            ax.axhline(models["cv"][metric], color=model_style("cv")["color"], ls=":",
                       label="cv")
            ax.axhline(models["ls-cv"][metric], color=model_style("ls-cv")["color"], ls=":",
                       label="ls-cv")
            ax.set_xscale("log")
            ax.set_xlabel("K per 0.1 s step")
            ax.set_ylabel(f"{metric.upper()} (m)")
            ax.set_title(f"{label}: {metric.upper()}")
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out / "glk_sensitivity.png", dpi=110)
    print(f"wrote {args.out / 'glk_sensitivity.md'} and glk_sensitivity.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
