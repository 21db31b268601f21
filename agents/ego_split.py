"""Held-out egos for the replay env: training and evaluation drive different logged agents.

`held_out(ids, fraction)` marks a fixed, seed-independent fraction of agent ids as evaluation
egos (a multiplicative hash of the id, so the split does not depend on the order of the
recording or on the set of other agents). `EgoSplitWrapper` then draws each episode's ego
among the eligible agents (at least `min_ego_track_s` of track) of its `role`.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["EgoSplitWrapper", "held_out"]

_KNUTH = np.uint64(2654435761)  # Knuth's multiplicative hash constant (2^32 / golden ratio)


def held_out(ids: np.ndarray, fraction: float) -> np.ndarray:
    """`[N]` bool, True for the ids reserved for evaluation (about `fraction` of them)."""
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"ego_holdout must be in [0, 1), got {fraction!r}")
    h = (np.asarray(ids, dtype=np.int64).astype(np.uint64) * _KNUTH) % np.uint64(2**32)
    return h.astype(np.float64) / 2.0**32 < fraction


class EgoSplitWrapper(gym.Wrapper):
    """Draws the ego of every episode among the train or the held-out agents of a replay env.

    Args:
        env: a `glk_env/CitySimReplay-v0` env (its `unwrapped` has `recording` and a `config`
            with `ego` and `min_ego_track_s`).
        fraction: share of agent ids held out for evaluation, in (0, 1).
        role: "train" (draw among the others) or "eval" (draw among the held-out ones).

    The draw uses its own generator, reseeded whenever `reset` gets a seed, so a seed gives
    the same ego (and, through the env, the same episode).
    """

    def __init__(self, env: gym.Env, fraction: float, role: str = "train") -> None:
        super().__init__(env)
        if role not in ("train", "eval"):
            raise ValueError(f"role must be 'train' or 'eval', got {role!r}")
        if not 0.0 < fraction < 1.0:
            raise ValueError(f"ego_holdout must be in (0, 1) for a split, got {fraction!r}")
        base = env.unwrapped
        if not (hasattr(base, "config") and "ego" in base.config):
            raise ValueError(
                "env.ego_holdout needs a replay env with a config['ego'], "
                f"got {type(base).__name__}"
            )
        self.fraction = float(fraction)
        self.role = role
        self._pool: np.ndarray | None = None
        self._rng = np.random.default_rng()

    def _egos(self) -> np.ndarray:
        base: Any = self.env.unwrapped
        rec = getattr(base, "recording", None)
        if rec is None:
            raise ValueError("the replay env has no recording yet")
        ids = np.asarray(rec.agent_ids)
        track = rec.last_time(ids) - rec.first_time(ids)
        ids = ids[track >= float(base.config["min_ego_track_s"]) - 1e-9]
        mask = held_out(ids, self.fraction)
        pool = ids[mask] if self.role == "eval" else ids[~mask]
        if pool.size == 0:
            raise ValueError(
                f"no {self.role} ego left with ego_holdout={self.fraction} among {ids.size} "
                f"eligible agents of {getattr(rec, 'name', 'the recording')}"
            )
        return pool

    @property
    def egos(self) -> np.ndarray:
        """`[E]` agent ids this wrapper draws from."""
        if self._pool is None:
            self._pool = self._egos()
        return self._pool

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        ego = int(self.egos[self._rng.integers(self.egos.size)])
        # Set in place: `configure` would mark the env dirty and reload the recording at every
        # reset; the id is one of the recording's eligible agents, so it passes validation.
        base: Any = self.env.unwrapped
        base.config["ego"] = ego
        return self.env.reset(seed=seed, options=options)
