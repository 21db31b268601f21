"""`PredictionWrapper`: predicted futures of the observed vehicles as observation features,
and online scoring of several predictors, for highway-env and envs that mirror it.

Scene source (pluggable): when `env.unwrapped` has `glk_scene()` (the replay env), the scene
comes from there and the observed vehicles from `glk_observed_ids()` (agent ids in observation
order, ego first); otherwise a `HighwaySceneAdapter` builds the scene from highway-env's road.

Feature layout, per observed slot k and horizon h: `[presence, x, y]` (+ `[std_x, std_y]` when
`include_std`), zeros for empty slots.
- Slots: the vehicles of highway-env's `Kinematics` observation, same order (ego first, then
  `road.close_objects_to(ego, PERCEPTION_DISTANCE, count, see_behind, sort=order=="sorted",
  vehicles_only=not include_obstacles)`), listed when the observation is made (its `observe`
  records them): envs such as intersection-v0 remove and spawn vehicles after observing. A
  vehicle removed after the observation is an empty slot. With `order="shuffled"` the
  permutation applied by highway-env is recovered by matching the observation's rows to the
  unshuffled list on the presence/x/y/vx/vy features (`linear_sum_assignment`), so
  `order="shuffled"` needs `x` and `y` among the features (a ValueError otherwise). Static
  road objects in the list (obstacles) are predicted to stay put with zero std. For any other
  observation type the slots are the ego and its K-1 nearest vehicles within
  `PERCEPTION_DISTANCE`.
- x, y: the predicted position at `h` (the most probable mode), relative to the ego's *current*
  position (every row, the ego's too: its row is its own predicted displacement), or absolute
  when the Kinematics option `absolute` is True. With Kinematics' `normalize`, mapped with its
  `features_range` x/y ranges (read after each reset, as highway-env fills its defaults) to
  [-1, 1] like `utils.lmap`, and clipped when `clip`. Other observation types: ranges
  `+-PERCEPTION_DISTANCE`, normalised and clipped (override with `features_range`).
- std: the square root of the diagonal of the predicted position covariance, scaled by the
  same factor as x/y (no offset), clipped to [0, 1] when x/y are clipped.

Prediction times: every model predicts on its grid `dt, 2 dt, ...` up to the longest horizon
needed (rounded up to a multiple of `dt`); feature horizons that are not on the grid are
interpolated linearly. Scoring: `OnlineScorer` (see `glk_env.wrappers.scoring`); the truth is
seen once per env step (1 / `policy_frequency` s), so a score horizon must span at least one
step, and a reporting horizon between two steps is scored at the step before it (a warning
says so at construction).

The observation space and the settings read from the env (Kinematics options, `duration`,
`policy_frequency`) are fixed at construction. A reset after the env was reconfigured
(`configure()`, `reset(options={"config": ...})`) so that they change raises a ValueError:
wrap the reconfigured env anew. Put the wrapper outermost (outside `TimeLimit` and the like)
so that it sees the end of the episode and reports its summary.

Info (when `score` is not empty):
- `info["prediction"]`, every step: scored model name -> `OnlineScorer.running()`, the running
  online numbers of the episode so far (`ade`, `fde`, `horizon_errors`, `complete`,
  `incomplete`, `pending`). `ade` and `fde` are None until a first prediction is complete,
  i.e. until `score_horizon_s` (3 s by default) has passed after the reset.
- `info["prediction_episode"]` (`EPISODE_INFO_KEY`), at the last step only (terminated or
  truncated): scored model name -> `OnlineScorer.summary()` (adds `miss_rate`, `nll`).
  Its own key, so `info["prediction"]` holds model names only.
"""

from __future__ import annotations

import inspect
import math
import numbers
import warnings
from collections.abc import Mapping, Sequence
from typing import Any, Protocol, cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from glk_env.geometry.map_index import MapIndex
from glk_env.predictors import Prediction, Predictor, available, make, predict_together
from glk_env.scene import Scene
from glk_env.wrappers.scoring import OnlineScorer, interpolate_track

__all__ = ["EPISODE_INFO_KEY", "INFO_KEY", "PredictionWrapper"]

INFO_KEY = "prediction"  # info key of the running online scores, every step
EPISODE_INFO_KEY = "prediction_episode"  # info key of the episode summary, last step only

_STRAIGHT_SPACING_M = 1.0e6  # m, one segment per straight highway-env lane
_DEFAULT_PERCEPTION_M = 200.0  # highway-env's PERCEPTION_DISTANCE = 5 * MAX_SPEED


# Duck-typed parts of the wrapped env, for the type checker (nothing is checked at runtime).
class _SceneSource(Protocol):
    """The scene-source hooks of an env that builds its own scenes (the replay env)."""

    def glk_scene(self) -> Scene: ...

    def glk_observed_ids(self, count: int | None = None) -> np.ndarray: ...


