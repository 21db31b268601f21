"""Does giving a policy the predicted futures of its neighbours help?

Trains every observation variant (`base`, `+cv`, `+glk-cv`, `+glk-idm`) with several seeds on
each env under the same budget (env steps per run), evaluates each run on held-out env seeds,
and compares each variant with `base` by Welch's t-test over training seeds (the unit of
replication) on the mean evaluation return, with 95 % t confidence intervals.

    python experiments/rl_compare.py                      # defaults: about 30-40 min, 2 cores
    python experiments/rl_compare.py --budget 300 --seeds 0 --episodes 1 --out /tmp/rl \
        --runs-dir ""                                     # smoke run, all under /tmp/rl
    python experiments/rl_compare.py --envs highway roundabout --budget 20000

Writes to `--out` (default `experiments/results`): `rl_compare.csv` (one row per run),
`rl_compare.md` (table and plain-words verdicts), `rl_compare_curves.png` (learning curves:
training episode return against env steps, mean over seeds with min-max band) and
`rl_compare_final.png` (evaluation return and crash rate with 95 % CIs), and
`rl_compare_configs/<env>/<variant>/seed<k>.yaml` (each run's resolved config). Runs (models,
checkpoints, TensorBoard logs) live in `--runs-dir` (default `runs/rl_compare`, git-ignored)
as `<env>/<variant>/seed<k>`; a finished run with the same budget and evaluation settings is
reused unless `--force`.

Variants (`agents.envs.VARIANTS`): `base`, `+cv`, `+glk-cv`, `+glk-idm`, and the controls
`+oracle` (the true future, the upper bound) and `+shuffled` (`+glk-cv` permuted among the
neighbours: is the information used at all), see `agents.controls`. The Markdown report gives
per-seed returns, the effect against `base` with its Welch 95 % CI, and a power table: the
across-seed SD pooled over variants and the smallest difference n seeds detect (alpha 0.05,
power 0.8). Run the defaults as a pilot, then choose `--seeds` and `--budget` of the full
experiment from its power table.

The defaults (6000 env steps, seeds 0-2, four tasks, six variants: 72 runs) are a pilot.
Training envs do not score predictors online (`agents.envs.make_vec`); evaluation does, and
reports the online ADE/FDE. Measured on this 2-core machine (shared, 2026-12-18), one PPO run
with 2 SubprocVecEnv workers, two runs side by side (issue 17's runs): about 260 env steps/s
for `base`, 160-175 for `+glk-cv` and `+shuffled` on the reactive replay env, about 65 for
`+oracle` (a look-ahead copy of the env per step); highway-fast-v0 about 55, intersection-v2
about 29 (issue 17's figures). With the configs' 10 Hz sub-steps (docs/rl.md) and four other
agents on the machine, issue 17's final runs trained at 13-120 env steps/s (`+oracle` 13-43).

Several workers can fill one grid (each a single `--envs E --variants V --seeds S` call into
the same `--runs-dir`); `--reuse-only` then writes the report of the whole grid from the
finished runs and lists the missing ones, and `--env-budget ENV=STEPS` gives an env its own
budget. `--quick` is a smoke run of every variant on the reactive replay env (a few minutes).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

_ROOT = Path(__file__).resolve().parents[1]
if str(_ROOT) not in sys.path:  # run as a script from anywhere
    sys.path.insert(0, str(_ROOT))

from agents.config import load_config, save_config  # noqa: E402
from agents.envs import VARIANTS  # noqa: E402
from agents.evaluate import evaluate_run, mean_ci  # noqa: E402
from agents.train import train  # noqa: E402

__all__ = ["ENVS", "compare", "main", "run_grid", "summarise", "welch"]

CONFIG_DIR = _ROOT / "agents" / "configs"
# short env name -> run config
ENVS: dict[str, str] = {
    "highway": "highway_fast_ppo.yaml",
    "highway-dqn": "highway_fast_dqn.yaml",
    "intersection": "intersection_ppo.yaml",
    "roundabout": "roundabout_ppo.yaml",
    "replay": "citysim_replay_ppo.yaml",
    "replay-reactive": "citysim_replay_reactive_ppo.yaml",
    "replay-reactive-ego": "citysim_replay_reactive_ego_ppo.yaml",
    "replay-reactive-av2": "av2_replay_reactive_ppo.yaml",
}
AV2_SCENARIO = _ROOT / "data" / "av2" / "scenario_0a1e6f0a-1817-4a98-b02e-db8c9327d151.parquet"
# short env name -> overrides every run of it gets (paths resolved against the repository)
ENV_OVERRIDES: dict[str, tuple[str, ...]] = {
    "replay-reactive-av2": (f"env.config.recording={AV2_SCENARIO}",),
}
# where predictions can matter first (the replay env runs at thousands of steps/s), the
# crossing traffic of intersection-v2 next, highway-fast as the easy control last
DEFAULT_ENVS = ("replay-reactive", "replay-reactive-av2", "intersection", "highway")
# --quick: a smoke run of every variant on the cheapest task, a few minutes on 2 cores
QUICK = {"envs": ["replay-reactive"], "seeds": [0, 1], "budget": 128, "episodes": 1,
         "eval_seeds": [10000], "set": ["env.n_envs=1", "env.vec_env=dummy"]}
METRICS = ("return", "crashed", "mean_speed", "length", "top_action_share")
# metrics a reusable evaluation must have
EVAL_KEYS = METRICS
# evaluation mode -> its file in the run directory. Greedy actions are the headline; a policy
# that learned little is near-uniform, and its argmax is one action whatever it observes
# (a collapse), so the sampled policy is evaluated too.
EVAL_FILES = {"greedy": "eval.json", "sampled": "eval_sampled.json"}
SAMPLED_KEYS = ("return", "crashed")
SAMPLED_METRICS = tuple(f"sampled_{k}" for k in SAMPLED_KEYS)  # their names in a row


def _env_available(config: Mapping[str, Any]) -> str | None:
    """None when the env id can be made, else the reason it cannot."""
    import gymnasium as gym

    from agents.envs import _register_envs

    _register_envs()
    try:
        gym.spec(config["env"]["id"])
    except Exception as exc:  # gymnasium raises several NameNotFound-like errors
        return f"{type(exc).__name__}: {exc}"
    return None


def run_grid(
    envs: Sequence[str],
    variants: Sequence[str],
    seeds: Sequence[int],
    budget: int | Mapping[str, int],
    episodes: int,
    eval_seeds: Sequence[int],
    runs: Path,
    force: bool = False,
    extra: Sequence[str] = (),
    reuse_only: bool = False,
) -> tuple[list[dict[str, Any]], list[str]]:
    """Train and evaluate every (env, variant, seed) under `runs`; returns (rows, notes).

    `budget`: env steps per run, one number or env name -> steps. A run is reused when its
    `eval.json` exists and was made with the same resolved config and evaluation seeds and
    episodes (unless `force`); a trained model whose evaluation differs is evaluated again,
    not retrained. With `reuse_only`, runs without a finished model are left out (a note each)
    instead of trained: the report of a grid that parallel workers filled.
    """
    rows: list[dict[str, Any]] = []
    notes: list[str] = []
    for env_name in envs:
        env_extra = [*ENV_OVERRIDES.get(env_name, ()), *extra]
        base_cfg = load_config(CONFIG_DIR / ENVS[env_name], env_extra)
        why = _env_available(base_cfg)
        if why is not None:
            notes.append(f"env {env_name!r} ({base_cfg['env']['id']}) skipped: {why}")
            print(notes[-1], file=sys.stderr)
            continue
        steps = int(budget if isinstance(budget, int) else budget[env_name])
        for variant in variants:
            for seed in seeds:
                run_dir = runs / env_name / variant.replace("+", "plus-") / f"seed{seed}"
                config = load_config(CONFIG_DIR / ENVS[env_name], [
                    *env_extra,
                    f"seed={seed}",
                    f"observation.variant={variant}",
                    f"algo.total_timesteps={steps}",
                    f"train.run_dir={run_dir}",
                    f"train.checkpoint_freq={max(steps // 2, 1)}",
                ])
                t0 = time.time()
                try:
                    summary = _run_one(run_dir, config, episodes, eval_seeds, force, reuse_only)
                except Exception as exc:  # one broken variant must not sink the grid
                    notes.append(f"{env_name}/{variant}/seed{seed} failed: {exc!r}")
                    print(notes[-1], file=sys.stderr)
                    continue
                if summary is None:
                    notes.append(f"{env_name}/{variant}/seed{seed}: not run ({steps} steps)")
                    continue
                row: dict[str, Any] = {
                    "env": env_name,
                    "env_id": config["env"]["id"],
                    "variant": variant,
                    "seed": seed,
                    "budget": steps,
                    "seconds": round(time.time() - t0, 1),
                    "train_seconds": _train_seconds(run_dir),
                    "run_dir": str(run_dir),
                }
                row.update({k: v["mean"] for k, v in summary["greedy"]["metrics"].items()})
                row.update({f"sampled_{k}": summary["sampled"]["metrics"][k]["mean"]
                            for k in SAMPLED_KEYS})
                rows.append(row)
                print(f"{env_name:>10} {variant:>9} seed{seed}: return {row['return']:.3f} "
                      f"crash {row['crashed']:.2f} ({row['seconds']} s)", flush=True)
    return rows, notes


def _run_one(run_dir: Path, config: dict[str, Any], episodes: int, eval_seeds: Sequence[int],
             force: bool, reuse_only: bool) -> dict[str, dict[str, Any]] | None:
    """The evaluation summaries of one run, greedy (`eval.json`) and with sampled actions
    (`eval_sampled.json`): reused, re-evaluated, or trained and evaluated; None when
    `reuse_only` and no model of this config exists."""
    out: dict[str, dict[str, Any]] = {}
    for mode, name in EVAL_FILES.items():
        found = None if force else _reusable(run_dir, config, episodes, eval_seeds, name,
                                             deterministic=mode == "greedy")
        if found is not None:
            out[mode] = found
    if len(out) == len(EVAL_FILES):
        return out
    if force or not _trained(run_dir, config):
        if reuse_only:
            return None
        train(config)
    for mode, name in EVAL_FILES.items():
        if mode not in out:
            out[mode] = evaluate_run(run_dir, episodes, eval_seeds, mode == "greedy",
                                     run_dir / name)
    return out


def _train_seconds(run_dir: Path) -> float:
    """Wall-clock of the run's training (SB3's last `time/time_elapsed`), s; NaN if unlogged."""
    curve = _logged(run_dir, "time/time_elapsed")
    return float(curve[1][-1]) if curve is not None else float("nan")


def _same_config(saved: dict[str, Any], config: dict[str, Any]) -> bool:
    """`saved` (a run's `config.yaml`) is `config` resolved, but for `train.run_dir`: the run
    is found in that directory already, whether it was named relative or absolute."""
    ours = _as_saved(config)
    for cfg in (saved, ours):
        cfg["train"] = {k: v for k, v in cfg["train"].items() if k != "run_dir"}
    return saved == ours


def _as_saved(config: dict[str, Any]) -> dict[str, Any]:
    """`config` as `load_config` reads it back from the run's `config.yaml`."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "config.yaml"
        save_config(config, path)
        return load_config(path)


def _reusable(
    run_dir: Path, config: dict[str, Any], episodes: int, eval_seeds: Sequence[int],
    name: str = "eval.json", deterministic: bool = True,
) -> dict[str, Any] | None:
    """The saved evaluation `name` of a finished run of exactly this resolved `config` (every
    `--set` override included) and evaluation, else None."""
    try:
        summary = json.loads((run_dir / name).read_text())
        saved = load_config(run_dir / "config.yaml")
    except (OSError, ValueError):
        return None
    same = (
        _same_config(saved, config)
        and summary.get("episodes_per_seed") == episodes
        and summary.get("seeds") == [int(s) for s in eval_seeds]
        and bool(summary.get("deterministic", True)) == deterministic
        # evaluations from before the collapse diagnostic are redone (cheap; no training)
        and all(k in summary.get("metrics", {}) for k in EVAL_KEYS)
    )
    return summary if same else None


def _trained(run_dir: Path, config: dict[str, Any]) -> bool:
    """True when `run_dir` holds a final model trained from exactly this resolved `config`
    (then a changed evaluation re-evaluates it instead of training again)."""
    try:
        saved = load_config(run_dir / "config.yaml")
    except (OSError, ValueError):
        return False
    return (run_dir / "model.zip").exists() and _same_config(saved, config)


def welch(a: Sequence[float], b: Sequence[float]) -> tuple[float, float]:
    """Welch's t statistic and two-sided p-value of mean(a) - mean(b); NaN if n < 2 each."""
    from scipy import stats

    x = np.asarray(a, dtype=np.float64)
    y = np.asarray(b, dtype=np.float64)
    if x.size < 2 or y.size < 2 or (np.var(x) == 0 and np.var(y) == 0):
        return float("nan"), float("nan")
    with warnings.catch_warnings():  # near-identical samples: scipy warns, the p-value stands
        warnings.simplefilter("ignore", RuntimeWarning)
        res = stats.ttest_ind(x, y, equal_var=False)
    return float(res.statistic), float(res.pvalue)


def summarise(rows: Sequence[Mapping[str, Any]], alpha: float = 0.05) -> list[dict[str, Any]]:
    """One record per (env, variant): mean and 95 % CI over seeds, Welch test vs `base`."""
    out: list[dict[str, Any]] = []
    for env_name in dict.fromkeys(r["env"] for r in rows):
        env_rows = [r for r in rows if r["env"] == env_name]
        base = [r["return"] for r in env_rows if r["variant"] == "base"]
        for variant in dict.fromkeys(r["variant"] for r in env_rows):
            vr = [r for r in env_rows if r["variant"] == variant]
            rec: dict[str, Any] = {"env": env_name, "variant": variant, "n_seeds": len(vr)}
            for key in (*METRICS, *SAMPLED_METRICS):
                ci = mean_ci([float(r.get(key, float("nan"))) for r in vr])
                rec[key] = ci["mean"]
                rec[f"{key}_ci"] = ci["half_width"]
            for key in sorted({k for r in vr for k in r if k.startswith("prediction/")}):
                rec[key] = mean_ci([float(r.get(key, float("nan"))) for r in vr])["mean"]
            returns = [r["return"] for r in vr]
            rec["seed_returns"] = [float(x) for x in returns]
            for key in ("return", "crashed", *SAMPLED_METRICS):
                mine = [float(r.get(key, float("nan"))) for r in vr]
                ref = [float(r.get(key, float("nan"))) for r in env_rows
                       if r["variant"] == "base"]
                rec[f"{key}_effect"], rec[f"{key}_effect_low"], rec[f"{key}_effect_high"] = (
                    effect_ci(mine, ref))
            rec["effect"], rec["effect_low"], rec["effect_high"] = (
                rec["return_effect"], rec["return_effect_low"], rec["return_effect_high"])
            if variant == "base":
                rec["t"], rec["p"], rec["verdict"] = float("nan"), float("nan"), "reference"
            else:
                rec["t"], rec["p"] = welch(returns, base)
                rec["verdict"] = _verdict(rec["p"], rec["t"], alpha)
                if min(len(returns), len(base)) >= 2 and np.ptp(returns) == np.ptp(base) == 0:
                    rec["verdict"] = (
                        "no difference from base (every seed returned the same)"
                        if np.isclose(returns[0], base[0])
                        else "differs from base with zero spread over seeds (t-test undefined)"
                    )
            out.append(rec)
    return out


def effect_ci(a: Sequence[float], b: Sequence[float],
              level: float = 0.95) -> tuple[float, float, float]:
    """mean(a) - mean(b) and its Welch confidence interval (NaN bounds when n < 2 or no spread)."""
    from scipy import stats

    x = np.asarray(a, dtype=np.float64)
    y = np.asarray(b, dtype=np.float64)
    diff = float(x.mean() - y.mean()) if x.size and y.size else float("nan")
    if x.size < 2 or y.size < 2 or (np.var(x) == 0 and np.var(y) == 0):
        return diff, float("nan"), float("nan")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        ci = stats.ttest_ind(x, y, equal_var=False).confidence_interval(level)
    return diff, float(ci.low), float(ci.high)


def power_rows(rows: Sequence[Mapping[str, Any]],
               seeds: Sequence[int] = (3, 5, 10, 20)) -> list[dict[str, Any]]:
    """Per env: the across-seed SD of return and crash rate pooled over variants, and the
    smallest difference from base that n seeds per variant detect (alpha 0.05, power 0.8)."""
    from agents.power import min_detectable_difference, pooled_sd

    out: list[dict[str, Any]] = []
    for env_name in dict.fromkeys(r["env"] for r in rows):
        env_rows = [r for r in rows if r["env"] == env_name]
        rec: dict[str, Any] = {"env": env_name}
        for key in ("return", "crashed"):
            groups: dict[str, list[float]] = {}
            for r in env_rows:
                groups.setdefault(str(r["variant"]), []).append(float(r[key]))
            try:
                sd = pooled_sd(groups)
            except ValueError:  # one seed per variant: no spread to pool
                sd = float("nan")
            rec[f"{key}_sd"] = sd
            for n in seeds:
                rec[f"{key}_mde_{n}"] = (min_detectable_difference(sd, n)
                                         if math.isfinite(sd) else float("nan"))
        out.append(rec)
    return out


def _verdict(p: float, t: float, alpha: float) -> str:
    if not math.isfinite(p):
        return "not testable (need >= 2 seeds per variant)"
    if p >= alpha:
        return f"no significant difference from base (Welch p = {p:.3f})"
    side = "higher" if t > 0 else "lower"
    return f"significantly {side} return than base (Welch p = {p:.3f})"


def _fmt(x: Any, digits: int = 3) -> str:
    if isinstance(x, float):
        return "nan" if not math.isfinite(x) else f"{x:.{digits}f}"
    return str(x)


def write_csv(rows: Sequence[Mapping[str, Any]], path: Path) -> None:
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)


