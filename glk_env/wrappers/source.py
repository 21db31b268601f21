"""`SceneSource`: what `PredictionWrapper` needs from a simulator, and nothing more.

A source answers five questions (see `docs/scene_source.md`):
- `glk_scene()`: the `Scene` now (every agent a model may look at, SI units, with its lanes).
- `glk_observed(count, observation)`: the agent ids behind the base observation's first
  `count` vehicle rows, ego first (`ObservedRows`; -1 for an empty row).
- `glk_layout()`: how the observation writes positions (relative or absolute, normalised to
  which ranges), its row count, the episode duration and step, and the options that must not
  change after construction (`ObservationLayout`).
- `glk_pixel_map()`: world (m) -> pixel `(col, row)` of the last rendered frame, or None.
- `glk_hidden_ids(scene)`: agent ids drawn without a predicted future (crashed, gone).

The last three have defaults: a class that subclasses `SceneSource` and writes `glk_scene` and
`glk_observed` is a complete source (relative positions normalised to +-200 m, nothing drawn).
Two sources ship: `glk_env.wrappers.highway.HighwaySource` (which reads highway-env's insides
through `glk_env.sim.highway_env`, the only place that touches them) and the replay env itself
(`CitySimReplayEnv`). `resolve_source` picks the source of an env.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

from glk_env.scene import Scene

__all__ = ["ObservationLayout", "ObservedRows", "SceneSource", "resolve_source", "timing_of"]


@dataclass(frozen=True)
class ObservedRows:
    """The vehicles behind the base observation's rows, ego first.

    Attributes:
        ids: `[K]` int64 agent ids (the `Scene.ids` of the source's scenes), -1 for empty rows.
        origin: `[2]` m, the ego's current position; None: the first row's agent position.
        heading: rad, the ego's current heading (the x axis of the "ego" feature frame); None:
            the first row's agent heading.
        static_xy: `[K, 2]` m, positions of static road objects listed in the rows (NaN for
            rows that hold none); None when there are none.
    """

    ids: np.ndarray
    origin: np.ndarray | None = None
    static_xy: np.ndarray | None = None
    heading: float | None = None


@dataclass(frozen=True)
class ObservationLayout:
    """How the base observation is laid out; read at construction and after every reset.

    Attributes:
        rows: vehicle rows of the observation (the wrapper's default slot count), or None.
        relative: x, y relative to the ego's position (else absolute).
        normalize: (x, y) mapped from `xy_range` to [-1, 1].
        clip: normalised values clipped to [-1, 1].
        xy_range: `((x_lo, x_hi), (y_lo, y_hi))` m, or None: +-200 m (or the wrapper's
            `features_range`). May change at each reset (highway-env fills it there).
        duration_s: episode length, s, or None (no horizon check).
        step_s: one env step, s, or None (no step checks).
        frame: "world" (x, y along the world axes) or "ego" (relative x, y rotated into the
            ego's heading frame: x along its heading, y to its left; needs `relative`).
        options: settings fixed at construction; a reset where they differ is an error.
    """

    rows: int | None = None
    relative: bool = True
    normalize: tuple[bool, bool] = (True, True)
    clip: bool = True
    xy_range: tuple[tuple[float, float], tuple[float, float]] | None = None
    duration_s: float | None = None
    step_s: float | None = None
    frame: str = "world"
    options: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def from_kinematics(cls, kinematics: Any, config: Any = None) -> ObservationLayout:
        """The layout of an observation with highway-env's Kinematics options (`features`,
        `vehicles_count`, `features_range`, `absolute`, `normalize`, `clip`, `order`,
        `see_behind`, and the replay env's `frame`; "world" without one) and of an env `config`
        (`duration`, `policy_frequency`)."""
        fr = kinematics.features_range
        norm = bool(kinematics.normalize)
        options = {key: getattr(kinematics, key, None) for key in
                   ("vehicles_count", "absolute", "normalize", "clip", "order", "see_behind")}
        options["features"] = list(kinematics.features)
        frame = str(getattr(kinematics, "frame", "world"))
        if frame != "world":  # (highway-env's options stay as they were)
            options["frame"] = frame
        duration, step, timing = timing_of(config)
        xy_range = None if fr is None else (tuple(fr.get("x", (-1.0, 1.0))),
                                            tuple(fr.get("y", (-1.0, 1.0))))
        return cls(
            rows=int(kinematics.vehicles_count), relative=not bool(kinematics.absolute),
            normalize=(norm and (fr is None or "x" in fr), norm and (fr is None or "y" in fr)),
            clip=bool(getattr(kinematics, "clip", True)), xy_range=xy_range,  # type: ignore[arg-type]
            duration_s=duration, step_s=step, frame=frame, options={**timing, **options},
        )


def timing_of(config: Any) -> tuple[float | None, float | None, dict[str, Any]]:
    """`(duration_s, step_s, options)` of a highway-env style `config` dict (`duration` s,
    `policy_frequency` Hz); Nones when absent. `options` holds the two raw values."""
    config = config if isinstance(config, Mapping) else {}
    duration, frequency = config.get("duration"), config.get("policy_frequency")
    return (None if duration is None else float(duration),
            1.0 / float(frequency) if frequency else None,
            {"duration": duration, "policy_frequency": frequency})


@runtime_checkable
class SceneSource(Protocol):
    """The scene, the observed rows, the observation layout and drawing (module docstring)."""

    def glk_scene(self) -> Scene:
        """The `Scene` now; ids stable across steps."""
        ...

    def glk_observed(self, count: int, observation: Any = None) -> ObservedRows:
        """Ids behind the first `count` rows of `observation` (the env's last one); with
        `count` above the observation's rows, the next vehicles it would have listed."""
        ...

    def glk_layout(self) -> ObservationLayout:
        """Default: relative positions normalised to +-200 m, clipped; no duration."""
        return ObservationLayout()

    def glk_pixel_map(self) -> Callable[[np.ndarray], np.ndarray] | None:
        """Default: None (the wrapper's `render` returns the env's frame unchanged)."""
        return None

    def glk_hidden_ids(self, scene: Scene) -> np.ndarray:
        """Default: none hidden."""
        return np.zeros(0, dtype=np.int64)


class _HookSource(SceneSource):
    """An env with the older hooks `glk_scene()` and `glk_observed_ids([count])` (and
    optionally `world_to_pixel`, `glk_crashed_ids`, a `config` dict) as a `SceneSource`."""

    def __init__(self, env: Any) -> None:
        self.env = env
        self._take_count = "count" in inspect.signature(env.glk_observed_ids).parameters

    def glk_scene(self) -> Scene:
        return self.env.glk_scene()  # type: ignore[no-any-return]

    def glk_observed(self, count: int, observation: Any = None) -> ObservedRows:
        ids = self.env.glk_observed_ids(count) if self._take_count else \
            self.env.glk_observed_ids()
        return ObservedRows(np.asarray(ids, dtype=np.int64).reshape(-1)[:count])

    def glk_layout(self) -> ObservationLayout:
        duration, step, options = timing_of(getattr(self.env, "config", None))
        return ObservationLayout(duration_s=duration, step_s=step, options=options)

    def glk_pixel_map(self) -> Callable[[np.ndarray], np.ndarray] | None:
        to_pixel = getattr(self.env, "world_to_pixel", None)
        return to_pixel if callable(to_pixel) else None

    def glk_hidden_ids(self, scene: Scene) -> np.ndarray:
        crashed = getattr(self.env, "glk_crashed_ids", None)
        return np.asarray(crashed() if callable(crashed) else [], dtype=np.int64).reshape(-1)


def resolve_source(env: gym.Env, source: Any = None, adapter: Any = None) -> SceneSource:
    """The `SceneSource` of an env: `source` when given, else `env.unwrapped` when it is one,
    else its older `glk_scene`/`glk_observed_ids` hooks, else highway-env's adapter
    (`HighwaySource`, which uses `adapter` as its scene adapter when given).

    Raises:
        ValueError: `source` lacks the `SceneSource` methods, or both `source` and `adapter`.
    """
    if source is not None:
        if adapter is not None:
            raise ValueError("pass either source= (a SceneSource) or adapter= (a highway-env "
                             "scene adapter), not both")
        if not isinstance(source, SceneSource):
            raise ValueError(f"source must have the SceneSource methods (glk_scene, "
                             f"glk_observed, glk_layout, glk_pixel_map, glk_hidden_ids); "
                             f"got {type(source).__name__} (subclass SceneSource for defaults)")
        return source
    base = env.unwrapped
    if adapter is None and isinstance(base, SceneSource):
        return base
    if adapter is None and callable(getattr(base, "glk_scene", None)) and callable(
            getattr(base, "glk_observed_ids", None)):
        return _HookSource(base)
    from glk_env.wrappers.highway import HighwaySource

    return HighwaySource(env, adapter=adapter)
