"""Run configurations: a YAML file merged onto `DEFAULTS`, plus dotted command-line overrides.

A configuration is a nested dict. Every key must exist in `DEFAULTS`, except below the "open"
sections listed in `OPEN_SECTIONS` (`env.config`, passed to the env; `algo.kwargs`, passed to
the SB3 algorithm), whose keys are checked by their consumers. An unknown key raises a
`ValueError` naming the key and listing the allowed ones.

The configs shipped in `agents/configs/` (package data, so a wheel has them too) can be named
without a path: `load_config("highway_fast_ppo")` (see `shipped_configs()`).

Overrides look like `algo.total_timesteps=2000` or `observation.variant=+glk-cv`; the value
is parsed as YAML (`true`, `3`, `[1.0, 2.0]`, `null`), so types follow YAML's rules.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable, Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

__all__ = [
    "DEFAULTS",
    "OPEN_SECTIONS",
    "apply_overrides",
    "load_config",
    "merge",
    "parse_override",
    "resolve_config_path",
    "save_config",
    "shipped_configs",
]

DEFAULTS: dict[str, Any] = {
    "name": "run",
    "seed": 0,
    "env": {
        "id": "highway-fast-v0",
        # highway-env style config dict, checked against the env's default_config().
        "config": {},
        "n_envs": 2,
        "vec_env": "subproc",  # "subproc" | "dummy"
        # replay env: share of egos held out for evaluation (0: no split), agents.ego_split
        "ego_holdout": 0.0,
    },
    "observation": {
        "variant": "base",  # see agents.envs.VARIANTS
        "vehicles": 5,  # K neighbours whose futures are predicted
        "horizons_s": [1.0, 2.0, 3.0],
        "dict_obs": False,
        "score": [],  # models scored online besides the feature model (info["prediction"])
        # model name -> keyword arguments for glk_env.predictors.make (e.g. min_observations)
        "predictor_params": {},
    },
    "features": {
        "extractor": "pooling",  # "flatten" | "pooling" | "attention"
        "pool": "mean",  # "mean" | "max" (pooling only)
        "hidden": 64,  # per-vehicle encoder width
        "features_dim": 128,
        "heads": 2,  # attention only
    },
    "algo": {
        "name": "ppo",  # "ppo" | "dqn"
        "total_timesteps": 20000,
        "net_arch": [64, 64],
        "device": "cpu",
        "kwargs": {},
    },
    "train": {
        "out_dir": "runs",
        "run_dir": None,  # default: {out_dir}/{name}/{variant}/seed{seed}
        "checkpoint_freq": 10000,  # env steps (all envs together); 0 disables
        "log_formats": ["csv", "tensorboard"],
        "log_interval": 1,  # PPO: rollouts, DQN: episodes, between log dumps
        "verbose": 0,
        # torch intra-op threads of the learner (0: torch's default); the env workers take
        # the other cores, and small MLPs gain nothing from more threads
        "torch_threads": 1,
    },
    "eval": {
        "episodes": 5,
        "seeds": [10000, 10001, 10002],
        # extra env.config entries for evaluation only (e.g. held-out egos of a replay env)
        "env_config": {},
    },
}

OPEN_SECTIONS: frozenset[str] = frozenset(
    {"env.config", "algo.kwargs", "eval.env_config", "observation.predictor_params"}
)


def merge(base: Mapping[str, Any], update: Mapping[str, Any], _path: str = "") -> dict[str, Any]:
    """Deep-merge `update` onto a copy of `base`, refusing keys `base` does not have.

    Sections named in `OPEN_SECTIONS` take any keys (they are replaced key by key).

    Raises:
        ValueError: naming the dotted key and the allowed keys at that level.
    """
    out = copy.deepcopy(dict(base))
    for key, value in update.items():
        path = f"{_path}{key}"
        if _path.rstrip(".") in OPEN_SECTIONS:
            out[key] = copy.deepcopy(value)
            continue
        if key not in out:
            allowed = ", ".join(sorted(map(str, out)))
            raise ValueError(f"unknown config key {path!r}; allowed here: {allowed}")
        current = out[key]
        if isinstance(current, dict):
            if not isinstance(value, Mapping):
                raise ValueError(
                    f"config key {path!r} is a section, got {value!r}; "
                    f"set its keys as {path}.KEY=VALUE"
                )
            out[key] = merge(current, value, f"{path}.")
        elif isinstance(value, Mapping):
            raise ValueError(f"config key {path!r} is a value, not a section; got {value!r}")
        else:
            out[key] = copy.deepcopy(value)
    return out


def parse_override(text: str) -> dict[str, Any]:
    """`"a.b.c=1"` -> `{"a": {"b": {"c": 1}}}`; the value is parsed as YAML.

    Raises:
        ValueError: when `text` has no `=` or an empty key.
    """
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key or any(not part for part in key.split(".")):
        raise ValueError(f"override {text!r} must look like key.sub=value")
    value: Any = yaml.safe_load(raw) if raw.strip() else None
    nested: dict[str, Any] = {}
    node = nested
    parts = key.split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value
    return nested


def apply_overrides(config: Mapping[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """Apply `key.sub=value` overrides in order (later ones win); unknown keys raise."""
    out = dict(config)
    for text in overrides:
        out = merge(out, parse_override(text))
    return out


def _shipped_dir() -> Path:
    return Path(str(resources.files("agents") / "configs"))


def shipped_configs() -> list[str]:
    """Names of the run configs shipped with the package (`agents/configs/<name>.yaml`)."""
    return sorted(p.stem for p in _shipped_dir().glob("*.yaml"))


def resolve_config_path(path: str | Path) -> Path:
    """`path` when it is a file, else the shipped config of that name (`highway_fast_ppo`
    or `highway_fast_ppo.yaml`).

    Raises:
        FileNotFoundError: naming `path` and listing the shipped configs.
    """
    path = Path(path)
    if path.is_file():
        return path
    shipped = _shipped_dir() / (path.name if path.suffix == ".yaml" else f"{path.name}.yaml")
    if path.parent == Path(".") and shipped.is_file():
        return shipped
    raise FileNotFoundError(
        f"config {str(path)!r}: no such file, nor a shipped config; shipped: "
        f"{', '.join(shipped_configs())}"
    )


def load_config(path: str | Path | None = None, overrides: Iterable[str] = ()) -> dict[str, Any]:
    """`DEFAULTS`, then the YAML file at `path` (if any; a file, or the name of a shipped
    config, see `resolve_config_path`), then `overrides`.

    Raises:
        ValueError: on an unknown key (file or override) or a file that is not a mapping.
        FileNotFoundError: when `path` is neither a file nor a shipped config.
    """
    config = copy.deepcopy(DEFAULTS)
    if path is not None:
        path = resolve_config_path(path)
        with path.open() as fh:
            data = yaml.safe_load(fh) or {}
        if not isinstance(data, Mapping):
            kind = type(data).__name__
            raise ValueError(f"{path}: a config file must hold a mapping, got {kind}")
        try:
            config = merge(config, data)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None
    return apply_overrides(config, overrides)


def save_config(config: Mapping[str, Any], path: str | Path) -> None:
    """Write `config` as YAML (keys in their given order)."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with Path(path).open("w") as fh:
        yaml.safe_dump(_plain(config), fh, sort_keys=False)


def _plain(value: Any) -> Any:
    """Tuples and numpy scalars -> YAML-safe Python values."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, "item") and callable(value.item):
        return value.item()
    return value