def _header(rows: Sequence[Mapping[str, Any]], args: argparse.Namespace) -> list[str]:
    """What ran: per env the budget and training seeds, the evaluation, the statistics."""
    per_env = []
    for env_name in dict.fromkeys(r["env"] for r in rows):
        er = [r for r in rows if r["env"] == env_name]
        budgets = sorted({int(r["budget"]) for r in er})
        seeds = sorted({int(r["seed"]) for r in er})
        per_env.append(f"{env_name}: {'/'.join(map(str, budgets))} env steps per run, "
                       f"training seeds {seeds}")
    return [
        "# RL comparison: does a policy gain from its neighbours' predicted futures?",
        "",
        "Runs: " + ("; ".join(per_env) if per_env else "none") + ". "
        f"Evaluation: {args.episodes} episodes on each of the held-out env seeds "
        f"{list(args.eval_seeds)}, deterministic actions. Mean over training seeds with 95 % "
        "t confidence half-widths; each variant is compared with `base` by Welch's t-test on "
        "the per-seed mean evaluation return (alpha = 0.05); the effects on return and crash "
        "rate come with Welch 95 % confidence intervals. `top action` is the share of an "
        "evaluation episode's steps on its most frequent action (1.00: a policy that always "
        "does one thing).",
    ]


def _effect(s: Mapping[str, Any], key: str) -> str:
    if s["variant"] == "base":
        return "–"
    return (f"{_fmt(s[f'{key}_effect'], 2)} [{_fmt(s[f'{key}_effect_low'], 2)}, "
            f"{_fmt(s[f'{key}_effect_high'], 2)}]")


