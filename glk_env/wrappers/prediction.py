"""`PredictionWrapper`: predicted futures of the observed vehicles as observation features,
and online scoring of several predictors, for any env with a `SceneSource`.

The env is reached through a `glk_env.wrappers.source.SceneSource` only (`resolve_source`):
the scene, the agent ids behind the observation's rows, the observation's layout, drawing.
Features: `glk_env.wrappers.features` (`[K, H, F]`). Every model predicts on its grid `dt,
2 dt, ...` up to the longest horizon needed; the truth is seen once per env step, so a score
horizon must span at least one step (scoring: `glk_env.wrappers.scoring.OnlineScorer`). The
observation space and the layout's options are fixed at construction: a reset after the env
was reconfigured so that they change raises a ValueError (wrap the reconfigured env anew).
Put the wrapper outermost (outside `TimeLimit` and the like) so that it sees the episode end.

Info (when `score` is not empty):
- `info["prediction"]`, every step: scored model name -> `OnlineScorer.running()` (`ade`,
  `fde`, `horizon_errors`, `complete`, `incomplete`, `pending`; `ade` and `fde` are None until
  a first prediction is complete, i.e. until `score_horizon_s` has passed after the reset).
- `info["prediction_episode"]` (`EPISODE_INFO_KEY`), at the last step only (terminated or
  truncated): scored model name -> `OnlineScorer.summary()` (adds `miss_rate`, `nll`).
"""

from __future__ import annotations

import numbers
from collections.abc import Mapping, Sequence
from typing import Any, cast

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from glk_env.geometry.map_index import MapIndex
from glk_env.predictors import Prediction, available, predict_together
from glk_env.scene import Scene
from glk_env.wrappers.features import (
    Slots,
    feature_bounds,
    normalisation_of,
    prediction_features,
    slots_of,
)
from glk_env.wrappers.prediction_args import (
    Horizons,
    check_models,
    check_observation_shape,
    check_ranges,
    check_settings_unchanged,
    make_models,
    scorer_of,
    slot_count,
)
from glk_env.wrappers.scoring import OnlineScorer
from glk_env.wrappers.source import SceneSource, resolve_source

__all__ = ["EPISODE_INFO_KEY", "INFO_KEY", "PredictionWrapper"]

INFO_KEY = "prediction"  # info key of the running online scores, every step
EPISODE_INFO_KEY = "prediction_episode"  # info key of the episode summary, last step only


class PredictionWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Adds predicted positions of the observed vehicles to the observation, and scores
    predictors online in `info["prediction"]` (the episode summary at the last step in
    `info["prediction_episode"]`; see the module docstring).

    Args:
        env: a highway-env env, an env that is a `SceneSource` (the replay env), or any env
            whose `unwrapped` has `glk_scene()` and `glk_observed_ids()`.
        predictor: registry name of the model whose predictions become features.
        horizons_s: feature horizons, s; sorted, unique, > 0, <= the env's `duration`.
        vehicles: K slots (>= 1); default the observation's rows (5 otherwise).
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
        features_range: x/y ranges `{"x": [lo, hi], "y": [lo, hi]}` (m) where the
            observation has none of its own (non-Kinematics observations).
        adapter: highway-env only: the scene adapter of `HighwaySource` (an object with
            `scene(include_ego=True) -> Scene`, `id_of(vehicle)`, `vehicle_of(id)`).
        score_horizons_s: reporting horizons of the scorer, s (sorted, unique, in
            `(0, score_horizon_s]`); default the feature `horizons_s` within the score horizon.
        score_points: `OnlineScorer`'s `points`: "steps" (ADE/NLL over every step) or
            "horizons" (over `score_horizons_s` only: with a 0.5 s grid, glk-bench's ADE).
        source: the `SceneSource` to use (a third simulator's adapter); default
            `resolve_source(env)`.

    Raises:
        ValueError: naming the bad argument (unknown model names list the available ones).
    """

    def __init__(
        self,
        env: gym.Env,
        predictor: str = "glk-cv",
        horizons_s: Sequence[float] | float = (1.0, 2.0, 3.0),
        vehicles: int | None = None,
        score: Sequence[str] | str = ("cv", "ls-cv", "glk-cv"),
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
        source: SceneSource | None = None,
    ) -> None:
        horizons_s = (float(horizons_s),) if isinstance(horizons_s, numbers.Real) else \
            tuple(cast(Sequence[float], horizons_s))
        score = (score,) if isinstance(score, str) else tuple(score)
        gym.utils.RecordConstructorArgs.__init__(
            self, predictor=predictor, horizons_s=horizons_s, vehicles=vehicles, score=score,
            dict_obs=dict_obs, include_std=include_std, dt=dt, score_horizon_s=score_horizon_s,
            score_every=score_every, miss_threshold_m=miss_threshold_m,
            predictor_params=predictor_params, features_range=features_range,
            score_horizons_s=None if score_horizons_s is None else tuple(score_horizons_s),
            score_points=score_points,
        )
        gym.Wrapper.__init__(self, env)
        check_models(predictor, score, available())
        self._source = resolve_source(env, source, adapter)
        layout = self._source.glk_layout()
        hz = Horizons.check(horizons_s, dt, score_horizon_s, score_every, bool(score), layout)
        self.vehicles, self.horizons_s, self.dt = slot_count(vehicles, layout), hz.features, hz.dt
        self._hz = hz
        self._models = make_models(predictor, score, predictor_params)
        # each model object once (a name may share another's), for reset and observe
        self._distinct_models = list({id(m): m for m in self._models.values()}.values())
        # issue or not -> the models that predict and their joint calls (`_prediction_calls`)
        self._calls: dict[bool, tuple[list[str], list[tuple[float, list[str]]]]] = {}
        self._index: MapIndex | None = None  # of the last scene's lane map (`_update`)
        self.predictor_name, self.score_names = predictor, score
        if include_std is None:
            model = self._models[predictor]
            include_std = bool(getattr(model, "probabilistic", predictor.startswith("glk")))
        self.include_std = bool(include_std)
        self._n_feat = 5 if self.include_std else 3
        self._scorer = scorer_of({n: self._models[n] for n in score}, hz, layout,
                                 score_horizons_s, miss_threshold_m, score_points)
        self._user_range = check_ranges(features_range)
        self._layout = layout  # its flags and options hold for the wrapper's life
        self._norm = normalisation_of(self._layout, layout, self._user_range)
        self._build_spaces(env.observation_space, bool(dict_obs))
        self._scene: Scene | None = None
        self._prediction: Prediction | None = None
        self._slots: Slots | None = None
        self._features = np.zeros((self.vehicles, hz.features.size, self._n_feat), np.float32)
        self._overlay: Any = None  # a glk_env.render.overlay.PredictionOverlay, at first render

    def _build_spaces(self, base_space: spaces.Space, dict_obs: bool) -> None:
        norm = self._norm
        low, high = feature_bounds(self.vehicles, self.horizons_s.size, self.include_std,
                                   norm.normalize, norm.clip)
        self._pred_space = spaces.Box(low=low, high=high, dtype=np.float32)
        self.dict_obs = dict_obs
        self._base_space = base_space
        if dict_obs:
            self.observation_space = spaces.Dict(
                {"observation": base_space, "predictions": self._pred_space})
            return
        if not isinstance(base_space, spaces.Box):
            raise ValueError(f"dict_obs=False needs a Box base observation, got {base_space}; "
                             "pass dict_obs=True")
        self.observation_space = spaces.Box(
            low=np.concatenate([base_space.low.astype(np.float32).ravel(), low.ravel()]),
            high=np.concatenate([base_space.high.astype(np.float32).ravel(), high.ravel()]),
            dtype=np.float32,
        )

    @property
    def source(self) -> SceneSource:
        """The `SceneSource` the wrapper reads the env through."""
        return self._source

    # ------------------------------------------------------------------ core loop
    def _scene_now(self) -> Scene:
        return self._source.glk_scene()

    def _observed_slots(self, scene: Scene, base_obs: Any) -> Slots:
        if scene.num_agents == 0:
            return Slots.empty(self.vehicles)
        return slots_of(scene, self._source.glk_observed(self.vehicles, base_obs), self.vehicles)

    def _features_of(self, scene: Scene, prediction: Prediction, base_obs: Any) -> np.ndarray:
        self._scene, self._prediction = scene, prediction
        self._slots = self._observed_slots(scene, base_obs)
        return prediction_features(prediction, self._slots, self.horizons_s, scene.position,
                                   self._norm, self.include_std)

    def _prediction_calls(self, issue: bool) -> tuple[list[str], list[tuple[float, list[str]]]]:
        """`(names, calls)`: the models that predict this step, in the models' order, and the
        joint calls `(horizon, names)` (one per horizon), for a step that issues scored
        predictions or not (fixed for the wrapper's life: kept after the first call)."""
        plan = self._calls.get(issue)
        if plan is None:
            horizons: dict[str, float] = {}
            for name in self._models:
                horizon = self._hz.feature_grid if name == self.predictor_name else 0.0
                if issue and name in self.score_names:
                    horizon = max(horizon, self._hz.score_grid)
                if horizon > 0:
                    horizons[name] = horizon
            calls = [(h, [name for name, hn in horizons.items() if hn == h])
                     for h in dict.fromkeys(horizons.values())]
            plan = self._calls[issue] = (list(horizons), calls)
        return plan

    def _update(self, base_obs: Any, first: bool) -> dict[str, Any]:
        scene = self._scene_now()
        for model in self._distinct_models:
            if first:
                model.reset()
            model.observe(scene)
        issue = self._scorer is not None and (first or self._scorer.issues_next)
        order, calls = self._prediction_calls(issue)
        if scene.lanes is not None:
            self._index = MapIndex.reuse(self._index, scene.lanes)
        made_by: dict[str, Prediction] = {}
        for horizon, names in calls:  # one joint call per horizon
            made = predict_together([self._models[name] for name in names], scene, horizon,
                                    self.dt, index=self._index)
            made_by.update(zip(names, made, strict=True))
        predictions = {name: made_by[name] for name in order}  # the models' order
        self._features = self._features_of(scene, predictions[self.predictor_name], base_obs)
        if self._scorer is None:
            return {}
        if first:
            self._scorer.reset()
        return self._scorer.step(scene, predictions)

    def current_features(self, base_obs: Any = None) -> np.ndarray:
        """`[K, H, F]` float32 features of the env as it is now, without side effects on the
        scorer or the models' state (for inspection and tests; `base_obs` is only needed
        with highway-env's `order="shuffled"`)."""
        self._norm = normalisation_of(self._layout, self._source.glk_layout(), self._user_range)
        scene = self._scene_now()
        model = self._models[self.predictor_name]
        prediction = model.predict(scene, self._hz.feature_grid, self.dt)
        return self._features_of(scene, prediction, base_obs)

    @property
    def last_observed_rows(self) -> np.ndarray | None:
        """`[K]` int, the scene row (in `last_scene`) of each observed slot of the last step,
        -1 for empty slots and static road objects."""
        return None if self._slots is None else self._slots.rows.copy()

    def _observation(self, base_obs: Any) -> Any:
        check_observation_shape(base_obs, self._base_space, self._layout)
        if self.dict_obs:
            return {"observation": base_obs, "predictions": self._features.copy()}
        flat = np.asarray(base_obs, dtype=np.float32).ravel()
        return np.concatenate([flat, self._features.ravel()])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        layout = self._source.glk_layout()
        check_settings_unchanged(self._layout, self._base_space, layout, self.env)
        self._norm = normalisation_of(self._layout, layout, self._user_range)
        info = {**info, INFO_KEY: self._update(obs, first=True)}
        return self._observation(obs), info

    def step(self, action: Any):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = {**info, INFO_KEY: self._update(obs, first=False)}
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
        ellipses drawn on top, and a legend (model, horizon, ellipse spacing) (`rgb_array`);
        other render modes are delegated unchanged. The source's `glk_pixel_map()` maps world
        to pixels (none: the frame unchanged); its `glk_hidden_ids` get no prediction drawn.
        Larger frames come from the env's own config: highway-env's and the replay env's
        `screen_width`, `screen_height` (px) and `scaling` (px/m)."""
        frame = self.env.render()
        if frame is None or self._prediction is None or self._scene is None:
            return frame
        to_pixel = self._source.glk_pixel_map()
        if to_pixel is None:
            return frame
        from glk_env.render.overlay import PredictionOverlay

        if self._overlay is None:
            self._overlay = PredictionOverlay(self.predictor_name)
        frame = np.array(frame, dtype=np.uint8, copy=True)
        return self._overlay.draw(frame, self._prediction, to_pixel, start=self._scene.position,
                                  hidden=self._source.glk_hidden_ids(self._scene))
