"""The two controls of the RL comparison: what the information is worth, and whether it is used.

- `+oracle` (`FutureOracle`): instead of a model's prediction, the future that really follows,
  at the same horizons and in the same feature layout as `+glk-cv` (its std features are 0).
  It is made by stepping a copy of the env forward with the ego holding one action (IDLE for
  meta-actions, zeros for continuous ones), so the surrounding traffic moves exactly as the
  simulator (or the log, for replayed cars that do not react) makes it move, given that ego
  behaviour. The policy's own later actions may change reactive traffic, so for reactive
  agents it is the true future *under the held action*: an upper bound on what a predictor
  that does not know the ego's plan can give.
- `+shuffled` (`ShuffledPredictions`): the `+glk-cv` features with the rows of the present
  non-ego slots permuted among themselves every step (a seeded permutation). Each vehicle
  carries another vehicle's predicted future; a policy that gains from `+glk-cv` but not from
  `+shuffled` uses the pairing of a vehicle with its own future.
"""

from __future__ import annotations

import copy
from typing import Any

import gymnasium as gym
import numpy as np

from glk_env.predictors.base import Prediction, Predictor, available, register, time_grid
from glk_env.scene import Scene
from glk_env.sim import highway_env as hw

__all__ = ["ORACLE", "FutureOracle", "ShuffledPredictions", "hold_action"]

ORACLE = "oracle"
"""Registry name of `FutureOracle` (registered when this module is imported)."""