def _main_table(summary: Sequence[Mapping[str, Any]]) -> list[str]:
    lines = [
        "",
        "| env | variant | seeds | return | per-seed returns | effect vs base (95 % CI) |"
        " crash rate | crash effect vs base (95 % CI) | mean speed (m/s) | length |"
        " top action | Welch p | verdict |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s in summary:
        per_seed = ", ".join(_fmt(x, 2) for x in s.get("seed_returns", []))
        lines.append(
            f"| {s['env']} | {s['variant']} | {s['n_seeds']} | "
            f"{_fmt(s['return'])} +- {_fmt(s['return_ci'])} | {per_seed} | "
            f"{_effect(s, 'return')} | "
            f"{_fmt(s['crashed'], 2)} +- {_fmt(s['crashed_ci'], 2)} | {_effect(s, 'crashed')} | "
            f"{_fmt(s['mean_speed'], 2)} | {_fmt(s['length'], 1)} | "
            f"{_fmt(s['top_action_share'], 2)} | {_fmt(s['p'])} | {s['verdict']} |"
        )
    return lines


def _sampled_table(summary: Sequence[Mapping[str, Any]]) -> list[str]:
    if not any(math.isfinite(s.get("sampled_return", float("nan"))) for s in summary):
        return []
    lines = [
        "",
        "The same runs evaluated with sampled actions (the policy's own distribution; same "
        "episodes and seeds; sampling seeded per evaluation seed):",
        "",
        "| env | variant | seeds | return | effect vs base (95 % CI) | crash rate |"
        " crash effect vs base (95 % CI) |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in summary:
        lines.append(
            f"| {s['env']} | {s['variant']} | {s['n_seeds']} | "
            f"{_fmt(s['sampled_return'])} +- {_fmt(s['sampled_return_ci'])} | "
            f"{_effect(s, 'sampled_return')} | {_fmt(s['sampled_crashed'], 2)} +- "
            f"{_fmt(s['sampled_crashed_ci'], 2)} | {_effect(s, 'sampled_crashed')} |")
    return lines


def _prediction_table(summary: Sequence[Mapping[str, Any]]) -> list[str]:
    pred_keys = sorted({k for s in summary for k in s
                        if k.startswith("prediction/") and k.endswith(("/ade", "/fde"))})
    if not pred_keys:
        return []
    names = [k.removeprefix("prediction/") for k in pred_keys]
    lines = [
        "",
        "Online prediction errors during evaluation (m, mean over seeds; scored by the "
        "prediction wrapper in the evaluation env only, so `base` runs have none; `+oracle` "
        "and `+shuffled` report the models of `observation.score`):",
        "",
        "| env | variant | " + " | ".join(names) + " |",
        "|---|---|" + "---|" * len(names),
    ]
    for s in summary:
        if any(k in s for k in pred_keys):
            vals = " | ".join(_fmt(s.get(k, float("nan")), 2) for k in pred_keys)
            lines.append(f"| {s['env']} | {s['variant']} | {vals} |")
    return lines


def _power_table(rows: Sequence[Mapping[str, Any]], ns: Sequence[int] = (3, 5, 10, 20)
                 ) -> list[str]:
    power = power_rows(rows, ns)
    if not power:
        return []
    lines = [
        "", "## Power",
        "",
        "Across-seed standard deviation pooled over the variants of each env, and the "
        "smallest true difference from `base` that n training seeds per variant detect with "
        "a two-sided t-test at alpha 0.05 with power 0.8 (`agents.power`). A pilot's SD "
        "tells how many seeds the full experiment needs.",
        "",
        "| env | return SD | " + " | ".join(f"return MDE n={n}" for n in ns)
        + " | crash SD | " + " | ".join(f"crash MDE n={n}" for n in ns) + " |",
        "|---|" + "---|" * (2 * len(ns) + 2),
    ]
    for p in power:
        lines.append(
            f"| {p['env']} | {_fmt(p['return_sd'], 2)} | "
            + " | ".join(_fmt(p[f"return_mde_{n}"], 2) for n in ns)
            + f" | {_fmt(p['crashed_sd'], 2)} | "
            + " | ".join(_fmt(p[f"crashed_mde_{n}"], 2) for n in ns) + " |")
    return lines


def _result_lines(summary: Sequence[Mapping[str, Any]]) -> list[str]:
    lines = ["", "## Result", ""]
    tested = [s for s in summary if s["variant"] != "base"]
    if not tested:
        lines.append("No variant was compared with base (nothing ran, or only base).")
    for s in tested:
        lines.append(f"- {s['env']}, `{s['variant']}`: {s['verdict']}; return effect "
                     f"{_effect(s, 'return')}, crash-rate effect {_effect(s, 'crashed')}.")
    significant = [s for s in tested if math.isfinite(s["p"]) and s["p"] < 0.05]
    if tested and not significant:
        lines += ["", "In plain words: at this budget and number of seeds, no prediction "
                  "variant changed the evaluation return significantly compared with the base "
                  "observation."]
    elif significant:
        named = ", ".join(f"{s['env']} `{s['variant']}` ({_effect(s, 'return')}, "
                          f"p = {s['p']:.3f})" for s in significant)
        lines += ["", f"In plain words: the evaluation return differed significantly from the "
                  f"base observation's for {named}; every other variant did not."]
    return lines


def reproduce_command(args: argparse.Namespace) -> str:
    """The command line that rebuilds this report from the same runs (training what is
    missing; add `--reuse-only` to report finished runs only)."""
    parts = ["python experiments/rl_compare.py", "--envs", *args.envs, "--variants",
             *args.variants, "--seeds", *map(str, args.seeds), "--budget", str(args.budget)]
    if args.env_budget:
        parts += ["--env-budget", *args.env_budget]
    runs = Path(args.runs_dir) if args.runs_dir else Path(args.out) / "runs"
    if runs.is_absolute() and runs.is_relative_to(_ROOT):
        runs = runs.relative_to(_ROOT)  # the repository's own runs/ reads the same anywhere
    parts += ["--episodes", str(args.episodes), "--eval-seeds", *map(str, args.eval_seeds),
              "--runs-dir", str(runs)]
    if args.set:
        parts += ["--set", *args.set]
    return " ".join(parts)


def write_markdown(
    summary: Sequence[Mapping[str, Any]],
    rows: Sequence[Mapping[str, Any]],
    notes: Sequence[str],
    args: argparse.Namespace,
    path: Path,
) -> None:
    lines = [*_header(rows, args), *_main_table(summary), *_sampled_table(summary),
             *_prediction_table(summary),
             *_power_table(rows), *_result_lines(summary)]
    lines += [
        "",
        "Caveats: a few seeds and a small budget give low power; a non-significant result "
        "is not evidence of no effect. Learning curves: `rl_compare_curves.png`; final "
        "metrics: `rl_compare_final.png`; per-run numbers: `rl_compare.csv`. Why earlier "
        "runs collapsed, the fix in the run configs and the pilot behind the seed count: "
        "`docs/rl.md`.",
        "",
        "## Reproduce",
        "",
        "Each run's resolved config is `<runs-dir>/<env>/<variant>/seed<k>/config.yaml`, its "
        "model `model.zip` beside it (with checkpoints and logs). This report:",
        "",
        "```",
        reproduce_command(args),
        "```",
    ]
    if notes:
        lines += ["", "## Notes", "", *[f"- {n}" for n in notes]]
    path.write_text("\n".join(lines) + "\n")


def _logged(run_dir: str | Path, key: str) -> tuple[np.ndarray, np.ndarray] | None:
    """(env steps, `key`) over the rows of the run's `logs/progress.csv` that log `key`."""
    path = Path(run_dir) / "logs" / "progress.csv"
    if not path.exists():
        return None
    steps, values = [], []
    with path.open() as fh:
        for rec in csv.DictReader(fh):
            v, s = rec.get(key, ""), rec.get("time/total_timesteps", "")
            if v and s:
                steps.append(float(s))
                values.append(float(v))
    if not steps:
        return None
    return np.asarray(steps), np.asarray(values)


def _curve(run_dir: str) -> tuple[np.ndarray, np.ndarray] | None:
    """The learning curve of a run: training episode return against env steps."""
    return _logged(run_dir, "episode/return")


SMOOTH = 9  # log rows (PPO rollouts) per point of a learning curve


def _smooth(y: np.ndarray, window: int = SMOOTH) -> np.ndarray:
    """Trailing mean of `y` over up to `window` rows (fewer at the start): one rollout's
    episodes are few, so the raw curve is mostly noise."""
    c = np.cumsum(np.concatenate([[0.0], y]))
    i = np.arange(1, y.size + 1)
    lo = np.maximum(i - window, 0)
    return (c[i] - c[lo]) / (i - lo)


def plot(rows: Sequence[Mapping[str, Any]], summary: Sequence[Mapping[str, Any]],
         out: Path, budget: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from glk_env.metrics.plots import model_style

    def style(variant: str) -> dict[str, Any]:
        """A "+model" variant in that model's colour (as in every glk_env plot); base grey."""
        return {"color": "#a0a0a0", "linestyle": "-"} if variant == "base" else model_style(
            variant.lstrip("+"))

    envs = list(dict.fromkeys(r["env"] for r in rows))
    if not envs:
        return
    fig, axes = plt.subplots(1, len(envs), figsize=(5 * len(envs), 3.6), squeeze=False)
    for ax, env_name in zip(axes[0], envs, strict=True):
        # each env on its own budget (`budget` when a row does not say)
        top = max(float(r.get("budget", budget)) for r in rows if r["env"] == env_name)
        grid = np.linspace(0.0, top, 25)
        for variant in dict.fromkeys(r["variant"] for r in rows if r["env"] == env_name):
            curves = [c for r in rows if r["env"] == env_name and r["variant"] == variant
                      if (c := _curve(r["run_dir"])) is not None]
            if not curves:
                continue
            ys = np.stack([np.interp(grid, s, _smooth(y), left=np.nan) for s, y in curves])
            with warnings.catch_warnings():  # all-NaN columns before the first episode
                warnings.simplefilter("ignore", RuntimeWarning)
                mean = np.nanmean(ys, axis=0)
                lo, hi = np.nanmin(ys, axis=0), np.nanmax(ys, axis=0)
            ax.plot(grid, mean, label=variant, **style(variant))
            ax.fill_between(grid, lo, hi, alpha=0.2, color=style(variant)["color"])
        ax.set_title(env_name)
        ax.set_xlabel("env steps (all training envs)")
        ax.set_ylabel(f"training episode return, reward units\n(mean of {SMOOTH} log rows)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "rl_compare_curves.png", dpi=120)
    plt.close(fig)

    fig, axes = plt.subplots(2, len(envs), figsize=(5 * len(envs), 6), squeeze=False)
    for j, env_name in enumerate(envs):
        recs = [s for s in summary if s["env"] == env_name]
        x = np.arange(len(recs))
        for i, (key, label) in enumerate((("return", "eval return"), ("crashed", "crash rate"))):
            ax = axes[i][j]
            err = [0.0 if not math.isfinite(s[f"{key}_ci"]) else s[f"{key}_ci"] for s in recs]
            ax.bar(x, [s[key] for s in recs], yerr=err, capsize=4, alpha=0.7,
                   color=[style(s["variant"])["color"] for s in recs])
            ax.set_xticks(x, [s["variant"] for s in recs])
            ax.set_ylabel(f"{label}, share of episodes (95% CI)" if key == "crashed" else
                          f"{label}, reward units (95% CI)")
            if key == "crashed":
                ax.set_ylim(0.0, 1.05)
            if i == 0:
                ax.set_title(env_name)
    fig.tight_layout()
    fig.savefig(out / "rl_compare_final.png", dpi=120)
    plt.close(fig)


def compare(args: argparse.Namespace) -> list[dict[str, Any]]:
    """Run the grid, write CSV, Markdown and plots; returns the summary records."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = Path(args.runs_dir) if args.runs_dir else out / "runs"
    budgets = {env_name: args.budget for env_name in args.envs}
    budgets.update(_env_budgets(args.env_budget))
    rows, notes = run_grid(args.envs, args.variants, args.seeds, budgets, args.episodes,
                           args.eval_seeds, runs, args.force, args.set, args.reuse_only)
    summary = summarise(rows)
    save_configs(rows, out / "rl_compare_configs")
    write_csv(rows, out / "rl_compare.csv")
    write_markdown(summary, rows, notes, args, out / "rl_compare.md")
    plot(rows, summary, out, max(budgets.values()))
    return summary


def save_configs(rows: Sequence[Mapping[str, Any]], dest: Path) -> None:
    """Copy each run's resolved `config.yaml` to `dest/<env>/<variant>/seed<k>.yaml` (the
    models stay in the git-ignored runs directory; the configs go with the report)."""
    import shutil

    for r in rows:
        src = Path(r["run_dir"]) / "config.yaml"
        if src.exists():
            target = dest / str(r["env"]) / str(r["variant"]).replace("+", "plus-")
            target.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, target / f"seed{r['seed']}.yaml")


def _env_budgets(items: Sequence[str]) -> dict[str, int]:
    """`["highway=10000", ...]` -> `{"highway": 10000}`; ValueError naming a bad item."""
    out: dict[str, int] = {}
    for item in items:
        name, sep, steps = item.partition("=")
        if not sep or name not in ENVS or not steps.isdigit() or int(steps) < 1:
            raise ValueError(f"--env-budget {item!r} must look like ENV=STEPS with ENV one of "
                             f"{sorted(ENVS)} and STEPS >= 1")
        out[name] = int(steps)
    return out


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=list(DEFAULT_ENVS), choices=sorted(ENVS))
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--budget", type=int, default=6000, help="env steps per run")
    parser.add_argument("--env-budget", nargs="*", default=[], metavar="ENV=STEPS",
                        help="per-env budget overriding --budget, e.g. highway=10000")
    parser.add_argument("--reuse-only", action="store_true",
                        help="train nothing: report the finished runs of the grid only")
    parser.add_argument("--episodes", type=int, default=3, help="eval episodes per eval seed")
    parser.add_argument("--eval-seeds", nargs="+", type=int, default=[10000, 10001, 10002])
    parser.add_argument("--out", default=str(_ROOT / "experiments" / "results"))
    parser.add_argument("--runs-dir", default=str(_ROOT / "runs" / "rl_compare"),
                        help="where the runs (models, logs) go; '' for OUT/runs")
    parser.add_argument("--force", action="store_true", help="retrain runs that have results")
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                        help="config overrides for every run, e.g. env.n_envs=1")
    parser.add_argument("--quick", action="store_true",
                        help=f"smoke run: every variant on {QUICK['envs']}, seeds "
                        f"{QUICK['seeds']}, {QUICK['budget']} steps, one eval episode")
    args = parser.parse_args(argv)
    if args.quick:
        for key, value in QUICK.items():
            setattr(args, key, [*value, *args.set] if key == "set" else value)
    if args.budget < 1:
        parser.error("--budget must be >= 1")
    if args.episodes < 1:
        parser.error("--episodes must be >= 1")
    try:
        _env_budgets(args.env_budget)
    except ValueError as exc:
        parser.error(str(exc))
    try:  # a bad override is a usage error now, not a traceback after the first run
        for env_name in args.envs:
            load_config(CONFIG_DIR / ENVS[env_name], list(args.set))
    except ValueError as exc:
        parser.error(f"--set: {exc}")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    summary = compare(parse_args(argv))
    for s in summary:
        print(f"{s['env']:>10} {s['variant']:>9}: return {_fmt(s['return'])} +- "
              f"{_fmt(s['return_ci'])}  {s['verdict']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
