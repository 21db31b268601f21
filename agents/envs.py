"""Env factory: env id + observation variant -> (wrapped, optionally vectorised) gymnasium env.

Observation variants (`VARIANTS`, the one place where a variant name becomes wrapper
arguments):

- `base`: the env's own observation (highway-env `Kinematics`).
- `+cv`, `+glk-cv`, `+glk-idm`: the base observation plus the predicted futures of the observed
  vehicles by that model, through `glk_env.wrappers.PredictionWrapper` (flat Box by default,
  a Dict with `observation.dict_obs: true`).
- `+oracle`, `+shuffled`: the controls of `agents.controls`, in the feature layout of
  `+glk-cv`: the true future (what the information is worth at most), and the `+glk-cv`
  predictions permuted among the other vehicles (does the policy use them at all).

`env.config` is checked against the env's `default_config()` (top-level keys), so a typo fails
loudly instead of being ignored by highway-env.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

from agents.controls import ORACLE, ShuffledPredictions
from agents.features import ObsLayout, numel
from glk_env.sim import highway_env as hw

__all__ = [
    "SHUFFLED",
    "VARIANTS",
    "make_env",
    "make_vec",
    "obs_layout",
    "prediction_kwargs",
]

# variant name -> registry name of the feature model (None: no prediction features)
VARIANTS: dict[str, str | None] = {
    "base": None,
    "+cv": "cv",
    "+glk-cv": "glk-cv",
    "+glk-idm": "glk-idm",
    "+oracle": "oracle",
    "+shuffled": "glk-cv",
}
SHUFFLED: frozenset[str] = frozenset({"+shuffled"})
"""Variants whose prediction rows are permuted among the other vehicles (`ShuffledPredictions`)."""


def _register_envs() -> None:
    """Import highway_env and glk_env so their ids (e.g. `glk_env/CitySimReplay-v0`) exist."""
    import highway_env  # noqa: F401

    try:
        import glk_env.envs
    except ImportError:  # the replay env is optional for highway-env runs
        import glk_env  # noqa: F401


def _numbers(key: str, value: Any) -> tuple[float, ...]:
    """A number or a list of numbers as a tuple; ValueError naming `key` otherwise."""
    items = [value] if isinstance(value, (int, float)) and not isinstance(value, bool) else value
    try:
        return tuple(float(v) for v in items)
    except (TypeError, ValueError):
        raise ValueError(f"{key} must be a number or a list of numbers, got {value!r}") from None


def _names(key: str, value: Any) -> tuple[str, ...]:
    """A name or a list of names as a tuple (a bare string is one name, not its letters)."""
    if isinstance(value, str):
        return (value,)
    if value is None:
        return ()
    if not all(isinstance(v, str) for v in value):
        raise ValueError(f"{key} must be a model name or a list of them, got {value!r}")
    return tuple(value)


def _flag(key: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise ValueError(f"{key} must be true or false, got {value!r}")
    return value


def prediction_kwargs(observation: Mapping[str, Any],
                      score_online: bool = True) -> dict[str, Any] | None:
    """`PredictionWrapper` keyword arguments of an `observation` config section, or None.

    Args:
        observation: the `observation` config section.
        score_online: score `observation.score` and the feature model online
            (`info["prediction"]`); False gives `score=()`: the same observations without the
            scorer's cost, for training envs (online errors are reported by evaluation).

    Raises:
        ValueError: on an unknown variant (listing the known ones).
    """
    variant = observation["variant"]
    if variant not in VARIANTS:
        raise ValueError(
            f"observation.variant: unknown variant {variant!r}; known: {', '.join(VARIANTS)}"
        )
    model = VARIANTS[variant]
    if model is None:
        return None
    # the feature model is scored too: its online error is the one the policy lives with
    # (not the oracle's: a second look-ahead per step for a number that says little)
    scored = (*_names("observation.score", observation["score"]), model)
    if not score_online:
        scored = ()
    return {
        "predictor": model,
        "horizons_s": _numbers("observation.horizons_s", observation["horizons_s"]),
        "vehicles": int(observation["vehicles"]),
        "score": tuple(n for n in dict.fromkeys(scored) if n != ORACLE),
        "dict_obs": _flag("observation.dict_obs", observation["dict_obs"]),
        "predictor_params": {k: dict(v) for k, v in observation["predictor_params"].items()},
    }


def _check_env_config(env_id: str, env_config: Mapping[str, Any]) -> None:
    if not env_config:
        return
    probe = gym.make(env_id)
    try:
        default = getattr(probe.unwrapped, "default_config", None)
        if not callable(default):
            raise ValueError(f"env.config given, but {env_id} has no default_config()")
        known = set(default())
    finally:
        probe.close()
    unknown = sorted(set(env_config) - known)
    if unknown:
        raise ValueError(
            f"env.config: unknown key(s) {unknown} for {env_id}; known: {', '.join(sorted(known))}"
        )


def make_env(
    env_id: str,
    env_config: Mapping[str, Any] | None = None,
    observation: Mapping[str, Any] | None = None,
    render_mode: str | None = None,
    ego_holdout: float = 0.0,
    role: str = "train",
    score_online: bool = True,
) -> gym.Env:
    """One env: `gym.make(env_id, config=env_config)`, wrapped for the observation variant.

    Args:
        env_id: a registered id (`highway-fast-v0`, `glk_env/CitySimReplay-v0`, ...).
        env_config: highway-env style config (top-level keys checked).
        observation: the `observation` config section (`variant`, `vehicles`, `horizons_s`,
            `dict_obs`, `score`); None means `base`.
        render_mode: passed to `gym.make`.
        ego_holdout: replay env only: share of egos held out for evaluation (0: no split).
        role: with `ego_holdout`, "train" or "eval" egos (`agents.ego_split`).
        score_online: score predictors online (`prediction_kwargs`); training envs do not
            (the scorer cost about half of a wrapped replay step, and training never reads it).
    """
    _register_envs()
    env_config = dict(env_config or {})
    _check_env_config(env_id, env_config)
    kwargs: dict[str, Any] = {"render_mode": render_mode}
    if env_config:
        kwargs["config"] = env_config
    env = gym.make(env_id, **kwargs)
    if ego_holdout:
        from agents.ego_split import EgoSplitWrapper

        env = EgoSplitWrapper(env, float(ego_holdout), role)
    pred = (prediction_kwargs(observation, score_online) if observation is not None
            else None)
    if pred is not None:
        from glk_env.wrappers.prediction import PredictionWrapper

        if pred["predictor"] == ORACLE:  # it looks ahead on a copy of this very env
            pred["predictor_params"][ORACLE] = {"env": env}
        env = PredictionWrapper(env, **pred)
        if observation is not None and observation["variant"] in SHUFFLED:
            env = ShuffledPredictions(env)
    return env


_SEED_DOMAIN = 0x676C6B  # "glk": the training envs' own seed stream


def make_vec(
    config: Mapping[str, Any],
    n_envs: int | None = None,
    seed: int | None = None,
    vec_env: str | None = None,
    env_config_extra: Mapping[str, Any] | None = None,
) -> VecEnv:
    """The vectorised env of a run config (SB3 `make_vec_env`, `Monitor`-wrapped).

    Args:
        config: a full run config (see `agents.config.DEFAULTS`).
        n_envs: default `config["env"]["n_envs"]`.
        seed: the run's seed, default `config["seed"]`. Env i is seeded with `base + i`,
            `base` a 31-bit number drawn from `numpy.random.SeedSequence(seed)`: runs with
            seeds s and s + 1 share no env seed (with `seed + i`, env 1 of run s was env 0 of
            run s + 1, so "independent" training seeds replayed each other's episodes).
        vec_env: "subproc" or "dummy"; default `config["env"]["vec_env"]` ("dummy" when n_envs
            is 1, where a subprocess buys nothing).
        env_config_extra: entries added to `env.config` (e.g. evaluation-only settings).
    """
    env_cfg = config["env"]
    n = int(env_cfg["n_envs"] if n_envs is None else n_envs)
    if n < 1:
        raise ValueError(f"env.n_envs must be >= 1, got {n}")
    kind = env_cfg["vec_env"] if vec_env is None else vec_env
    if kind not in ("subproc", "dummy"):
        raise ValueError(f"env.vec_env must be 'subproc' or 'dummy', got {kind!r}")
    cls = SubprocVecEnv if kind == "subproc" and n > 1 else DummyVecEnv
    env_config = {**env_cfg["config"], **(env_config_extra or {})}
    factory = functools.partial(
        make_env,
        env_cfg["id"],
        env_config,
        dict(config["observation"]),
        ego_holdout=float(env_cfg["ego_holdout"]),
        role="train",
        score_online=False,  # training never reads the online scores; evaluation reports them
    )
    return make_vec_env(
        factory,
        n_envs=n,
        seed=env_seed_base(int(config["seed"] if seed is None else seed)),
        vec_env_cls=cls,
    )


def env_seed_base(seed: int) -> int:
    """The first training-env seed of a run seeded `seed` (see `make_vec`)."""
    state = np.random.SeedSequence([int(seed), _SEED_DOMAIN]).generate_state(1)[0]
    return int(state) >> 1  # 31 bits, and room for + i


def obs_layout(env: gym.Env) -> ObsLayout:
    """The `ObsLayout` of a `make_env` env (for `agents.features.VehicleSetExtractor`).

    Base rows `[V, F0]` come from the base observation space (a 1-D base space is read as
    one row); prediction rows `[K, H * F]` from the wrapper's prediction space. The presence
    column is found by name in the Kinematics `features` list.
    """
    space = env.observation_space
    dict_obs = isinstance(space, gym.spaces.Dict)
    wrapper = _find_prediction_wrapper(env)
    if wrapper is not None:
        base_space = wrapper.env.observation_space
        k = int(wrapper.vehicles)
        if isinstance(space, gym.spaces.Dict):
            p = numel(space["predictions"]) // k  # [K, H, F] -> H * F
        else:
            p = (numel(space) - numel(base_space)) // k
    else:
        base_space = space["observation"] if isinstance(space, gym.spaces.Dict) else space
        k, p = 0, 0
    shape: tuple[int, ...] = base_space.shape or ()
    v, f0 = (int(shape[0]), int(np.prod(shape[1:]))) if len(shape) > 1 else (1, numel(base_space))
    features = hw.observation_features(env)
    presence = features.index("presence") if features and "presence" in features else None
    return ObsLayout(
        vehicles=v,
        base_features=f0,
        pred_vehicles=k,
        pred_features=p,
        base_presence=presence,
        pred_presence=0,
        aligned=k <= v,
        dict_obs=dict_obs,
    )


def _find_prediction_wrapper(env: gym.Env) -> Any | None:
    node: Any = env
    while isinstance(node, gym.Wrapper):
        if type(node).__name__ == "PredictionWrapper":
            return node
        node = node.env
    return None