def hold_action(env: gym.Env) -> Any:
    """The action the ego holds while the oracle looks ahead: IDLE for highway-env's
    `DiscreteMetaAction`, the middle of a Discrete space otherwise, zeros for a Box."""
    idle = hw.idle_action(env)
    if idle is not None:
        return idle
    space = env.action_space
    if isinstance(space, gym.spaces.Discrete):
        return int(space.start + space.n // 2)
    if isinstance(space, gym.spaces.Box):
        return np.zeros(space.shape, dtype=space.dtype)
    raise ValueError(f"FutureOracle: no hold action for the action space {space}")


def _shared_memo(base: Any) -> dict[int, Any]:
    """deepcopy memo entries for the parts of an env that a look-ahead never changes (the
    recording, lane maps, the road network): shared, not copied, which makes a copy cheap."""
    memo: dict[int, Any] = {}
    for name in ("recording", "lanes"):
        value = getattr(base, name, None)
        if value is not None:
            memo[id(value)] = value
    for part in hw.static_parts(base):  # highway-env's road network
        memo[id(part)] = part
    return memo


class FutureOracle(Predictor):
    """The true future of the scene's agents from a look-ahead copy of `env` (see the module
    docstring). `predict` returns one mode per agent: positions at `time_grid(horizon_s, dt)`,
    linear in time between env steps, velocity by finite differences, zero covariance.

    An agent that leaves the copy's road (or whose log ends) keeps its last position.

    Args:
        env: the env whose scene is predicted (its `unwrapped` is copied, never stepped).
        action: the held ego action; default `hold_action(env)`.
    """

    probabilistic = True  # std features (all 0): the feature layout of +glk-cv

    def __init__(self, env: gym.Env, action: Any = None) -> None:
        if not isinstance(env, gym.Env):
            raise ValueError(f"FutureOracle: env must be a gymnasium Env, got {type(env)!r}")
        self.env = env
        self.action = hold_action(env) if action is None else action

    def predict(self, scene: Scene, horizon_s: float, dt: float) -> Prediction:
        times = time_grid(horizon_s, dt)
        base: Any = self.env.unwrapped
        frequency = float(base.config["policy_frequency"])
        steps = int(np.ceil(horizon_s * frequency - 1e-9))
        track = self._look_ahead(base, scene, steps)  # [N, S + 1, 2], step k at k / f
        at = times * frequency  # fractional env steps
        lo = np.minimum(np.floor(at + 1e-9).astype(np.int64), steps - 1)
        w = (at - lo)[None, :, None]
        xy = track[:, lo] * (1.0 - w) + track[:, lo + 1] * w  # linear between env steps
        n = scene.num_agents
        prev = np.concatenate([scene.position[:, None, :], xy[:, :-1]], axis=1)
        mean = np.zeros((n, 1, times.size, 4))
        mean[:, 0, :, :2] = xy
        mean[:, 0, :, 2:] = (xy - prev) / dt
        return Prediction(
            ids=scene.ids, times=times, mean=mean, cov=np.zeros((n, 1, times.size, 4, 4)),
            prob=np.ones((n, 1)), valid=scene.valid[:, None].copy(),
            lane=np.full((n, 1), -1, np.int64), model=self.name or ORACLE,
        )

    def _look_ahead(self, base: Any, scene: Scene, steps: int) -> np.ndarray:
        """`[N, steps + 1, 2]` m: the scene's positions now and after each held step."""
        memo = _shared_memo(base)
        sim = copy.deepcopy(base, memo)
        track = np.repeat(scene.position[:, None, :], steps + 1, axis=1)
        where = _locator(base, sim, memo, scene)
        for k in range(1, steps + 1):
            _, _, terminated, _, _ = sim.step(self.action)
            found, xy = where()
            track[found, k:] = xy[found][:, None, :]
            if terminated:  # the ego crashed in the copy: the others keep their last places
                break
        return track


def _locator(base: Any, sim: Any, memo: dict[int, Any], scene: Scene) -> Any:
    """A function giving `(found [N], xy [N, 2])` of the scene's agents in the copy `sim`."""
    if callable(getattr(sim, "glk_scene", None)):  # the replay env: agents by their ids
        def by_id() -> tuple[np.ndarray, np.ndarray]:
            now = sim.glk_scene()
            index = {int(a): i for i, a in enumerate(now.ids.tolist()) if now.valid[i]}
            rows = np.array([index.get(int(a), -1) for a in scene.ids.tolist()], np.int64)
            found = rows >= 0
            xy = np.zeros((rows.size, 2))
            xy[found] = now.position[rows[found]]
            return found, xy
        return by_id
    # highway-env: the scene's positions are its vehicles' positions, exactly
    vehicles = hw.road_vehicles(base)
    at = {(x, y): v for (x, y), v in zip(hw.positions(vehicles).tolist(), vehicles, strict=True)}
    copies = []
    for i, p in enumerate(scene.position):
        vehicle = at.get((float(p[0]), float(p[1])))
        if vehicle is None:
            raise ValueError(f"FutureOracle: scene agent {int(scene.ids[i])} at {p.tolist()} "
                             "is no vehicle of the env's road")
        copies.append(memo[id(vehicle)])

    def by_object() -> tuple[np.ndarray, np.ndarray]:
        on_road = hw.road_vehicle_ids(sim)
        found = np.array([id(v) in on_road for v in copies], dtype=bool)
        xy = hw.positions(copies)
        return found, xy
    return by_object


class ShuffledPredictions(gym.ObservationWrapper):
    """Permutes the prediction rows of the present non-ego slots among themselves (`+shuffled`).

    Wraps a `PredictionWrapper` env (flat or Dict observations). The permutation is drawn
    every step from a generator seeded at `reset(seed=...)`; slot 0 (the ego) and empty slots
    keep their rows, so the presence pattern is unchanged.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        wrapper = _prediction_wrapper(env)
        self._k = int(wrapper.vehicles)
        self._h = int(np.asarray(wrapper.horizons_s).size)
        self._f = int(wrapper._n_feat)
        self._dict = bool(wrapper.dict_obs)
        base_space = wrapper.env.observation_space
        self._start = 0 if self._dict else int(np.prod(base_space.shape))
        self._rng = np.random.default_rng()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._rng = np.random.default_rng([int(seed), 0x5EED])
        return super().reset(seed=seed, options=options)

    def observation(self, observation: Any) -> Any:
        if self._dict:
            out = dict(observation)
            out["predictions"] = self.shuffle(np.asarray(observation["predictions"]))
            return out
        flat = np.array(observation, copy=True)
        size = self._k * self._h * self._f
        block = flat[self._start : self._start + size].reshape(self._k, self._h, self._f)
        flat[self._start : self._start + size] = self.shuffle(block).ravel()
        return flat

    def shuffle(self, features: np.ndarray) -> np.ndarray:
        """`[K, H, F]` features with the rows of present slots 1..K-1 permuted."""
        out = np.array(features, copy=True)
        present = np.flatnonzero(features[1:, 0, 0] > 0) + 1
        if present.size > 1:
            out[present] = features[self._rng.permutation(present)]
        return out


def _prediction_wrapper(env: gym.Env) -> Any:
    node: Any = env
    while isinstance(node, gym.Wrapper):
        if type(node).__name__ == "PredictionWrapper":
            return node
        node = node.env
    raise ValueError("ShuffledPredictions must wrap a PredictionWrapper env")


if ORACLE not in available():
    register(ORACLE)(FutureOracle)
