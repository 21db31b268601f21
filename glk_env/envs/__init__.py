"""Gymnasium envs of glk_env; importing this module registers `glk_env/CitySimReplay-v0`.

The entry point is a string, so registering imports neither the env nor pygame.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

__all__ = ["REPLAY_ENV_ID", "CitySimReplayEnv"]

REPLAY_ENV_ID = "glk_env/CitySimReplay-v0"

if REPLAY_ENV_ID not in gym.registry:
    gym.register(id=REPLAY_ENV_ID, entry_point="glk_env.envs.replay:CitySimReplayEnv")


def __getattr__(name: str) -> Any:
    if name == "CitySimReplayEnv":
        from glk_env.envs.replay import CitySimReplayEnv

        return CitySimReplayEnv
    raise AttributeError(f"module 'glk_env.envs' has no attribute {name!r}")