class _SceneAdapter(Protocol):
    """What the wrapper uses of a `HighwaySceneAdapter` (or an `adapter` passed in)."""

    def scene(self, include_ego: bool = True) -> Scene: ...

    def id_of(self, vehicle: Any) -> int: ...


class _Kinematics(Protocol):
    """The parts of highway-env's `KinematicObservation` the wrapper reads."""

    vehicles_count: int
    features: list[str]
    features_range: dict[str, list[float]] | None
    absolute: bool
    normalize: bool
    see_behind: bool
    order: str


class _Road(Protocol):
    """The parts of highway-env's `Road` the wrapper reads."""

    vehicles: list[Any]

    def close_objects_to(self, vehicle: Any, distance: float, count: int | None = None,
                         see_behind: bool = True, sort: bool = True,
                         vehicles_only: bool = False) -> list[Any]: ...  # annotated `object`


class _HighwayEnv(Protocol):
    """The parts of highway-env's `AbstractEnv` (`env.unwrapped`) the wrapper reads."""

    observation_type: _Kinematics
    road: _Road
    PERCEPTION_DISTANCE: float


class _Slots:
    """The observed slots of one step: `rows [K]` scene row or -1 (empty or static object),
    `static [K]` bool, `static_xy [K, 2]` m, `origin [2]` m (the ego's current position)."""

    __slots__ = ("origin", "rows", "static", "static_xy")

    def __init__(self, rows: np.ndarray, static: np.ndarray, static_xy: np.ndarray,
                 origin: np.ndarray) -> None:
        self.rows = rows
        self.static = static
        self.static_xy = static_xy
        self.origin = origin


def _differs(a: Any, b: Any) -> bool:
    if isinstance(a, spaces.Space) or isinstance(b, spaces.Space):
        return not (type(a) is type(b) and a == b)
    return bool(a != b)


def _listing(obs_type: Any, k_slots: int) -> list[Any]:
    """The ego and the objects highway-env's Kinematics observation lists now, as many as
    `max(k_slots, vehicles_count)` (its own call: `close_objects_to` sorted or in road
    order, so the first `vehicles_count` are exactly the observation's rows)."""
    env = obs_type.env
    ego = getattr(obs_type, "observer_vehicle", None) or env.vehicle
    count = max(k_slots, int(obs_type.vehicles_count)) - 1
    if count <= 0:
        return [ego]
    close = env.road.close_objects_to(
        ego,
        env.PERCEPTION_DISTANCE,
        count=count,
        see_behind=obs_type.see_behind,
        sort=obs_type.order == "sorted",
        vehicles_only=not getattr(obs_type, "include_obstacles", True),
    )
    return [ego, *close]


class _ListingObserve:
    """Stands in for a Kinematics observation's `observe`: lists the vehicles first (into
    `obs_type._glk_listed`), then observes. A plain object, not a closure over the wrapper,
    so that copies of the env carry their own."""

    def __init__(self, obs_type: Any, k_slots: int) -> None:
        self.obs_type = obs_type
        self.observe = obs_type.observe  # the bound original
        self.k_slots = k_slots

    def __call__(self) -> Any:
        self.obs_type._glk_listed = _listing(self.obs_type, self.k_slots)
        return self.observe()


class PredictionWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Adds predicted positions of the observed vehicles to the observation, and scores
    predictors online in `info["prediction"]` (the episode summary at the last step in
    `info["prediction_episode"]`; see the module docstring).

    Args:
        env: a highway-env env, or any env whose `unwrapped` has `glk_scene()` and
            `glk_observed_ids()`.
        predictor: registry name of the model whose predictions become features.
        horizons_s: feature horizons, s; sorted, unique, > 0, <= the env's `duration`.
        vehicles: K slots (>= 1); default the Kinematics `vehicles_count` (5 otherwise).
        score: registry names of the models scored online (may be empty).
        dict_obs: observation `{"observation": base, "predictions": [K, H, F]}` instead of
            the flat concatenation `[base.ravel(), predictions.ravel()]` (float32).
        include_std: add the position std features; default True for probabilistic models
            (names starting with "glk", or predictors with `probabilistic = True`).
        dt: the models' time step, s (> 0).
        score_horizon_s: horizon of the scored predictions, s; default `max(horizons_s)`.
        score_every: issue scored predictions every n-th step (>= 1).
        miss_threshold_m: FDE above which a scored prediction is a miss, m.
        predictor_params: optional name -> keyword arguments for `make` (names must be
            registry models; those of models not in use are ignored).
        features_range: x/y ranges `{"x": [lo, hi], "y": [lo, hi]}` (m) for non-Kinematics
            observations.
        adapter: scene source to use instead of the default (an object with
            `scene(include_ego=True) -> Scene` and, for highway-env, `id_of(vehicle) -> int`).
        score_horizons_s: reporting horizons of the scorer, s (sorted, unique, in
            `(0, score_horizon_s]`); default the feature `horizons_s` within the score horizon.
        score_points: `OnlineScorer`'s `points`: "steps" (ADE/NLL over every step) or
            "horizons" (over `score_horizons_s` only: with a 0.5 s grid, glk-bench's ADE).

    Raises:
        ValueError: naming the bad argument (unknown model names list the available ones).
    """

    def __init__(
        self,
        env: gym.Env,
        predictor: str = "glk-cv",
        horizons_s: Sequence[float] = (1.0, 2.0, 3.0),
        vehicles: int | None = None,
        score: Sequence[str] = ("cv", "ls-cv", "glk-cv"),
        dict_obs: bool = False,
        include_std: bool | None = None,
        dt: float = 0.1,
        score_horizon_s: float | None = None,
        score_every: int = 1,
        miss_threshold_m: float = 2.0,
        predictor_params: Mapping[str, Mapping[str, Any]] | None = None,
        features_range: Mapping[str, Sequence[float]] | None = None,
        adapter: Any | None = None,
        score_horizons_s: Sequence[float] | None = None,
        score_points: str = "steps",
    ) -> None:
        if isinstance(horizons_s, numbers.Real):
            horizons_s = (float(horizons_s),)
        if isinstance(score, str):
            score = (score,)
        gym.utils.RecordConstructorArgs.__init__(
            self,
            predictor=predictor,
            horizons_s=tuple(horizons_s),
            vehicles=vehicles,
            score=tuple(score),
            dict_obs=dict_obs,
            include_std=include_std,
            dt=dt,
            score_horizon_s=score_horizon_s,
            score_every=score_every,
            miss_threshold_m=miss_threshold_m,
            predictor_params=predictor_params,
            features_range=features_range,
            score_horizons_s=None if score_horizons_s is None else tuple(score_horizons_s),
            score_points=score_points,
        )
        gym.Wrapper.__init__(self, env)
        names = available()
        if predictor not in names:
            raise ValueError(f"predictor: unknown model {predictor!r}; available: {names}")
        score = tuple(score)
        bad = [s for s in score if s not in names]
        if bad:
            raise ValueError(f"score: unknown model(s) {bad}; available: {names}")
        if len(set(score)) != len(score):
            raise ValueError(f"score: duplicated names in {list(score)}")
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be > 0, got {dt!r}")
        hz = np.asarray(tuple(horizons_s), dtype=np.float64)
        if hz.ndim != 1 or hz.size == 0 or not np.all(np.isfinite(hz)) or np.any(hz <= 0):
            raise ValueError(f"horizons_s must be non-empty and > 0, got {list(horizons_s)}")
        if np.any(np.diff(hz) <= 0):
            raise ValueError(f"horizons_s must be sorted and unique, got {hz.tolist()}")
        if score_horizon_s is None:
            score_horizon_s = float(hz[-1])
        if not (np.isfinite(score_horizon_s) and score_horizon_s > 0):
            raise ValueError(f"score_horizon_s must be > 0, got {score_horizon_s!r}")
        base = env.unwrapped
        config = getattr(base, "config", None)
        config = config if isinstance(config, Mapping) else {}
        duration = config.get("duration")

        def on_grid(h: float) -> float:
            return float(dt) * math.ceil(h / float(dt) - 1e-9)

        if duration is not None:
            if hz[-1] > float(duration) + 1e-9:
                raise ValueError(
                    f"horizons_s={hz.tolist()} reach beyond the episode duration "
                    f"{duration} s: the truth could never be observed"
                )
            if on_grid(score_horizon_s) > float(duration) + 1e-9:
                raise ValueError(
                    f"score_horizon_s={score_horizon_s} (on the dt={dt} s grid: "
                    f"{on_grid(score_horizon_s):g} s) is beyond the episode duration "
                    f"{duration} s"
                )
        frequency = config.get("policy_frequency")
        step_s = 1.0 / float(frequency) if frequency else None
        if score and step_s is not None and on_grid(score_horizon_s) < step_s - 1e-9:
            raise ValueError(
                f"score_horizon_s={score_horizon_s} is shorter than one env step ({step_s:g} s "
                f"at policy_frequency={frequency} Hz): no scored prediction could meet its truth"
            )
        if int(score_every) != score_every or score_every < 1:
            raise ValueError(f"score_every must be an integer >= 1, got {score_every!r}")

        self._replay = callable(getattr(base, "glk_scene", None))
        obs_type = getattr(base, "observation_type", None)
        self._kinematic = all(
            hasattr(obs_type, a) for a in ("vehicles_count", "features", "absolute", "normalize")
        )
        kin = cast(_Kinematics, obs_type) if self._kinematic else None
        if vehicles is None:
            vehicles = int(kin.vehicles_count) if kin is not None else 5
        if int(vehicles) != vehicles or vehicles < 1:
            raise ValueError(f"vehicles must be an integer >= 1, got {vehicles!r}")
        if (kin is not None and kin.order == "shuffled" and int(kin.vehicles_count) > 2
                and not {"x", "y"} <= set(kin.features)):
            raise ValueError(
                f"observation order='shuffled' needs 'x' and 'y' among the Kinematics features "
                f"(got {list(kin.features)}): the wrapper follows highway-env's shuffle by "
                "matching rows to vehicles on their positions"
            )
        self.vehicles = int(vehicles)
        self.horizons_s = hz
        self.dt = float(dt)

        # one shared instance per model name (stateful models observe each scene once)
        params = dict(predictor_params or {})
        unknown = sorted(set(params) - set(names))  # params of known, unused models are kept
        if unknown:                                  # for configs shared by several variants
            raise ValueError(f"predictor_params: unknown model(s) {unknown}; available: {names}")
        self._models: dict[str, Predictor] = {}
        for name in (predictor, *score):
            if name not in self._models:
                self._models[name] = make(name, **dict(params.get(name, {})))
        self._index: MapIndex | None = None  # of the last scene's lane map (`_update`)
        self.predictor_name = predictor
        self.score_names = score
        if include_std is None:
            include_std = bool(
                getattr(self._models[predictor], "probabilistic", predictor.startswith("glk"))
            )
        self.include_std = bool(include_std)
        self._n_feat = 5 if self.include_std else 3

        self._feature_horizon = on_grid(float(hz[-1]))
        self._score_horizon = on_grid(float(score_horizon_s))
        self._scorer: OnlineScorer | None = None
        if score:
            if score_horizons_s is None:
                rep = hz[hz <= self._score_horizon + 1e-9]
            else:
                rep = np.asarray(tuple(score_horizons_s), dtype=np.float64)
            if step_s is not None:
                between = [float(h) for h in rep if abs(h / step_s - round(h / step_s)) > 1e-6]
                if between:
                    warnings.warn(
                        f"score horizons {between} s fall between env steps ({step_s:g} s at "
                        f"policy_frequency={frequency} Hz): each is scored at the step before it",
                        stacklevel=2,
                    )
            self._scorer = OnlineScorer(
                {name: self._models[name] for name in score},
                horizon_s=self._score_horizon,
                dt=self.dt,
                horizons_s=tuple(rep.tolist()) if rep.size else None,
                every=int(score_every),
                miss_threshold_m=miss_threshold_m,
                observe=False,
                points=score_points,
            )

        # x/y normalisation known at construction (bounds of the space); ranges after reset
        if kin is not None:
            fr = kin.features_range
            norm = bool(kin.normalize)
            self._norm_xy = np.array([norm and (fr is None or "x" in fr),
                                      norm and (fr is None or "y" in fr)])
            self._clip = bool(getattr(kin, "clip", True))
            self._absolute = bool(kin.absolute)
        else:
            self._norm_xy = np.array([True, True])
            self._clip = True
            self._absolute = False
        self._user_range = None if features_range is None else {
            k: [float(v[0]), float(v[1])] for k, v in features_range.items()
        }
        if self._user_range is not None:
            for key, (lo, hi) in self._user_range.items():
                if key not in ("x", "y") or not hi > lo:
                    raise ValueError(f"features_range[{key!r}] must be x/y with hi > lo")
        self._range = np.array([[-1.0, 1.0], [-1.0, 1.0]])  # filled at reset

        pred_shape = (self.vehicles, hz.size, self._n_feat)
        low = np.zeros(pred_shape, dtype=np.float32)
        high = np.ones(pred_shape, dtype=np.float32)
        xy_bound = np.where(self._norm_xy & self._clip, 1.0, np.inf).astype(np.float32)
        low[..., 1:3] = -xy_bound
        high[..., 1:3] = xy_bound
        if self.include_std:
            high[..., 3:5] = xy_bound
        self._pred_space = spaces.Box(low=low, high=high, dtype=np.float32)
        base_space = env.observation_space
        self.dict_obs = bool(dict_obs)
        if self.dict_obs:
            self.observation_space = spaces.Dict(
                {"observation": base_space, "predictions": self._pred_space}
            )
        else:
            if not isinstance(base_space, spaces.Box):
                raise ValueError(
                    f"dict_obs=False needs a Box base observation, got {base_space}; "
                    "pass dict_obs=True"
                )
            self.observation_space = spaces.Box(
                low=np.concatenate([base_space.low.astype(np.float32).ravel(), low.ravel()]),
                high=np.concatenate([base_space.high.astype(np.float32).ravel(), high.ravel()]),
                dtype=np.float32,
            )

        self._base_space = base_space
        self._settings = self._env_settings()
        ids_fn = getattr(base, "glk_observed_ids", None)
        self._ids_take_count = callable(ids_fn) and "count" in inspect.signature(ids_fn).parameters
        self._adapter: _SceneAdapter | None = adapter
        self._scene: Scene | None = None
        self._prediction: Prediction | None = None
        self._slots: _Slots | None = None
        self._features = np.zeros(pred_shape, dtype=np.float32)
        self._overlay: Any = None  # a glk_env.render.overlay.PredictionOverlay, at first render

    # ------------------------------------------------------------------ scene source
    def _scene_now(self) -> Scene:
        base = self.env.unwrapped
        if self._replay:
            return cast(_SceneSource, base).glk_scene()
        if self._adapter is None:
            from glk_env.wrappers.highway import HighwaySceneAdapter

            # straight lanes are exact with their two end vertices; highway-env's 10 km roads
            # sampled every metre would make every lane projection 5000x dearer
            self._adapter = HighwaySceneAdapter(self.env, straight_spacing_m=_STRAIGHT_SPACING_M)
        return self._adapter.scene(include_ego=True)

    def _env_settings(self) -> dict[str, Any]:
        """What the wrapper fixed at construction from the env: its observation space, the
        Kinematics options, `duration` and `policy_frequency` (compared at each reset)."""
        base = self.env.unwrapped
        config = getattr(base, "config", None)
        config = config if isinstance(config, Mapping) else {}
        out: dict[str, Any] = {
            "observation_space": self.env.observation_space,
            "duration": config.get("duration"),
            "policy_frequency": config.get("policy_frequency"),
        }
        if self._kinematic:
            kin = cast(_HighwayEnv, base).observation_type
            for key in ("vehicles_count", "absolute", "normalize", "clip", "order", "see_behind"):
                out[key] = getattr(kin, key, None)
            out["features"] = list(kin.features)
        return out

    def _check_env_unchanged(self) -> None:
        now = self._env_settings()
        changed = [key for key in self._settings if _differs(now.get(key), self._settings[key])]
        if changed:
            detail = ", ".join(f"{k}: {self._settings[k]!r} -> {now.get(k)!r}"
                               for k in changed if k != "observation_space")
            raise ValueError(
                f"PredictionWrapper: the env was reconfigured after the wrapper was built "
                f"({', '.join(changed)}{'; ' + detail if detail else ''}); the wrapper's "
                "observation space and checks were made for the old settings - wrap the "
                "reconfigured env in a new PredictionWrapper"
            )

    def _read_ranges(self) -> None:
        base = self.env.unwrapped
        fr = cast(_HighwayEnv, base).observation_type.features_range if self._kinematic else None
        if not self._kinematic or fr is None:
            d = float(getattr(base, "PERCEPTION_DISTANCE", _DEFAULT_PERCEPTION_M))
            fr = {"x": [-d, d], "y": [-d, d]}
            if self._user_range:
                fr.update(self._user_range)
        self._range = np.array([fr.get("x", [-1.0, 1.0]), fr.get("y", [-1.0, 1.0])], float)

    # ------------------------------------------------------------------ slots
    def _rows_of_ids(self, scene: Scene, ids: np.ndarray) -> np.ndarray:
        """`[len(ids)]` scene row of each id, -1 where absent (vectorised lookup)."""
        out = np.full(ids.shape[0], -1, dtype=np.int64)
        if scene.num_agents == 0 or ids.size == 0:
            return out
        order = np.argsort(scene.ids, kind="stable")
        k = np.clip(np.searchsorted(scene.ids[order], ids), 0, scene.num_agents - 1)
        hit = scene.ids[order][k] == ids
        out[hit] = order[k][hit]
        return out

    def _observed_slots(self, scene: Scene, base_obs: Any) -> _Slots:
        k_slots = self.vehicles
        rows = np.full(k_slots, -1, dtype=np.int64)
        static = np.zeros(k_slots, dtype=bool)
        static_xy = np.zeros((k_slots, 2))
        base = self.env.unwrapped
        if self._replay:
            source = cast(_SceneSource, base)
            got = source.glk_observed_ids(k_slots) if self._ids_take_count else \
                source.glk_observed_ids()
            ids = np.asarray(got, dtype=np.int64).reshape(-1)[:k_slots]
            rows[: ids.size] = self._rows_of_ids(scene, ids)
            origin = scene.position[rows[0]] if ids.size and rows[0] >= 0 else np.zeros(2)
            return _Slots(rows, static, static_xy, origin)
        ego = getattr(base, "vehicle", None)
        if ego is None or scene.num_agents == 0:
            return _Slots(rows, static, static_xy, np.zeros(2))
        origin = np.asarray(ego.position, dtype=np.float64)
        adapter = self._adapter
        if adapter is None:  # made by `_scene_now`, which built `scene`
            raise RuntimeError("PredictionWrapper: no scene adapter; call _scene_now() first")
        if not self._kinematic:
            # ego first, then the K-1 nearest within the perception distance
            ego_row = self._rows_of_ids(scene, np.array([adapter.id_of(ego)]))[0]
            dist = np.hypot(*(scene.position - origin).T)
            dist[ego_row] = np.inf
            dist[~scene.valid] = np.inf
            limit = float(getattr(base, "PERCEPTION_DISTANCE", _DEFAULT_PERCEPTION_M))
            near = np.argsort(dist, kind="stable")[: k_slots - 1]
            near = near[dist[near] < limit]
            rows[0] = ego_row
            rows[1 : 1 + near.size] = near
            return _Slots(rows, static, static_xy, origin)
        hw = cast(_HighwayEnv, base)
        obs_type = hw.observation_type
        vc = int(obs_type.vehicles_count)
        # the list the observation was made from (see `_ListingObserve`), else the road now
        listed = getattr(obs_type, "_glk_listed", None)
        objs: list[Any] = list(listed) if listed is not None else _listing(obs_type, k_slots)
        if obs_type.order == "shuffled" and vc > 2 and base_obs is not None:
            objs = self._unshuffle(objs, vc, obs_type, base_obs)
        objs = objs[:k_slots]  # None marks an empty row shuffled into the middle
        road_vehicles = {id(v) for v in hw.road.vehicles}
        road_objects = {id(o) for o in getattr(hw.road, "objects", ())}
        # a vehicle the env removed after observing it (intersection-v0 does) is no longer
        # on the road: its slot is empty, not a static object
        is_vehicle = np.array([o is not None and id(o) in road_vehicles for o in objs])
        is_static = np.array([o is not None and id(o) in road_objects for o in objs])
        ids = np.array([adapter.id_of(o) if v else -1 for o, v in zip(objs, is_vehicle,
                                                                      strict=True)])
        n = len(objs)
        rows[:n] = np.where(is_vehicle, self._rows_of_ids(scene, ids), -1)
        static[:n] = is_static & ~is_vehicle
        if np.any(static):
            static_xy[np.flatnonzero(static)] = [objs[i].position for i in np.flatnonzero(static)]
        return _Slots(rows, static, static_xy, origin)

    def _unshuffle(self, objs: list[Any], vc: int, obs_type: Any, base_obs: Any) -> list[Any]:
        """Reorder `objs[1:vc]` the way highway-env shuffled the observation rows."""
        from scipy.optimize import linear_sum_assignment

        feats = [f for f in ("presence", "x", "y", "vx", "vy") if f in obs_type.features]
        if not any(f in feats for f in ("x", "y", "vx", "vy")):
            return objs
        obs = np.asarray(base_obs["observation"] if isinstance(base_obs, dict) else base_obs)
        obs = obs.reshape(vc, len(obs_type.features))
        cols = [obs_type.features.index(f) for f in feats]
        shuffled = obs[1:, cols].astype(np.float64)  # [vc-1, F]
        ego = objs[0]
        others = objs[1:vc]
        mine = np.zeros_like(shuffled)
        if others:
            pos = np.array([o.position for o in others], dtype=np.float64)
            vel = np.array([o.velocity for o in others], dtype=np.float64)
            if not obs_type.absolute:
                pos = pos - ego.position
                vel = vel - ego.velocity
            table = {"presence": np.ones(len(others)), "x": pos[:, 0], "y": pos[:, 1],
                     "vx": vel[:, 0], "vy": vel[:, 1]}
            fr = obs_type.features_range or {}
            for j, f in enumerate(feats):
                v = table[f]
                if obs_type.normalize and f in fr:
                    lo, hi = fr[f]
                    v = -1.0 + (v - lo) * 2.0 / (hi - lo)
                    if obs_type.clip:
                        v = np.clip(v, -1.0, 1.0)
                mine[: len(others), j] = v.astype(np.float32)
        cost = np.abs(shuffled[:, None, :] - mine[None, :, :]).sum(axis=2)
        r, c = linear_sum_assignment(cost)
        padded = [*others, *([None] * (vc - 1 - len(others)))]
        reordered = [padded[j] for j in c[np.argsort(r)]]
        return [ego, *reordered, *objs[vc:]]

    # ------------------------------------------------------------------ features
    def _normalise(self, xy: np.ndarray, scale_only: bool = False) -> np.ndarray:
        lo, hi = self._range[:, 0], self._range[:, 1]
        half = 0.5 * (hi - lo)
        out = xy / half if scale_only else -1.0 + (xy - lo) / half
        out = np.where(self._norm_xy, out, xy)
        if self._clip:
            out = np.where(self._norm_xy, np.clip(out, 0.0 if scale_only else -1.0, 1.0), out)
        return out

    def _prediction_features(self, scene: Scene, prediction: Prediction,
                            slots: _Slots) -> np.ndarray:
        """`[K, H, F]` float32 features of the observed slots (see the module docstring).

        Args:
            scene: the current scene (`prediction` was made on it).
            prediction: the feature model's prediction, rows = scene rows.
            slots: the observed slots of this step.
        """
        k_slots, h = self.vehicles, self.horizons_s.size
        out = np.zeros((k_slots, h, self._n_feat), dtype=np.float64)
        veh = slots.rows >= 0
        best = prediction.most_likely() if prediction.num_modes > 1 else prediction
        if np.any(veh):
            r = slots.rows[veh]
            xy = best.mean[r, 0, :, :2]  # [n, T, 2]
            var = np.stack([best.cov[r, 0, :, 0, 0], best.cov[r, 0, :, 1, 1]], axis=-1)
            start = scene.position[r]
            pos = np.stack([interpolate_track(prediction.times, start, xy, t)
                            for t in self.horizons_s], axis=1)  # [n, H, 2]
            v = np.stack([interpolate_track(prediction.times, np.zeros_like(start), var, t)
                          for t in self.horizons_s], axis=1)
            out[veh, :, 1:3] = pos
            if self.include_std:
                out[veh, :, 3:5] = np.sqrt(np.maximum(v, 0.0))
        if np.any(slots.static):
            out[slots.static, :, 1:3] = slots.static_xy[slots.static][:, None, :]
        present = veh | slots.static
        out[present, :, 0] = 1.0
        if not self._absolute:
            out[present, :, 1:3] -= slots.origin
        out[present, :, 1:3] = self._normalise(out[present, :, 1:3])
        if self.include_std:
            out[present, :, 3:5] = self._normalise(out[present, :, 3:5], scale_only=True)
        return out.astype(np.float32)

    # ------------------------------------------------------------------ core loop
    def _update(self, base_obs: Any, first: bool) -> dict[str, Any]:
        scene = self._scene_now()
        for model in {id(m): m for m in self._models.values()}.values():
            if first:
                model.reset()
            model.observe(scene)
        issue = self._scorer is not None and (first or self._scorer.issues_next)
        horizons: dict[str, float] = {}
        for name in self._models:
            horizon = 0.0
            if name == self.predictor_name:
                horizon = self._feature_horizon
            if issue and name in self.score_names:
                horizon = max(horizon, self._score_horizon)
            if horizon > 0:
                horizons[name] = horizon
        if scene.lanes is not None:
            self._index = MapIndex.reuse(self._index, scene.lanes)
        predictions: dict[str, Prediction] = {}
        for horizon in dict.fromkeys(horizons.values()):  # one joint call per horizon
            names = [name for name, h in horizons.items() if h == horizon]
            made = predict_together([self._models[name] for name in names], scene, horizon,
                                    self.dt, index=self._index)
            predictions.update(zip(names, made, strict=True))
        predictions = {name: predictions[name] for name in horizons}  # the models' order
        self._scene = scene
        self._prediction = predictions[self.predictor_name]
        self._slots = self._observed_slots(scene, base_obs)
        self._features = self._prediction_features(scene, self._prediction, self._slots)
        report: dict[str, Any] = {}
        if self._scorer is not None:
            if first:
                self._scorer.reset()
            report = self._scorer.step(scene, predictions)
        return report

    def current_features(self, base_obs: Any = None) -> np.ndarray:
        """`[K, H, F]` float32 features of the env as it is now, without side effects on the
        scorer or the models' state (for inspection and tests; `base_obs` is only needed
        with `order="shuffled"`)."""
        self._read_ranges()
        scene = self._scene_now()
        prediction = self._models[self.predictor_name].predict(
            scene, self._feature_horizon, self.dt
        )
        self._scene = scene
        self._prediction = prediction
        self._slots = self._observed_slots(scene, base_obs)
        return self._prediction_features(scene, prediction, self._slots)

    @property
    def last_observed_rows(self) -> np.ndarray | None:
        """`[K]` int, the scene row (in `last_scene`) of each observed slot of the last step,
        -1 for empty slots and static road objects."""
        return None if self._slots is None else self._slots.rows.copy()

    def _observation(self, base_obs: Any) -> Any:
        want = getattr(self._base_space, "shape", None)
        if isinstance(self._base_space, spaces.Box) and np.shape(base_obs) != want:
            hint = ""
            if self._kinematic and self._settings.get("vehicles_count") == 1:
                hint = (" (some older highway-env releases list every vehicle when "
                        "vehicles_count=1; use >= 2 or a newer highway-env)")
            raise ValueError(
                f"PredictionWrapper: the env returned an observation of shape "
                f"{np.shape(base_obs)} for its observation space of shape {want}{hint}"
            )
        if self.dict_obs:
            return {"observation": base_obs, "predictions": self._features.copy()}
        flat = np.asarray(base_obs, dtype=np.float32).ravel()
        return np.concatenate([flat, self._features.ravel()])

    def _hook_observation(self) -> None:
        """Make highway-env's Kinematics observation record the vehicles of its rows (it is
        rebuilt at every reset). Some envs change the road after observing it in `step`
        (intersection-v0 removes and spawns vehicles), so listing the road afterwards could
        pair a row with another vehicle's prediction."""
        if not self._kinematic or self._replay:
            return
        obs_type: Any = cast(_HighwayEnv, self.env.unwrapped).observation_type
        if not isinstance(obs_type.observe, _ListingObserve):
            obs_type.observe = _ListingObserve(obs_type, self.vehicles)
        obs_type._glk_listed = None  # the reset observation: the road now is the road it saw

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._check_env_unchanged()
        self._hook_observation()
        self._read_ranges()
        report = self._update(obs, first=True)
        info = dict(info)
        info[INFO_KEY] = report
        return self._observation(obs), info

    def step(self, action: Any):
        obs, reward, terminated, truncated, info = self.env.step(action)
        report = self._update(obs, first=False)
        info = dict(info)
        info[INFO_KEY] = report
        if self._scorer is not None and (terminated or truncated):
            info[EPISODE_INFO_KEY] = self._scorer.summary()
        return self._observation(obs), reward, terminated, truncated, info

    # ------------------------------------------------------------------ render
    @property
    def last_prediction(self) -> Prediction | None:
        """The feature model's prediction of the last step (all agents of the scene)."""
        return self._prediction

    @property
    def last_scene(self) -> Scene | None:
        return self._scene

    @property
    def scorer(self) -> OnlineScorer | None:
        """The `OnlineScorer` of the scored models (None when `score` is empty); e.g.
        `scorer.prediction_errors(name)` after an episode, before the next `reset`."""
        return self._scorer

    def render(self) -> Any:
        """The wrapped env's frame with the feature model's predicted paths and 1-sigma position
        ellipses drawn on top, and a legend (model, horizon, ellipse spacing) in the top-left
        corner (`rgb_array`); other render modes are delegated unchanged. Crashed vehicles and
        vehicles no longer on the road get no prediction drawn (`_hidden_ids`).

        World -> pixel: the env's `world_to_pixel(xy)` when it has one (replay env), else
        highway-env's viewer (`sim_surface.origin`, `.scaling`, the same map as `pos2pix`) as
        left by this render. Larger frames come from the env's own config: highway-env's
        `screen_width`, `screen_height` (px) and `scaling` (px/m), e.g.
        `gym.make("highway-fast-v0", render_mode="rgb_array", config={"screen_width": 1200,
        "screen_height": 300, "scaling": 8.0})`; the replay env takes the same three keys."""
        frame = self.env.render()
        if frame is None or self._prediction is None or self._scene is None:
            return frame
        base = self.env.unwrapped
        to_pixel = getattr(base, "world_to_pixel", None)
        if not callable(to_pixel):
            surface = getattr(getattr(base, "viewer", None), "sim_surface", None)
            if surface is None:
                return frame
            from glk_env.render.draw import world_to_pixel

            origin = np.asarray(surface.origin, dtype=np.float64)
            scaling = float(surface.scaling)

            def to_pixel(xy: np.ndarray) -> np.ndarray:
                return world_to_pixel(xy, origin, scaling)

        from glk_env.render.overlay import PredictionOverlay

        if self._overlay is None:
            self._overlay = PredictionOverlay(self.predictor_name)
        overlay = self._overlay
        frame = np.array(frame, dtype=np.uint8, copy=True)
        return overlay.draw(frame, self._prediction, to_pixel, start=self._scene.position,
                            hidden=self._hidden_ids())

    def _hidden_ids(self) -> np.ndarray:
        """Ids of the last scene's vehicles drawn without prediction: the env's
        `glk_crashed_ids()` when it has one (replay env); else (highway-env) the vehicles that
        have crashed or are no longer on the road."""
        base = self.env.unwrapped
        crashed = getattr(base, "glk_crashed_ids", None)
        if callable(crashed):
            return np.asarray(crashed(), dtype=np.int64).reshape(-1)
        vehicle_of = getattr(self._adapter, "vehicle_of", None)
        if self._scene is None or not callable(vehicle_of):
            return np.zeros(0, dtype=np.int64)
        on_road = {id(v) for v in getattr(getattr(base, "road", None), "vehicles", ())}
        hidden = []
        for agent in self._scene.ids.tolist():
            try:
                vehicle = vehicle_of(agent)
            except KeyError:
                hidden.append(agent)
                continue
            if bool(getattr(vehicle, "crashed", False)) or id(vehicle) not in on_road:
                hidden.append(agent)
        return np.asarray(hidden, dtype=np.int64)
