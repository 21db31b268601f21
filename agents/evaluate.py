"""Evaluate a trained run on held-out env seeds (and, for the replay env, held-out egos).

    python -m agents.evaluate runs/highway-fast-ppo/base/seed0 --episodes 5 \\
        --seeds 10000 10001 10002 [--out eval.json] [--stochastic]

For each evaluation seed `s`, `episodes` episodes are run in one env reset first with
`seed=s` (later resets continue its generator), so the episodes of a seed are reproducible.
The run's `eval.env_config` entries are added to its `env.config`; with `env.ego_holdout`
(replay env) the egos are drawn among the held-out agents (`agents.ego_split`), which
training never drives. Summary (JSON, default `RUN_DIR/eval.json`):

- per seed: mean return, crash rate, mean speed (m/s), episode length (steps), the share of an
  episode's steps spent on its most frequent action (`top_action_share`: 1.0 for a policy
  that always does one thing, a collapsed policy), and the mean of each finite online
  prediction metric (`prediction/<model>/<metric>`),
- over seeds: the mean of the per-seed means with a 95 % confidence interval from the
  t-distribution with `n_seeds - 1` degrees of freedom (`scipy.stats.t`; NaN for one seed).
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats
from stable_baselines3.common.base_class import BaseAlgorithm

from agents.callbacks import episode_prediction_metrics
from agents.config import load_config
from agents.envs import make_env
from agents.train import load_model

__all__ = ["evaluate_run", "main", "mean_ci", "run_episodes"]


def mean_ci(values: Sequence[float], level: float = 0.95) -> dict[str, float]:
    """Mean, t-distribution confidence half-width and interval of independent `values`.

    Returns `{"mean", "half_width", "low", "high", "n"}`; the interval is NaN when n < 2.
    """
    x = np.asarray([v for v in values if math.isfinite(v)], dtype=np.float64)
    n = int(x.size)
    if n == 0:
        nan = float("nan")
        return {"mean": nan, "half_width": nan, "low": nan, "high": nan, "n": 0}
    mean = float(x.mean())
    if n < 2:
        half = float("nan")
    else:
        # half width = t_{(1+level)/2, n-1} * s / sqrt(n)
        half = float(stats.t.ppf(0.5 * (1.0 + level), n - 1) * x.std(ddof=1) / math.sqrt(n))
    return {"mean": mean, "half_width": half, "low": mean - half, "high": mean + half, "n": n}


def run_episodes(
    model: BaseAlgorithm,
    env: Any,
    seed: int,
    episodes: int,
    deterministic: bool = True,
) -> list[dict[str, float]]:
    """Run `episodes` episodes of `model` in one (non-vectorised) env, first reset `seed`.

    Returns one record per episode: `return`, `length` (steps), `crashed` (0/1),
    `mean_speed` (m/s), `top_action_share` (share of steps on the most frequent action;
    NaN for Box actions) and `prediction/<model>/<metric>` entries when the env reports them.
    """
    records: list[dict[str, float]] = []
    for episode in range(episodes):
        obs, info = env.reset(seed=seed if episode == 0 else None)
        total, length, speed = 0.0, 0, 0.0
        counts: dict[Any, int] = {}
        done = False
        while not done:
            action, _ = model.predict(obs, deterministic=deterministic)
            key = action.item() if np.ndim(action) == 0 else None  # a Box action: no count
            counts[key] = counts.get(key, 0) + 1
            obs, reward, terminated, truncated, info = env.step(action)
            total += float(reward)
            length += 1
            speed += float(info.get("speed", float("nan")))
            done = bool(terminated or truncated)
        record = {
            "return": total,
            "length": float(length),
            "crashed": float(bool(info.get("crashed", False))),
            "mean_speed": speed / max(length, 1),
        }
        record["top_action_share"] = (float("nan") if None in counts
                                      else max(counts.values()) / max(length, 1))
        record.update({f"prediction/{k}": v for k, v in episode_prediction_metrics(info).items()})
        records.append(record)
    return records


def _mean_of(records: Sequence[Mapping[str, float]]) -> dict[str, float]:
    keys = sorted({k for r in records for k in r})
    out = {}
    for key in keys:
        vals = [r[key] for r in records if key in r and math.isfinite(r[key])]
        out[key] = float(np.mean(vals)) if vals else float("nan")
    return out


def evaluate_run(
    run_dir: str | Path,
    episodes: int | None = None,
    seeds: Sequence[int] | None = None,
    deterministic: bool = True,
    out: str | Path | None = None,
) -> dict[str, Any]:
    """Evaluate `RUN_DIR/model.zip`; writes and returns the summary (see module docstring).

    Args:
        run_dir: a directory written by `agents.train`.
        episodes: episodes per seed; default the run's `eval.episodes`.
        seeds: held-out env seeds; default the run's `eval.seeds`.
        deterministic: greedy actions (True) or sampled ones (the sampling seeded with each
            evaluation seed, `BaseAlgorithm.set_random_seed`, so a re-run gives the same).
        out: JSON path; default `RUN_DIR/eval.json`.
    """
    run_dir = Path(run_dir)
    config = load_config(run_dir / "config.yaml")
    episodes = int(config["eval"]["episodes"] if episodes is None else episodes)
    seeds = [int(s) for s in (config["eval"]["seeds"] if seeds is None else seeds)]
    if episodes < 1 or not seeds:
        raise ValueError(f"need episodes >= 1 and at least one seed, got {episodes}, {seeds}")
    model = load_model(run_dir)
    env_config = {**config["env"]["config"], **config["eval"]["env_config"]}
    env = make_env(config["env"]["id"], env_config, config["observation"],
                   ego_holdout=float(config["env"]["ego_holdout"]), role="eval")
    try:
        per_seed = {}
        for s in seeds:
            if not deterministic:  # sampled actions, reproducible per evaluation seed
                model.set_random_seed(s)
            per_seed[str(s)] = _mean_of(run_episodes(model, env, s, episodes, deterministic))
    finally:
        env.close()
    keys = sorted({k for v in per_seed.values() for k in v})
    summary = {
        "run_dir": str(run_dir),
        "env": config["env"]["id"],
        "variant": config["observation"]["variant"],
        "algo": config["algo"]["name"],
        "train_seed": int(config["seed"]),
        "episodes_per_seed": episodes,
        "seeds": seeds,
        "deterministic": deterministic,
        "per_seed": per_seed,
        "metrics": {k: mean_ci([v.get(k, float("nan")) for v in per_seed.values()]) for k in keys},
    }
    path = Path(out) if out is not None else run_dir / "eval.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(summary, indent=2, allow_nan=True))
    return summary


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m agents.evaluate", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir", help="directory written by agents.train")
    parser.add_argument("--episodes", type=int, default=None, help="episodes per seed")
    parser.add_argument("--seeds", type=int, nargs="+", default=None, help="held-out env seeds")
    parser.add_argument("--out", default=None, help="JSON path (default RUN_DIR/eval.json)")
    parser.add_argument("--stochastic", action="store_true", help="sample actions")
    args = parser.parse_args(argv)
    summary = evaluate_run(args.run_dir, args.episodes, args.seeds, not args.stochastic, args.out)
    for key in ("return", "crashed", "mean_speed", "length"):
        m = summary["metrics"].get(key)
        if m:
            print(f"{key:>12}: {m['mean']:.3f} +- {m['half_width']:.3f} (95% CI, n={m['n']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
