"""The replay env's reward, highway-env style: named terms in [0, 1], weighted by the config.

Terms (`info["rewards"]`):
- `high_speed_reward`: the forward speed `v cos(h - h_route)` (the ego's speed times the cosine
  of the angle between its heading and its logged route) mapped linearly from
  `reward_speed_range = [lo, hi]` m/s to [0, 1], clipped;
- `progress_reward`: arc length gained along the logged route this step over
  `hi * dt` (the distance at the top of the band), clipped to [0, 1];
- `collision_reward`: 1 on a collision; `offroad_reward`: 1 off the road;
- `on_road_reward`: 1 on the road (reported, not weighted: highway-env reports it too).

The reward is `sum_k w_k r_k` over `REWARD_TERMS` with the config's weights `w_k`; with
`normalize_reward` it is mapped linearly from `[sum of negative w, sum of positive w]` to
[0, 1] as highway-env does.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from glk_env.envs.config import REWARD_TERMS
from glk_env.envs.ego import EgoState

__all__ = ["reward_terms", "weighted_reward"]


def reward_terms(
    ego: EgoState, route_heading: float, progress_m: float, crashed: bool, on_road: bool,
    speed_range: tuple[float, float], dt: float,
) -> dict[str, float]:
    """The terms above, each a float in [0, 1]: `route_heading` rad, `progress_m` m gained
    along the route in this step of `dt` s, `speed_range` (lo, hi) m/s."""
    lo, hi = speed_range
    forward = ego.speed * math.cos(ego.heading - route_heading)
    return {
        "collision_reward": float(crashed),
        "offroad_reward": float(not on_road),
        "high_speed_reward": min(max((forward - lo) / (hi - lo), 0.0), 1.0),
        "progress_reward": min(max(progress_m / (hi * dt), 0.0), 1.0),
        "on_road_reward": float(on_road),
    }


def weighted_reward(rewards: Mapping[str, float], config: Mapping[str, Any]) -> float:
    """`sum_k config[k] * rewards[k]` over `REWARD_TERMS`, mapped to [0, 1] when
    `config["normalize_reward"]` (left as it is when every weight is 0)."""
    reward = sum(float(config[name]) * rewards[name] for name in REWARD_TERMS)
    if config["normalize_reward"]:
        lo = sum(min(float(config[n]), 0.0) for n in REWARD_TERMS)
        hi = sum(max(float(config[n]), 0.0) for n in REWARD_TERMS)
        if hi > lo:
            reward = (reward - lo) / (hi - lo)
    return float(reward)
