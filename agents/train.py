"""Train a PPO or DQN agent from a YAML run config.

    python -m agents.train --config highway_fast_ppo \\
        observation.variant=+glk-cv seed=1 algo.total_timesteps=20000

`--config` takes a YAML file or the name of a shipped config (`--list-configs`). Progress goes
to stdout: what is trained where, then one line per tenth of the budget (steps, steps/s, ETA,
return and crash rate of the episodes just finished), then the run directory; `--quiet`
prints the run directory only. SB3's own table comes with `train.log_formats=[stdout,csv]`.

The run directory (default `{train.out_dir}/{name}/{variant}/seed{seed}`) receives:
`config.yaml` (the resolved config, written before training), `model.zip` (the final model),
`checkpoints/model_<steps>_steps.zip` (every `train.checkpoint_freq` env steps) and `logs/`
(TensorBoard events and `progress.csv` with the `agents.callbacks` metrics).
"""

from __future__ import annotations

import argparse
import copy
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch
from stable_baselines3 import DQN, PPO
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import VecEnv

from agents.callbacks import EpisodeMetricsCallback, ProgressCallback
from agents.config import load_config, save_config, shipped_configs
from agents.envs import env_seed_base, make_env, make_vec, obs_layout
from agents.features import VehicleSetExtractor

__all__ = ["ALGORITHMS", "build_model", "main", "policy_kwargs", "run_dir_of", "train"]

ALGORITHMS: dict[str, type[BaseAlgorithm]] = {"ppo": PPO, "dqn": DQN}

_EXTRACTORS = ("flatten", "pooling", "attention")


def run_dir_of(config: Mapping[str, Any]) -> Path:
    """The run directory: `train.run_dir`, else `{out_dir}/{name}/{variant}/seed{seed}`."""
    train_cfg = config["train"]
    if train_cfg["run_dir"]:
        return Path(train_cfg["run_dir"])
    variant = str(config["observation"]["variant"]).replace("+", "plus-")
    return Path(train_cfg["out_dir"]) / str(config["name"]) / variant / f"seed{config['seed']}"


def policy_kwargs(config: Mapping[str, Any], env: gym.Env) -> dict[str, Any]:
    """SB3 `policy_kwargs` of a config: net_arch and the features extractor (layout of `env`)."""
    feats = config["features"]
    kind = feats["extractor"]
    if kind not in _EXTRACTORS:
        raise ValueError(f"features.extractor must be one of {_EXTRACTORS}, got {kind!r}")
    out: dict[str, Any] = {"net_arch": list(config["algo"]["net_arch"])}
    if kind == "flatten":
        return out
    out["features_extractor_class"] = VehicleSetExtractor
    out["features_extractor_kwargs"] = {
        "layout": obs_layout(env),
        "mode": kind,
        "pool": feats["pool"],
        "hidden": int(feats["hidden"]),
        "features_dim": int(feats["features_dim"]),
        "heads": int(feats["heads"]),
    }
    return out


def build_model(config: Mapping[str, Any], env: VecEnv, probe: gym.Env) -> BaseAlgorithm:
    """The SB3 algorithm of `config["algo"]` on `env` (`probe`: one env for the layout).

    Raises:
        ValueError: on an unknown `algo.name`; TypeError (from SB3) on a bad `algo.kwargs` key.
    """
    algo = config["algo"]
    name = algo["name"]
    if name not in ALGORITHMS:
        raise ValueError(f"algo.name must be one of {sorted(ALGORITHMS)}, got {name!r}")
    policy = "MultiInputPolicy" if isinstance(env.observation_space, gym.spaces.Dict) else (
        "MlpPolicy"
    )
    kwargs = dict(algo["kwargs"])
    seed = int(config["seed"])
    try:
        model = ALGORITHMS[name](
            policy,
            env,
            seed=seed,
            device=algo["device"],
            policy_kwargs=policy_kwargs(config, probe),
            verbose=int(config["train"]["verbose"]),
            **kwargs,
        )
    except TypeError as exc:
        raise TypeError(f"algo.kwargs {sorted(kwargs)} for {name}: {exc}") from exc
    # SB3's `seed` re-seeds the vec env with seed + i; give the envs back their own stream
    # (`make_vec`), or env 1 of training seed s replays env 0 of seed s + 1
    env.seed(env_seed_base(seed))
    return model


