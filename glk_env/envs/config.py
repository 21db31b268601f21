"""The replay env's configuration: its defaults (in one place) and their validation.

highway-env's face: a plain `config` dict, `default_config()` and `configure(update)`. Unlike
highway-env's `config.update`, an update is checked whole before it is applied: an unknown key
raises a ValueError listing the valid ones, a bad value one naming the key and the value.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from glk_env.envs.actions import make_action_type
from glk_env.envs.observation import KinematicsObservation
from glk_env.predictors.params import check_flag

__all__ = ["REWARD_TERMS", "default_config", "merged_config", "validate_config"]

# the reward terms weighted by the config keys of the same names (`glk_env.envs.reward`)
REWARD_TERMS = ("collision_reward", "offroad_reward", "high_speed_reward", "progress_reward")


def default_config() -> dict[str, Any]:
    """The default configuration (a fresh dict; the module docstring of
    `glk_env.envs.replay` says what each key does)."""
    return {
        "recording": None,
        "lanes": None,
        "fps": None,
        "ego": "random",
        "start": "random",
        "duration": 20.0,
        "policy_frequency": 10,
        "simulation_frequency": None,
        "observation": {"type": "Kinematics"},
        "action": {"type": "LogReplay"},
        "reactive": False,
        # Urban defaults, in the spirit of highway-env's intersection-v0 (collision -5,
        # a narrow speed band): with a -1 crash and a 10-20 m/s band, PPO learned to race
        # through the junction at 22 m/s and crash in half its episodes (rl_compare trials).
        "collision_reward": -5.0,
        "offroad_reward": -5.0,
        "high_speed_reward": 0.4,
        "progress_reward": 0.1,
        "reward_speed_range": [5.0, 12.0],
        # Off by default, unlike highway-env: mapping [sum of penalties, sum of bonuses] to
        # [0, 1] pays a standing car most of a moving one's reward every step, and in slow
        # urban traffic PPO learned to stop (rl_compare trials). Unnormalised, a stopped car
        # earns 0 and a moving one up to 0.5 per step.
        "normalize_reward": False,
        "offroad_terminal": True,
        "collision_terminal": None,
        "min_ego_track_s": 5.0,
        "history_s": 1.0,
        "seed": None,
        "screen_width": 600,
        "screen_height": 600,
        "scaling": 5.0,
    }


def merged_config(
    current: Mapping[str, Any], update: Mapping[str, Any], valid: Mapping[str, Any]
) -> dict[str, Any]:
    """`{**current, **update}`, validated; ValueError on a non-dict `update`, on keys not in
    `valid` (the defaults, listed in the message) and on bad values (`validate_config`)."""
    if not isinstance(update, Mapping):
        raise ValueError(f"config must be a dict, got {type(update).__name__}")
    unknown = sorted(set(update) - set(valid))
    if unknown:
        raise ValueError(f"unknown config keys {unknown}; valid keys: {sorted(valid)}")
    new = {**current, **update}
    validate_config(new)
    return new


def validate_config(cfg: Mapping[str, Any]) -> None:
    """ValueError naming the first bad key of a whole config and its value (keys checked
    in this order: times, screen, frequencies, episode choices, rewards, observation,
    action)."""
    _check_times_and_screen(cfg)
    _check_frequencies(cfg)
    _check_episode(cfg)
    _check_rewards(cfg)
    KinematicsObservation.validate_config(cfg["observation"])
    make_action_type(cfg["action"])


_NUMBER_TYPES = (int, float, np.integer, np.floating)


def _is_number(v: object) -> bool:
    return isinstance(v, _NUMBER_TYPES) and not isinstance(v, bool)


def _is_int(v: object) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def _positive(cfg: Mapping[str, Any], key: str, allow_zero: bool = False) -> None:
    v = cfg[key]
    if not _is_number(v) or not np.isfinite(v) or (v < 0 if allow_zero else v <= 0):
        raise ValueError(f"config[{key!r}] must be a number {'>=' if allow_zero else '>'}"
                         f" 0, got {v!r}")


def _check_times_and_screen(cfg: Mapping[str, Any]) -> None:
    """Durations (s), the policy frequency (Hz) and the rendered frame (pixels)."""
    _positive(cfg, "duration")
    _positive(cfg, "policy_frequency")
    _positive(cfg, "min_ego_track_s", allow_zero=True)
    _positive(cfg, "history_s", allow_zero=True)
    _positive(cfg, "scaling")
    for key in ("screen_width", "screen_height"):
        v = cfg[key]
        if not _is_int(v) or v < 16:
            raise ValueError(f"config[{key!r}] must be an int >= 16 pixels, got {v!r}")


def _check_frequencies(cfg: Mapping[str, Any]) -> None:
    """The simulation frequency (a multiple of the policy's) and the recording's fps (Hz)."""
    if cfg["simulation_frequency"] is not None:
        _positive(cfg, "simulation_frequency")
        ratio = cfg["simulation_frequency"] / cfg["policy_frequency"]
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(
                f"config['simulation_frequency'] = {cfg['simulation_frequency']!r} must be an "
                f"integer multiple of config['policy_frequency'] = {cfg['policy_frequency']!r}"
            )
    if cfg["fps"] is not None:
        _positive(cfg, "fps")


def _check_episode(cfg: Mapping[str, Any]) -> None:
    """The ego, the start frame and the other vehicles."""
    ego = cfg["ego"]
    if not (ego == "random" or _is_int(ego)):
        raise ValueError(f"config['ego'] must be 'random' or an agent id (int), got {ego!r}")
    if cfg["start"] not in ("random", "first"):
        raise ValueError(f"config['start'] must be 'random' or 'first', got {cfg['start']!r}")
    if cfg["reactive"] not in (False, None, True, "idm"):
        raise ValueError(
            f"config['reactive'] must be False or 'idm' (True means 'idm'), "
            f"got {cfg['reactive']!r}"
        )


def _check_rewards(cfg: Mapping[str, Any]) -> None:
    """The speed band (m/s), the flags, the seed and the reward weights."""
    rng = cfg["reward_speed_range"]
    band = (
        isinstance(rng, (list, tuple, np.ndarray))
        and len(rng) == 2
        and all(_is_number(v) and np.isfinite(v) for v in rng)
    )
    if not band or not float(rng[0]) < float(rng[1]):
        raise ValueError(f"config['reward_speed_range'] must be [lo, hi] m/s, got {rng!r}")
    for key in ("normalize_reward", "offroad_terminal"):
        check_flag(f"config[{key!r}]", cfg[key])
    if cfg["collision_terminal"] is not None and not isinstance(
        cfg["collision_terminal"], (bool, np.bool_)
    ):
        raise ValueError("config['collision_terminal'] must be True, False or None (the "
                         f"action type's default), got {cfg['collision_terminal']!r}")
    seed = cfg["seed"]
    if seed is not None and (not _is_int(seed) or seed < 0):
        raise ValueError(f"config['seed'] must be None or an int >= 0, got {seed!r}")
    for key in REWARD_TERMS:
        v = cfg[key]
        if not isinstance(v, _NUMBER_TYPES) or not np.isfinite(v):
            raise ValueError(f"config[{key!r}] must be a finite number, got {v!r}")
