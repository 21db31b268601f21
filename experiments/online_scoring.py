"""Online ADE/FDE of six predictors in highway-env, scored by `PredictionWrapper` as it runs.

    .venv/bin/python experiments/online_scoring.py                        # ~2-4 min, 2 cores
    .venv/bin/python experiments/online_scoring.py --env highway-v0 --episodes 1 --out /tmp/o

For each env (default `highway-v0` and `intersection-v0`) it runs `--episodes` episodes (seeds
`--seed`, `--seed`+1, ...) with `PredictionWrapper(score=MODELS)`. At the last step of each
episode it reads the per-model summary in `info["prediction_episode"]` and the
per-prediction errors from `wrapper.scorer.prediction_errors(model)`. Then it writes to
`--out` (default `experiments/results`):
- `online_scoring.md`: per env, a table of model, ADE, FDE, miss rate, NLL, n (complete
  agent-predictions) and incomplete, pooled over the episodes;
- `online_scoring.json`: the settings, the per-episode summaries and the pooled numbers;
- `online_scoring_<env>_{ade,fde}.png`: sorted per-prediction errors
  (`glk_env.metrics.plots.sorted_error_curve`).

Settings (documented choices):
- Ego (`--ego`). The default `idm` turns the env's controlled vehicle into a highway-env
  `IDMVehicle` at each reset (`IDMVehicle.create_from`: same state, route and target speed;
  lane changes by MOBIL on highway-v0, none at the intersection). The ego then drives like the
  traffic around it, and the actions (IDLE) are ignored. `idle` keeps the controlled vehicle
  and always sends IDLE. `random` samples the action space.
- Time. Both envs run at `simulation_frequency = policy_frequency = 10` Hz, so an env step is
  0.1 s and every model step is observed. highway-env's defaults (15 Hz simulation, 1 Hz
  policy) would observe the truth only once a second. Predictions are issued every 0.5 s
  (`score_every=5`) with a 6 s horizon. Errors are taken at 0.5, 1.0, ..., 6.0 s and ADE
  averages those 12 points (`score_points="horizons"`), which is glk-bench's protocol.
  intersection-v0 gets `duration = 20` s (default 13) so that more predictions reach their
  horizon. highway-v0 keeps its 40 s.
- Every vehicle of the scene is scored, the ego included. A prediction is complete when its
  agent stays in the scene until the horizon. Agents that leave, and predictions still pending
  when the episode ends, count as incomplete and are left out of the averages.
- Numbers: ADE and FDE are in m. "Miss" means FDE > 2 m. NLL is the Gaussian NLL of the true
  position with 1e-2 m^2 added to the predicted covariance (so the deterministic CV stays
  finite), averaged over the 12 points, in nats. All are pooled over the episodes' complete
  agent-predictions.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from glk_env.sim import highway_env as hw

REPO = Path(__file__).resolve().parents[1]
MODELS: tuple[str, ...] = ("cv", "cv-turn", "ls-cv", "glk-cv", "ls-idm", "glk-idm")
ENVS: tuple[str, ...] = ("highway-v0", "intersection-v0")
EGOS: tuple[str, ...] = ("idm", "idle", "random")
HORIZON_S = 6.0
STEP_S = 0.5  # issue interval and error-point spacing, s
FREQUENCY_HZ = 10
MISS_M = 2.0
ENV_CONFIG: dict[str, dict[str, Any]] = {
    "intersection-v0": {"duration": 20},
}


class IDMEgo(gym.Wrapper):
    """Replaces the controlled vehicle by an `IDMVehicle` at every reset; actions are ignored.

    Args:
        env: a highway-env env with one controlled vehicle.
        lane_change: let the ego change lanes (MOBIL); False at intersections.
    """

    def __init__(self, env: gym.Env, lane_change: bool = True) -> None:
        super().__init__(env)
        self.lane_change = bool(lane_change)

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        hw.replace_ego_by_idm(self.env, lane_change=self.lane_change)
        # same position, heading and speed: the observation computed at reset stays right
        return obs, info


def make_env(env_id: str, ego: str, score: Sequence[str]) -> gym.Env:
    """`PredictionWrapper` (feature model cv, scoring `score`) on a configured highway-env."""
    import highway_env  # noqa: F401  (registers the envs)

    from glk_env.wrappers import PredictionWrapper

    config = {"simulation_frequency": FREQUENCY_HZ, "policy_frequency": FREQUENCY_HZ,
              **ENV_CONFIG.get(env_id, {})}
    env: gym.Env = gym.make(env_id, config=config)
    if ego == "idm":
        env = IDMEgo(env, lane_change=not env_id.startswith("intersection"))
    grid = tuple(STEP_S * np.arange(1, round(HORIZON_S / STEP_S) + 1))
    return PredictionWrapper(
        env, predictor="cv", horizons_s=(HORIZON_S,), score=tuple(score), dt=0.1,
        score_horizon_s=HORIZON_S, score_every=round(STEP_S * FREQUENCY_HZ),
        score_horizons_s=grid, score_points="horizons", miss_threshold_m=MISS_M,
    )


def _action(env: gym.Env, ego: str) -> Any:
    if ego == "random":
        return env.action_space.sample()
    idle = hw.idle_action(env)
    if idle is None:
        raise ValueError(f"ego={ego!r} holds IDLE, but {env.spec} has no IDLE meta-action")
    return idle


def run_episodes(
    env_id: str, episodes: int, seed: int, ego: str = "idm", models: Sequence[str] = MODELS,
    max_steps: int | None = None,
) -> dict[str, Any]:
    """Run `episodes` episodes; per-episode summaries and the per-prediction arrays per model.

    Returns `{"episodes": [{"seed", "steps", "sim_s", "wall_s", "end", "summary"}],
    "errors": {model: {"ade", "fde", "nll" [P]}}}`. `max_steps` cuts episodes short (tests).
    """
    from glk_env.wrappers import EPISODE_INFO_KEY

    env = make_env(env_id, ego, models)
    env.action_space.seed(seed)
    scorer = env.scorer
    assert scorer is not None
    parts: dict[str, dict[str, list[np.ndarray]]] = {
        m: {"ade": [], "fde": [], "nll": []} for m in models
    }
    out: list[dict[str, Any]] = []
    for k in range(episodes):
        tic = time.perf_counter()
        env.reset(seed=seed + k)
        steps, done, info, end = 0, False, {}, "max_steps"
        while not done:
            _, _, terminated, truncated, info = env.step(_action(env, ego))
            steps += 1
            done = terminated or truncated
            end = "terminated" if terminated else "truncated"
            if not done and max_steps is not None and steps >= max_steps:
                break
        summary = info.get(EPISODE_INFO_KEY) or scorer.summary()
        for m in models:
            per = scorer.prediction_errors(m)
            if per["ade"].shape[0] != summary[m]["complete"]:
                raise RuntimeError(f"{m}: per-prediction arrays disagree with the summary")
            for key in parts[m]:
                parts[m][key].append(per[key])
        out.append({"seed": seed + k, "steps": steps, "sim_s": steps / FREQUENCY_HZ,
                    "wall_s": time.perf_counter() - tic, "end": end,
                    "crashed": hw.is_crashed(hw.ego_of(env)), "summary": summary})
    env.close()
    errors = {m: {key: np.concatenate(v) if v else np.zeros(0) for key, v in d.items()}
              for m, d in parts.items()}
    return {"episodes": out, "errors": errors}


def pooled(run: dict[str, Any], models: Sequence[str]) -> dict[str, dict[str, Any]]:
    """Per model over all episodes: ade, fde, miss_rate, nll, n, incomplete (None if n = 0)."""
    table: dict[str, dict[str, Any]] = {}
    for m in models:
        e = run["errors"][m]
        n = int(e["ade"].shape[0])
        table[m] = {
            "ade": float(e["ade"].mean()) if n else None,
            "fde": float(e["fde"].mean()) if n else None,
            "miss_rate": float(np.mean(e["fde"] > MISS_M)) if n else None,
            "nll": float(e["nll"].mean()) if n else None,
            "n": n,
            "incomplete": int(sum(ep["summary"][m]["incomplete"] for ep in run["episodes"])),
        }
    return table


def _fmt(v: float | None, digits: int = 2) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def markdown(results: dict[str, dict[str, Any]], settings: dict[str, Any]) -> str:
    lines = [
        "# Online scoring in highway-env (PredictionWrapper)",
        "",
        f"Produced by `{settings['command']}` ({settings['date']}).",
        "",
        f"Ego: `{settings['ego']}`. {settings['episodes']} episode(s) per env, seeds from "
        f"{settings['seed']}. Simulation and policy frequency are {FREQUENCY_HZ} Hz. Predictions "
        f"are issued every {STEP_S} s for a {HORIZON_S:g} s horizon, with errors at "
        f"{STEP_S} s steps (ADE over the 12 points). Every vehicle is scored, the ego too. "
        f"Miss means FDE > {MISS_M:g} m. NLL is the 2-D Gaussian NLL with 1e-2 m^2 added to "
        "the covariance, in nats. n counts complete agent-predictions; incomplete ones "
        "(agent left, or horizon after the episode end) are left out. See "
        "`experiments/online_scoring.py` for the choices.",
        "",
    ]
    for env_id, res in results.items():
        eps = res["episodes"]
        ends = ", ".join(f"{ep['sim_s']:.1f} s{' (crash)' if ep['crashed'] else ''}"
                         for ep in eps)
        lines += [f"## {env_id}", "", f"Episodes: {ends}.", "",
                  "| model | ADE (m) | FDE (m) | miss rate | NLL | n | incomplete |",
                  "|---|---:|---:|---:|---:|---:|---:|"]
        for m, row in res["table"].items():
            lines.append(f"| {m} | {_fmt(row['ade'])} | {_fmt(row['fde'])} | "
                         f"{_fmt(row['miss_rate'], 3)} | {_fmt(row['nll'])} | {row['n']} | "
                         f"{row['incomplete']} |")
        stem = res["plots"]
        lines += ["", f"![sorted ADE]({stem['ade']}) ![sorted FDE]({stem['fde']})", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", nargs="+", default=list(ENVS), help="highway-env ids")
    p.add_argument("--episodes", type=int, default=5, help="episodes per env")
    p.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    p.add_argument("--ego", choices=EGOS, default="idm", help="how the ego drives")
    p.add_argument("--models", nargs="+", default=list(MODELS), help="scored models")
    p.add_argument("--max-steps", type=int, default=None, help="cut episodes (smoke runs)")
    p.add_argument("--out", type=Path, default=REPO / "experiments" / "results")
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error("--episodes must be >= 1")
    from glk_env.predictors import available

    if unknown := [m for m in args.models if m not in available()]:
        p.error(f"--models: unknown {unknown}; available: {', '.join(available())}")
    import highway_env  # noqa: F401  (registers the envs checked here)

    if unknown := [e for e in args.env if e not in gym.registry]:
        p.error(f"--env: unknown env id(s) {unknown}")

    from glk_env.metrics.plots import sorted_error_curve

    args.out.mkdir(parents=True, exist_ok=True)
    command = "python experiments/online_scoring.py " + " ".join(
        argv if argv is not None else sys.argv[1:])
    settings = {"command": command.strip(), "date": time.strftime("%Y-%m-%d %H:%M UTC",
                                                                   time.gmtime()),
                "ego": args.ego, "episodes": args.episodes, "seed": args.seed,
                "models": args.models, "frequency_hz": FREQUENCY_HZ, "horizon_s": HORIZON_S,
                "step_s": STEP_S, "miss_threshold_m": MISS_M, "env_config": ENV_CONFIG,
                "python": platform.python_version()}
    results: dict[str, dict[str, Any]] = {}
    tic = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # gymnasium's env-checker chatter
        for env_id in args.env:
            run = run_episodes(env_id, args.episodes, args.seed, args.ego, args.models,
                               args.max_steps)
            table = pooled(run, args.models)
            stem = env_id.replace("-", "_")
            plots = {}
            for key in ("ade", "fde"):
                name = f"online_scoring_{stem}_{key}.png"
                sorted_error_curve({m: run["errors"][m][key] for m in args.models},
                                   args.out / name,
                                   title=f"{env_id}: sorted online {key.upper()} "
                                         f"({HORIZON_S:g} s)",
                                   ylabel=f"{key.upper()} (m)")
                plots[key] = name
            results[env_id] = {"episodes": run["episodes"], "table": table, "plots": plots}
            print(f"{env_id}: {len(run['episodes'])} episode(s), "
                  f"{sum(e['wall_s'] for e in run['episodes']):.1f} s wall")
            for m, row in table.items():
                print(f"  {m:8s} ADE {_fmt(row['ade'])} FDE {_fmt(row['fde'])} "
                      f"miss {_fmt(row['miss_rate'], 3)} NLL {_fmt(row['nll'])} n {row['n']}")
    settings["wall_s"] = round(time.perf_counter() - tic, 1)
    (args.out / "online_scoring.md").write_text(markdown(results, settings) + "\n")
    doc = {"settings": settings,
           "envs": {k: {"table": v["table"], "episodes": v["episodes"], "plots": v["plots"]}
                    for k, v in results.items()}}
    (args.out / "online_scoring.json").write_text(json.dumps(doc, indent=2) + "\n")
    print(f"wrote {args.out / 'online_scoring.md'} ({settings['wall_s']} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