def _check_integers(config: Mapping[str, Any]) -> None:
    """ValueError naming the key when a count the run needs is not an integer (an override
    such as `seed=abc` would otherwise fail deep inside as `int('abc')`)."""
    for key, lo in (("seed", 0), ("algo.total_timesteps", 1), ("train.torch_threads", 0),
                    ("env.n_envs", 1)):
        value: Any = config
        for part in key.split("."):
            value = value[part]
        if isinstance(value, bool) or not isinstance(value, int) or value < lo:
            raise ValueError(f"{key} must be an integer >= {lo}, got {value!r}")


def _announce(config: Mapping[str, Any], run_dir: Path) -> None:
    algo, env = config["algo"], config["env"]
    print(f"training {algo['name']} on {env['id']} ({env['n_envs']} env(s)), observation "
          f"{config['observation']['variant']}, seed {config['seed']}, "
          f"{algo['total_timesteps']} steps -> {run_dir}", flush=True)
    if "tensorboard" in config["train"]["log_formats"]:
        print(f"  watch: tensorboard --logdir {run_dir / 'logs'}", flush=True)


def train(config: Mapping[str, Any], progress: bool = True) -> Path:
    """Train one run; returns its directory (see the module docstring for its contents).

    Args:
        config: a resolved run config (`agents.config.load_config`).
        progress: print what is trained and a progress line per tenth of the budget (stdout).
    """
    config = copy.deepcopy(dict(config))
    _check_integers(config)
    threads = int(config["train"]["torch_threads"])
    if threads > 0:
        torch.set_num_threads(threads)
    run_dir = run_dir_of(config)
    config["train"]["run_dir"] = str(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    save_config(config, run_dir / "config.yaml")
    if progress:
        _announce(config, run_dir)

    probe = make_env(config["env"]["id"], config["env"]["config"], config["observation"],
                     score_online=False)
    # One reset in this process: a broken env or predictor fails here with its own traceback
    # instead of as a BrokenPipeError from a subprocess worker.
    probe.reset(seed=int(config["seed"]))
    env = make_vec(config)
    try:
        model = build_model(config, env, probe)
        probe.close()
        model.set_logger(configure(str(run_dir / "logs"), list(config["train"]["log_formats"])))
        callbacks: list[Any] = [EpisodeMetricsCallback()]
        if progress:
            callbacks.append(ProgressCallback(int(config["algo"]["total_timesteps"])))
        freq = int(config["train"]["checkpoint_freq"])
        if freq > 0:
            callbacks.append(
                CheckpointCallback(
                    save_freq=max(freq // env.num_envs, 1),
                    save_path=str(run_dir / "checkpoints"),
                    name_prefix="model",
                )
            )
        model.learn(
            total_timesteps=int(config["algo"]["total_timesteps"]),
            callback=CallbackList(callbacks),
            log_interval=int(config["train"]["log_interval"]),
        )
        model.save(run_dir / "model.zip")
    finally:
        env.close()
    if progress:
        print(f"  saved {run_dir / 'model.zip'}; evaluate: python -m agents.evaluate {run_dir}",
              flush=True)
    return run_dir


def load_model(run_dir: str | Path, device: str = "cpu") -> BaseAlgorithm:
    """The final `model.zip` of a run directory, with the algorithm named in its config."""
    run_dir = Path(run_dir)
    config = load_config(run_dir / "config.yaml")
    return ALGORITHMS[config["algo"]["name"]].load(run_dir / "model.zip", device=device)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m agents.train", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", help="YAML run config: a file, or a shipped config's name")
    parser.add_argument("--list-configs", action="store_true", help="list the shipped configs")
    parser.add_argument("--quiet", action="store_true",
                        help="no progress output; print the run directory only")
    parser.add_argument("overrides", nargs="*", help="key.sub=value overrides")
    args = parser.parse_args(argv)
    if args.list_configs:
        print("\n".join(shipped_configs()))
        return 0
    if args.config is None:
        parser.error("--config is required (a YAML file or one of: "
                     f"{', '.join(shipped_configs())})")
    try:
        config = load_config(args.config, args.overrides)
    except (FileNotFoundError, ValueError) as exc:
        parser.error(str(exc))
    run_dir = train(config, progress=not args.quiet)
    print(run_dir)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
