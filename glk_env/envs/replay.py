"""`CitySimReplayEnv`: a recording replayed as a gymnasium env with highway-env's face.

`gym.make("glk_env/CitySimReplay-v0", config={...})`; `default_config()` (classmethod) and
`configure(config)` as highway-env (unknown keys raise ValueError listing the valid ones; a
new config applies at the next `reset`).

Time. One env step is `1 / policy_frequency` s and advances the recording by
`fps / policy_frequency` frames, which must be an integer (e.g. 30 fps CitySim with 5, 10 or
15 Hz; 10 fps AV2 with 5 or 10 Hz): replayed vehicles sit exactly on logged rows, no
interpolation. The ego (Continuous / DiscreteMetaAction) and reactive agents are integrated
at `simulation_frequency` (default: `policy_frequency`, an integer multiple of it); replayed
vehicles, collisions and rewards are evaluated at policy steps.

Episode. `reset(seed=...)` draws an ego among the agents with at least `min_ego_track_s` of
track (or takes `config["ego"]`) and a start frame: with `start="random"` a random logged
frame of the ego that leaves `min_ego_track_s` of track (the first frame is one of them),
with `start="first"` the ego's first frame. The same seed gives the same episode.

Ego modes (`config["action"]`, see `glk_env.envs.actions`):
- "LogReplay" (default): the ego's position, velocity and heading equal its logged row at
  every step; the action space is `Discrete(1)` and the action is ignored.
- "ContinuousAction": (acceleration, steering) with highway-env's kinematic bicycle model from
  the ego's logged initial state.
- "DiscreteMetaAction": highway-env's meta-actions on the `LaneMap` lanes (needs lanes).

Other vehicles: replayed from the log (`reactive=False`) or, with `reactive="idm"`, moved along
their logged paths with IDM speeds reacting to the ego and each other (`glk_env.envs.reactive`).
In every mode the ego's own logged rows are never shown as another vehicle.

Reward (highway-env style; per-term values in `info["rewards"]`):
- `high_speed_reward`: forward speed (speed times the cosine of the angle between the ego's
  heading and its logged route) mapped linearly from `reward_speed_range` to [0, 1], clipped.
- `progress_reward`: arc length gained along the ego's logged route this step divided by
  `reward_speed_range[1] / policy_frequency`, clipped to [0, 1].
- `collision_reward`: 1 when the ego's box overlaps another vehicle's box (vectorised SAT on
  oriented boxes from the logged length and width, 5 m x 2 m where unknown).
- `offroad_reward`: 1 when the ego is farther than its nearest lane's width from that lane's
  centre line (never without a LaneMap).
The reward is `sum(config[name] * value)`: 0 for a stopped car, up to 0.5 per step at speed
(5-12 m/s by default: urban traffic), -5 for a collision or leaving the road. With
`normalize_reward` (off by default, see `default_config`) it is mapped linearly from
`[sum of negative weights, sum of positive weights]` to [0, 1] as highway-env does.

End. `terminated` on collision (when `collision_terminal`; its default None means "except in
LogReplay", where an overlap is the data's, not the agent's: recorded boxes do touch at busy
intersections; the reward and `info["crashed"]` still report such an overlap, as they describe
the logged drive), or off-road when `offroad_terminal`; `truncated` at `duration` s, at the end of
the ego's log (LogReplay), at the end of the recording (other modes), or when the ego leaves
the map through the end of a lane that has no successor (that is not off-road).
`info`: `speed`, `crashed`, `action`, `rewards`, `ego_id`, `time`.

Prediction hooks (for `glk_env.wrappers.PredictionWrapper`): `glk_scene()` (all vehicles now,
ego first, with `history_s` of history at the policy step), `glk_observed_ids()`,
`glk_ego_id()`, `observation_type` (highway-env's Kinematics attributes), `time`, `dt`,
and `world_to_pixel(xy)` for the last rendered frame.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from numba import njit

from glk_env.data.recording import Recording
from glk_env.envs.actions import (
    ContinuousAction,
    DiscreteMetaAction,
    LaneFollower,
    LogReplayAction,
    bicycle_step,
    make_action_type,
    side_lanes,
)
from glk_env.envs.collision import boxes_overlap, fill_sizes
from glk_env.envs.observation import KinematicsObservation
from glk_env.envs.reactive import ReactiveTraffic
from glk_env.geometry import kernels
from glk_env.geometry.lane_map import LaneMap
from glk_env.geometry.map_index import MapIndex
from glk_env.geometry.projection import lane_segment_pack, project_onto_map
from glk_env.predictors.params import check_flag
from glk_env.scene import AgentHistory, Scene
from glk_env.wrappers.source import ObservationLayout, ObservedRows

__all__ = ["CitySimReplayEnv"]

_REWARD_TERMS = ("collision_reward", "offroad_reward", "high_speed_reward", "progress_reward")


def _load_recording(source: Any, fps: float | None, lanes: Any) -> Recording:
    """The config's `recording` (path, Recording or None) as a Recording."""
    if isinstance(source, Recording):
        return source
    if source is None:
        try:
            from glk_env.data.synthetic import default_recording_paths

            csv, lanes_path = default_recording_paths()
        except (ImportError, FileNotFoundError) as err:
            raise ValueError(
                f"config['recording'] is None but the embedded default recording is not "
                f"available ({err}); pass a file path or a Recording"
            ) from None
        return _load_path(Path(csv), fps, lanes if lanes is not None else Path(lanes_path))
    if isinstance(source, (str, Path)):
        path = Path(source)
        if not path.is_file():
            raise ValueError(f"config['recording']: no such file {str(path)!r}")
        return _load_path(path, fps, lanes)
    raise ValueError(
        f"config['recording'] must be a path, a Recording or None, got {type(source).__name__}"
    )


def _load_path(path: Path, fps: float | None, lanes: Any) -> Recording:
    try:
        from glk_env.data.io import load_recording
    except ImportError:
        pass
    else:
        return load_recording(path, fps=fps, lanes=lanes)
    from glk_env.data.citysim import read_citysim

    kwargs: dict[str, Any] = {} if fps is None else {"fps": fps}
    return read_citysim(path, lanes=_load_lanes(lanes), **kwargs)


def _load_lanes(lanes: Any) -> LaneMap | None:
    """`config['lanes']` for an in-memory Recording: a LaneMap, a glk-lanes/1 file or None."""
    if lanes is None or isinstance(lanes, LaneMap):
        return lanes
    if isinstance(lanes, (str, Path)):
        path = Path(lanes)
        if not path.is_file():
            raise ValueError(f"config['lanes']: no such file {str(path)!r}")
        from glk_env.data.lanes_json import read_lanes

        return read_lanes(path)
    raise ValueError(
        f"config['lanes'] must be a path, a LaneMap or None, got {type(lanes).__name__}"
    )


def _route_pack(poly: np.ndarray, cum: np.ndarray) -> tuple[np.ndarray, ...]:
    """The ego's logged route `poly [K, 2]` (cumulative length `cum [K]` m) packed for the
    projection kernels: `(ax, ay, ux, uy, ln, s0)`, `[K - 1]` each (zero-length segments
    get a zero tangent, so their distance is the distance to their start)."""
    d = np.diff(poly, axis=0)
    ln = np.hypot(d[:, 0], d[:, 1])
    u = np.where(ln[:, None] > 0, d / np.where(ln > 0, ln, 1.0)[:, None], 0.0)
    flat = [poly[:-1, 0], poly[:-1, 1], u[:, 0], u[:, 1], ln, cum[:-1]]
    return tuple(np.ascontiguousarray(a, dtype=np.float64) for a in flat)


def _project_polyline(
    poly: np.ndarray, pack: tuple[np.ndarray, ...], p: np.ndarray, near: int, heading: float
) -> tuple[float, float, int]:
    """Project point `p [2]` on the route `poly [K, 2]` (`pack = _route_pack(poly, cum)`).

    Searches segments `near - 10 .. near + 59` first (the route is followed forwards) and the
    whole line when the window's best is farther than 10 m (`kernels.project_point`, exact
    ties to the lower index; the arc length is clamped to the chosen segment: no
    extrapolation past the route's ends). Returns (arc length m, segment heading rad,
    segment index); `heading` is kept on zero-length segments.
    """
    k = poly.shape[0] - 1
    if k < 1:
        return 0.0, heading, 0
    ax, ay, ux, uy, ln, s0 = pack
    px, py = float(p[0]), float(p[1])
    lo, hi = max(near - 10, 0), min(near + 60, k) - 1  # the window's first / last segment
    s, _, f, dist = kernels.project_point(px, py, ax, ay, ux, uy, ln, s0, 0, k - 1, lo + 1,
                                          hi - lo, kernels.LOWER_INDEX_TIES)
    if not dist <= 10.0:
        s, _, f, dist = kernels.project_point(px, py, ax, ay, ux, uy, ln, s0, 0, k - 1, 0, -1,
                                              kernels.LOWER_INDEX_TIES)
    s = min(max(s, s0[f]), s0[f] + ln[f])
    if ln[f] > 0:
        heading = float(np.arctan2(poly[f + 1, 1] - poly[f, 1], poly[f + 1, 0] - poly[f, 0]))
    return float(s), heading, int(f)


@njit(cache=True, nogil=True)
def _road_status(
    px: float, py: float, ax: np.ndarray, ay: np.ndarray, ux: np.ndarray, uy: np.ndarray,
    ln: np.ndarray, width: np.ndarray, open_end: np.ndarray,
) -> int:
    """0 on a lane (within its width of a centre line), 1 past an open lane end (within the
    width of the line extended past the end), else 2 (`_RoadCheck`'s codes)."""
    past = False
    for g in range(ax.shape[0]):
        rx, ry, along, d2 = kernels.clamped_sq_distance(px, py, ax[g], ay[g], ux[g], uy[g],
                                                        ln[g])
        if np.sqrt(d2) <= width[g]:
            return 0
        past = past or (open_end[g] and along > ln[g] and abs(ux[g] * ry - uy[g] * rx) <= width[g])
    return 1 if past else 2


@njit(cache=True, nogil=True)
def _within(
    px: float, py: float, ax: np.ndarray, ay: np.ndarray, ux: np.ndarray, uy: np.ndarray,
    ln: np.ndarray, radius: float,
) -> np.ndarray:
    """`[S]` bool, segments closer than `radius` m (clamped distance)."""
    keep = np.empty(ax.shape[0], np.bool_)
    for g in range(ax.shape[0]):
        d2 = kernels.clamped_sq_distance(px, py, ax[g], ay[g], ux[g], uy[g], ln[g])[3]
        keep[g] = np.sqrt(d2) < radius
    return keep


class _RoadCheck:
    """Where is a point: on a lane (within its width of a centre line), past an open lane end
    (a lane without successors, i.e. the edge of the map), or off the road. Local cache.

    Segments within `radius` m of the last refresh point are kept; the cache is refreshed when
    the point moved more than `radius / 2` from it, so every segment that can be within a lane
    width of the point (< radius / 2) is in the cache. Distances from the projection kernel.
    """

    ON_ROAD, PAST_MAP_END, OFF_ROAD = 0, 1, 2

    def __init__(self, lanes: LaneMap, radius: float = 80.0):
        self.radius = float(max(radius, 4.0 * float(lanes.widths.max(initial=0.0))))
        no_succ = np.array([len(s) == 0 for s in lanes.successors], dtype=bool)
        pk = lane_segment_pack(lanes)
        self._all = (pk.ax, pk.ay, pk.ux, pk.uy, pk.ln,
                     np.ascontiguousarray(lanes.widths[lanes.seg_lane], dtype=np.float64),
                     np.ascontiguousarray(lanes.seg_last & no_succ[lanes.seg_lane]))
        self._centre = np.full(2, np.inf)
        self._sub = tuple(x[:0] for x in self._all)

    def status(self, p: np.ndarray) -> int:
        px, py = float(p[0]), float(p[1])
        if np.hypot(*(p - self._centre)) > 0.5 * self.radius:
            keep = _within(px, py, *self._all[:5], self.radius)
            self._sub = tuple(np.ascontiguousarray(x[keep]) for x in self._all)
            self._centre = p.copy()
        return int(_road_status(px, py, *self._sub))


class CitySimReplayEnv(gym.Env):
    """Replay of a recorded (CitySim, AV2 or synthetic) traffic file; see the module docstring.

    Args:
        config: overrides of `default_config()`.
        render_mode: None, "rgb_array" (frames `(screen_height, screen_width, 3)` uint8) or
            "human" (a pygame window; off-screen, with a warning, without a display).
    """

    # not a ClassVar: gym.Env declares an instance attribute, and `_build` sets it per env
    metadata: dict[str, Any] = {"render_modes": ["human", "rgb_array"], "render_fps": 10}  # noqa: RUF012
    _reactive_rows: np.ndarray  # recording rows of the reactive vehicles (`_make_scene`)

    def __init__(self, config: Mapping[str, Any] | None = None, render_mode: str | None = None):
        super().__init__()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode {render_mode!r} is not one of {self.metadata['render_modes']}"
            )
        self.render_mode = render_mode
        self.config: dict[str, Any] = self.default_config()
        self.configure(config or {})
        self._renderer: Any = None
        self._build()
        self._ego_id = int(self._eligible[0]) if self._eligible.size else -1
        self._current = Scene.empty(self.lanes)

    # ------------------------------------------------------------------ config
    @classmethod
    def default_config(cls) -> dict[str, Any]:
        """The default configuration (a fresh dict)."""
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

    def configure(self, config: Mapping[str, Any]) -> None:
        """Update the config (applies at the next `reset`); ValueError on unknown or bad keys."""
        if not isinstance(config, Mapping):
            raise ValueError(f"config must be a dict, got {type(config).__name__}")
        valid = self.default_config()
        unknown = sorted(set(config) - set(valid))
        if unknown:
            raise ValueError(f"unknown config keys {unknown}; valid keys: {sorted(valid)}")
        new = {**self.config, **config}
        self._validate(new)
        self.config = new
        self._dirty = True

    @staticmethod
    def _validate(cfg: dict[str, Any]) -> None:
        def positive(key: str, allow_zero: bool = False) -> None:
            v = cfg[key]
            ok = isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
            if not ok or not np.isfinite(v) or (v < 0 if allow_zero else v <= 0):
                raise ValueError(f"config[{key!r}] must be a number {'>=' if allow_zero else '>'}"
                                 f" 0, got {v!r}")

        positive("duration")
        positive("policy_frequency")
        positive("min_ego_track_s", allow_zero=True)
        positive("history_s", allow_zero=True)
        positive("scaling")
        for key in ("screen_width", "screen_height"):
            v = cfg[key]
            if not isinstance(v, (int, np.integer)) or v < 16:
                raise ValueError(f"config[{key!r}] must be an int >= 16 pixels, got {v!r}")
        if cfg["simulation_frequency"] is not None:
            positive("simulation_frequency")
            ratio = cfg["simulation_frequency"] / cfg["policy_frequency"]
            if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
                raise ValueError(
                    f"config['simulation_frequency'] = {cfg['simulation_frequency']!r} must be an "
                    f"integer multiple of config['policy_frequency'] = {cfg['policy_frequency']!r}"
                )
        if cfg["fps"] is not None:
            positive("fps")
        ego = cfg["ego"]
        is_id = isinstance(ego, (int, np.integer)) and not isinstance(ego, bool)
        if not (ego == "random" or is_id):
            raise ValueError(f"config['ego'] must be 'random' or an agent id (int), got {ego!r}")
        if cfg["start"] not in ("random", "first"):
            raise ValueError(f"config['start'] must be 'random' or 'first', got {cfg['start']!r}")
        if cfg["reactive"] not in (False, None, True, "idm"):
            raise ValueError(
                f"config['reactive'] must be False or 'idm' (True means 'idm'), "
                f"got {cfg['reactive']!r}"
            )
        rng = cfg["reward_speed_range"]
        numbers = (
            isinstance(rng, (list, tuple, np.ndarray))
            and len(rng) == 2
            and all(isinstance(v, (int, float, np.integer, np.floating))
                    and not isinstance(v, bool) and np.isfinite(v) for v in rng)
        )
        if not numbers or not float(rng[0]) < float(rng[1]):
            raise ValueError(f"config['reward_speed_range'] must be [lo, hi] m/s, got {rng!r}")
        for key in ("normalize_reward", "offroad_terminal"):
            check_flag(f"config[{key!r}]", cfg[key])
        if cfg["collision_terminal"] is not None and not isinstance(
            cfg["collision_terminal"], (bool, np.bool_)
        ):
            raise ValueError("config['collision_terminal'] must be True, False or None (the "
                             f"action type's default), got {cfg['collision_terminal']!r}")
        seed = cfg["seed"]
        if seed is not None and (not isinstance(seed, (int, np.integer)) or isinstance(seed, bool)
                                 or seed < 0):
            raise ValueError(f"config['seed'] must be None or an int >= 0, got {seed!r}")
        for key in _REWARD_TERMS:
            v = cfg[key]
            if not isinstance(v, (int, float, np.integer, np.floating)) or not np.isfinite(v):
                raise ValueError(f"config[{key!r}] must be a finite number, got {v!r}")
        KinematicsObservation.validate_config(cfg["observation"])
        make_action_type(cfg["action"])

    # ------------------------------------------------------------------ build
    def _build(self) -> None:
        cfg = self.config
        rec = _load_recording(cfg["recording"], cfg["fps"], cfg["lanes"])
        if cfg["fps"] is not None and abs(rec.fps - float(cfg["fps"])) > 1e-9:
            rec = Recording.from_columns(
                rec.name, float(cfg["fps"]), rec.frame, rec.agent, rec.x, rec.y, rec.vx, rec.vy,
                rec.heading, rec.length, rec.width, rec.agent_type, rec.lane_id, lanes=rec.lanes)
        if rec.num_rows == 0:
            raise ValueError(f"config['recording']: {rec.name} has no rows")
        # a file's lanes were attached by its loader; an in-memory Recording takes them here
        given = isinstance(cfg["recording"], Recording) and cfg["lanes"] is not None
        lanes = _load_lanes(cfg["lanes"]) if given else rec.lanes
        self.recording = rec
        self.lanes: LaneMap | None = lanes
        # the env's map index (built once per map; the env owns it)
        self.map_index: MapIndex | None = None if lanes is None else MapIndex.build(lanes)
        pf = float(cfg["policy_frequency"])
        ratio = rec.fps / pf
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise ValueError(
                f"config['policy_frequency'] = {cfg['policy_frequency']!r} Hz does not divide the "
                f"recording's {rec.fps} fps; choose a divisor of the frame rate "
                "(or set config['fps'])"
            )
        self._frames_per_step = round(ratio)
        sim = cfg["simulation_frequency"] or pf
        self._substeps = round(sim / pf)
        self.metadata = {**type(self).metadata, "render_fps": pf}
        # per-row sizes with highway-env's defaults where unknown
        size = fill_sizes(np.stack([rec.length, rec.width], axis=1))
        self._row_len, self._row_wid = size[:, 0].copy(), size[:, 1].copy()
        duration = rec.last_time(rec.agent_ids) - rec.first_time(rec.agent_ids)
        self._eligible = rec.agent_ids[duration >= float(cfg["min_ego_track_s"]) - 1e-9]
        ego = cfg["ego"]
        if ego != "random":
            if not np.any(rec.agent_ids == int(ego)):
                raise ValueError(
                    f"config['ego'] = {ego!r} is not an agent of {rec.name} "
                    f"(ids {rec.agent_ids[:5].tolist()}...)"
                )
        elif self._eligible.size == 0:
            raise ValueError(
                f"config['min_ego_track_s'] = {cfg['min_ego_track_s']!r}: no agent of {rec.name} "
                f"has that much track (longest {float(duration.max()):.2f} s)"
            )
        self.observation_type = KinematicsObservation(cfg["observation"], self._rng)
        self.action_type = make_action_type(cfg["action"])
        if isinstance(self.action_type, DiscreteMetaAction) and (
            lanes is None or lanes.num_segments == 0
        ):
            raise ValueError(
                "config['action'] DiscreteMetaAction needs lanes: set config['lanes'] or use a "
                "recording with a LaneMap"
            )
        self.observation_space = self.observation_type.space()
        self.action_space = self.action_type.space()
        self._road_check = (
            _RoadCheck(lanes) if lanes is not None and lanes.num_segments > 0 else None
        )
        self._reactive = ReactiveTraffic(rec) if cfg["reactive"] in (True, "idm") else None
        self._hist_len = max(2, round(float(cfg["history_s"]) * pf) + 1)
        a = rec.agent_ids.shape[0]
        self._hist_pos = np.zeros((self._hist_len, a, 2))
        self._hist_vel = np.zeros((self._hist_len, a, 2))
        self._hist_head = np.zeros((self._hist_len, a))
        self._hist_valid = np.zeros((self._hist_len, a), dtype=bool)
        self._dirty = False

    def _rng(self) -> np.random.Generator:
        return self.np_random

    @property
    def dt(self) -> float:
        """s, the duration of one env step (1 / policy_frequency)."""
        return 1.0 / float(self.config["policy_frequency"])

    # ------------------------------------------------------------------ reset
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is None and self.config["seed"] is not None and not getattr(self, "_seeded", False):
            seed = int(self.config["seed"])
        super().reset(seed=seed)
        self._seeded = True
        if options and "config" in options:
            self.configure(options["config"])
        if self._dirty:
            self._build()
        rec = self.recording
        cfg = self.config
        rng = self.np_random
        if cfg["ego"] == "random":
            self._ego_id = int(self._eligible[rng.integers(self._eligible.size)])
        else:
            self._ego_id = int(cfg["ego"])
        sl = rec.track_slice(self._ego_id)
        frames = rec.frame[sl]
        left = (frames[-1] - frames) / rec.fps
        ok = np.flatnonzero(left >= float(cfg["min_ego_track_s"]) - 1e-9)
        if cfg["start"] == "first" or ok.size == 0:
            k0 = 0
        else:
            k0 = int(ok[rng.integers(ok.size)])
        row0 = sl.start + k0
        self._f0 = int(frames[k0])
        self._ego_rows = sl
        self._ego_last_frame = int(frames[-1])
        self.steps = 0
        self.time = 0.0
        self._ego_pos = np.array([rec.x[row0], rec.y[row0]])
        self._ego_heading = float(rec.heading[row0])
        self._ego_speed = float(np.hypot(rec.vx[row0], rec.vy[row0]))
        self._ego_vel = np.array([rec.vx[row0], rec.vy[row0]])
        self._ego_size = np.array([self._row_len[row0], self._row_wid[row0]])
        route = np.stack([rec.x[sl], rec.y[sl]], axis=1)
        seg = np.hypot(*np.diff(route, axis=0).T) if route.shape[0] > 1 else np.zeros(0)
        self._route = route
        self._route_cum = np.concatenate([[0.0], np.cumsum(seg)])
        self._route_pack = _route_pack(route, self._route_cum)
        self._route_s, self._route_heading, self._route_i = _project_polyline(
            route, self._route_pack, self._ego_pos, k0, self._ego_heading)
        self._follower = None
        if isinstance(self.action_type, DiscreteMetaAction):
            assert self.lanes is not None
            self._follower = LaneFollower(self.lanes, self._ego_pos, self._ego_heading,
                                          self._ego_speed, self.action_type.target_speeds,
                                          float(self._ego_size[0]))
        self.action_type.last_action = (
            np.zeros(self.action_type.size, np.float32)  # action_space.shape == (size,)
            if isinstance(self.action_type, ContinuousAction) else 0
        )
        self._hist_valid[:] = False
        if self._reactive is not None:
            self._reactive.reset()
        self._crashed = False
        self._on_road = True
        self._past_map_end = False
        self._progress = 0.0
        self._current = self._make_scene(self._f0, sync=True)
        self._push_history()
        count = 1
        if self.lanes is not None and self.lanes.num_segments:
            lane = int(project_onto_map(self.lanes, self._ego_pos[None],
                                        index=self.map_index).lane[0])
            count = side_lanes(self.lanes, self._ego_pos, lane, index=self.map_index)[2]
        self.observation_type.reset(count)
        self._crashed = self._collides()
        self._on_road = self._check_on_road()
        obs = self.observation_type.observe(self._current, self.lanes)
        info = self._info(None)
        if self.render_mode == "human":
            self.render()
        return obs, info

    # ------------------------------------------------------------------ step
    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not hasattr(self, "_f0"):
            raise RuntimeError("call reset() before step()")
        at = self.action_type
        frame_next = self._f0 + (self.steps + 1) * self._frames_per_step
        sub_dt = self.dt / self._substeps
        if isinstance(at, LogReplayAction):
            rows, found = self.recording.rows_at(np.array([self._ego_id]), np.array([frame_next]))
            if found[0]:
                r = int(rows[0])
                rec = self.recording
                self._ego_pos = np.array([rec.x[r], rec.y[r]])
                self._ego_vel = np.array([rec.vx[r], rec.vy[r]])
                self._ego_heading = float(rec.heading[r])
                self._ego_speed = float(np.hypot(rec.vx[r], rec.vy[r]))
                self._ego_size = np.array([self._row_len[r], self._row_wid[r]])
            if self._reactive is not None:
                for _ in range(self._substeps):
                    self._step_reactive(sub_dt)
            at.last_action = action
        else:
            if isinstance(at, ContinuousAction):
                acc, steer = at.get_action(action)
                at.last_action = np.asarray(action, dtype=np.float32)
            else:
                assert self._follower is not None
                label = at.label(action)
                self._follower.act(label, self._ego_pos, self._ego_heading, self._ego_speed)
                at.last_action = int(np.asarray(action).reshape(-1)[0])
            speed_range = getattr(at, "speed_range", (-40.0, 40.0))
            for _ in range(self._substeps):
                if self._follower is not None:
                    acc, steer = self._follower.control(self._ego_pos, self._ego_heading,
                                                        self._ego_speed)
                if self._reactive is not None:
                    self._step_reactive(sub_dt)
                if self._crashed:  # highway-env: a crashed vehicle brakes, no steering
                    acc, steer = -1.0 * self._ego_speed, 0.0
                self._ego_pos, self._ego_heading, self._ego_speed = bicycle_step(
                    self._ego_pos, self._ego_heading, self._ego_speed, acc, steer,
                    float(self._ego_size[0]), sub_dt, speed_range)
            self._ego_vel = self._ego_speed * np.array(
                [np.cos(self._ego_heading), np.sin(self._ego_heading)])
        self.steps += 1
        self.time = self.steps * self.dt
        self._current = self._make_scene(frame_next, sync=True)
        self._push_history()
        s_prev = self._route_s
        self._route_s, self._route_heading, self._route_i = _project_polyline(
            self._route, self._route_pack, self._ego_pos, self._route_i, self._route_heading)
        self._progress = self._route_s - s_prev
        # highway-env's crashes are sticky; in LogReplay an overlap is only the current frame's
        sticky = self._crashed and not isinstance(at, LogReplayAction)
        self._crashed = sticky or self._collides()
        self._on_road = self._check_on_road()
        obs = self.observation_type.observe(self._current, self.lanes)
        rewards = self._rewards()
        reward = self._reward(rewards)
        collision_terminal = self.config["collision_terminal"]
        if collision_terminal is None:
            collision_terminal = not isinstance(self.action_type, LogReplayAction)
        terminated = bool(
            (self._crashed and collision_terminal)
            or (self.config["offroad_terminal"] and not self._on_road)
        )
        truncated = self._is_truncated()
        info = self._info(action, rewards)
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, truncated, info

    def _step_reactive(self, dt: float) -> None:
        assert self._reactive is not None
        lens = self._row_len[self._reactive_rows] if self._reactive_rows.size else np.zeros(0)
        keep = self._reactive.step(dt, lens, self._ego_pos, self._ego_heading, self._ego_speed,
                                   float(self._ego_size[0]))
        self._reactive_rows = self._reactive_rows[keep]

    def _is_truncated(self) -> bool:
        if self.time >= float(self.config["duration"]) - 1e-9 or self._past_map_end:
            return True
        frame_next = self._f0 + (self.steps + 1) * self._frames_per_step
        if isinstance(self.action_type, LogReplayAction):
            _, found = self.recording.rows_at(np.array([self._ego_id]), np.array([frame_next]))
            return not bool(found[0])
        return frame_next > int(self.recording.frames[-1])

    # ------------------------------------------------------------------ state
    def _make_scene(self, frame: int, sync: bool) -> Scene:
        """The vehicles at `frame` (ego first) as a Scene without history."""
        rec = self.recording
        rows = rec.rows_in_frame(frame)
        rows = rows[rec.agent[rows] != self._ego_id]
        ids = rec.agent[rows]
        pos = np.empty((rows.size + 1, 2))
        vel = np.empty((rows.size + 1, 2))
        head = np.empty(rows.size + 1)
        if self._reactive is not None:
            if sync:
                self._reactive.sync(rows)
                keep = ~self._reactive.finished[self._reactive.paths.agent_index(ids)]
                rows, ids = rows[keep], ids[keep]
                self._reactive_rows = rows
                pos = pos[: rows.size + 1]
                vel = vel[: rows.size + 1]
                head = head[: rows.size + 1]
            _, rpos, rhead, rspeed = self._reactive.state()
            pos[1:] = rpos
            head[1:] = rhead
            vel[1:, 0] = rspeed * np.cos(rhead)
            vel[1:, 1] = rspeed * np.sin(rhead)
        else:
            pos[1:, 0] = rec.x[rows]
            pos[1:, 1] = rec.y[rows]
            vel[1:, 0] = rec.vx[rows]
            vel[1:, 1] = rec.vy[rows]
            head[1:] = rec.heading[rows]
        pos[0] = self._ego_pos
        vel[0] = self._ego_vel
        head[0] = self._ego_heading
        size = np.empty((rows.size + 1, 2))
        size[0] = self._ego_size
        size[1:, 0] = self._row_len[rows]
        size[1:, 1] = self._row_wid[rows]
        return Scene(
            ids=np.concatenate([[self._ego_id], ids]).astype(np.int64),
            position=pos, velocity=vel, heading=head, size=size,
            valid=np.ones(rows.size + 1, dtype=bool), time=frame / rec.fps, lanes=self.lanes,
        )

    def _simulated(self) -> np.ndarray:
        """`[M]` bool over the current scene's rows: states that come from the simulation."""
        sim = np.zeros(self._current.num_agents, dtype=bool)
        sim[0] = not isinstance(self.action_type, LogReplayAction)
        if self._reactive is not None:
            sim[1:] = True
        return sim

    def _push_history(self) -> None:
        slot = self.steps % self._hist_len
        self._hist_valid[slot] = False
        sim = self._simulated()
        if not sim.any():
            return
        sc = self._current
        k = np.searchsorted(self.recording.agent_ids, sc.ids[sim])
        self._hist_pos[slot, k] = sc.position[sim]
        self._hist_vel[slot, k] = sc.velocity[sim]
        self._hist_head[slot, k] = sc.heading[sim]
        self._hist_valid[slot, k] = True

    def _collides(self) -> bool:
        return self._overlapping().size > 0

    def _overlapping(self) -> np.ndarray:
        """`[C]` rows of the current scene whose box overlaps the ego's (row 0)."""
        sc = self._current
        if sc.num_agents < 2:
            return np.zeros(0, dtype=np.int64)
        d = sc.position[1:] - sc.position[0]
        reach = 0.5 * (np.hypot(*sc.size[0]) + np.hypot(sc.size[1:, 0], sc.size[1:, 1]))
        near = np.flatnonzero(np.einsum("ij,ij->i", d, d) < reach * reach) + 1
        if near.size == 0:
            return near
        hit = boxes_overlap(sc.position[0], sc.heading[0], sc.size[0],
                            sc.position[near], sc.heading[near], sc.size[near])
        return near[np.asarray(hit, dtype=bool)]

    def _check_on_road(self) -> bool:
        """On road; sets `_past_map_end` when the ego drove out through an open lane end."""
        self._past_map_end = False
        if self._road_check is None:
            return True
        status = self._road_check.status(self._ego_pos)
        self._past_map_end = status == _RoadCheck.PAST_MAP_END
        return status == _RoadCheck.ON_ROAD or self._past_map_end

    # ------------------------------------------------------------------ reward
    def _rewards(self) -> dict[str, float]:
        lo, hi = (float(v) for v in self.config["reward_speed_range"])
        forward = self._ego_speed * math.cos(self._ego_heading - self._route_heading)
        return {
            "collision_reward": float(self._crashed),
            "offroad_reward": float(not self._on_road),
            "high_speed_reward": min(max((forward - lo) / (hi - lo), 0.0), 1.0),
            "progress_reward": min(max(self._progress / (hi * self.dt), 0.0), 1.0),
            "on_road_reward": float(self._on_road),
        }

    def _reward(self, rewards: dict[str, float]) -> float:
        cfg = self.config
        reward = sum(float(cfg[name]) * rewards[name] for name in _REWARD_TERMS)
        if cfg["normalize_reward"]:
            lo = sum(min(float(cfg[n]), 0.0) for n in _REWARD_TERMS)
            hi = sum(max(float(cfg[n]), 0.0) for n in _REWARD_TERMS)
            if hi > lo:
                reward = (reward - lo) / (hi - lo)
        return float(reward)

    def _info(self, action: Any, rewards: dict[str, float] | None = None) -> dict[str, Any]:
        return {
            "speed": self._ego_speed,
            "crashed": self._crashed,
            "action": action,
            "rewards": rewards if rewards is not None else self._rewards(),
            "ego_id": self._ego_id,
            "time": self.time,
        }

    # ------------------------------------------------------------------ prediction hooks
    def glk_ego_id(self) -> int:
        """The ego's agent id in the recording."""
        return int(self._ego_id)

    def glk_crashed_ids(self) -> np.ndarray:
        """`[C]` int64 agent ids of the vehicles in a crash now: when the ego has crashed, the
        ego and the vehicles its box overlaps; empty otherwise (renderers draw no predicted
        future for them)."""
        if not self._crashed:
            return np.zeros(0, dtype=np.int64)
        rows = np.r_[0, self._overlapping()].astype(np.int64)
        return np.asarray(self._current.ids, dtype=np.int64)[rows]

    def glk_observed_ids(self, count: int | None = None) -> np.ndarray:
        """`[vehicles_count]` int64 agent ids of the last observation's rows (ego first, -1 pad).

        With `count` > vehicles_count, `[count]`: those rows, then the next vehicles the
        observation would have listed with more rows (as highway-env's `close_objects_to`
        with a larger count), -1 padded.
        """
        ids = self.observation_type.observed_ids.copy()
        if count is None or count <= ids.size:
            return ids if count is None else ids[:count]
        out = np.full(count, -1, dtype=np.int64)
        out[: ids.size] = ids
        if ids.size and np.all(ids >= 0) and self._current.num_agents:
            rows = self.observation_type.select(self._current, count)
            more = self._current.ids[rows]
            more = more[~np.isin(more, ids)][: count - ids.size]
            out[ids.size : ids.size + more.size] = more
        return out

    # SceneSource (glk_env.wrappers.source): the wrapper reads the env through these four
    def glk_observed(self, count: int, observation: Any = None) -> ObservedRows:
        """`glk_observed_ids(count)` (the observation's rows, then the next nearest)."""
        return ObservedRows(self.glk_observed_ids(count))

    def glk_layout(self) -> ObservationLayout:
        """The Kinematics observation's options, `duration` and `policy_frequency`."""
        return ObservationLayout.from_kinematics(self.observation_type, self.config)

    def glk_pixel_map(self) -> Callable[[np.ndarray], np.ndarray] | None:
        """`world_to_pixel` once a frame was rendered, else None."""
        return None if self._renderer is None else self.world_to_pixel

    def glk_hidden_ids(self, scene: Scene) -> np.ndarray:
        """`glk_crashed_ids()`: no predicted future is drawn for a crash."""
        return self.glk_crashed_ids()

    def glk_scene(self) -> Scene:
        """All vehicles present now (ego first) with `history_s` of history at dt = 1 / pf.

        Replayed vehicles' history comes from the log; the ego's (unless LogReplay) and the
        reactive agents' from their simulated states since the reset, and from the log before.
        """
        if not hasattr(self, "_f0"):
            raise RuntimeError("call reset() before glk_scene()")
        sc = self._current
        rec = self.recording
        h = self._hist_len
        back = np.arange(h - 1, -1, -1)  # steps back, oldest first
        frames = self._f0 + (self.steps - back) * self._frames_per_step
        rows, found = rec.rows_at(sc.ids[:, None], frames[None, :])
        pos = np.stack([rec.x[rows], rec.y[rows]], axis=-1)
        vel = np.stack([rec.vx[rows], rec.vy[rows]], axis=-1)
        head = rec.heading[rows].copy()
        valid = found.copy()
        sim = self._simulated()
        if sim.any():
            k = np.searchsorted(rec.agent_ids, sc.ids[sim])
            steps_back = self.steps - back
            in_ep = steps_back >= 0
            slots = np.where(in_ep, steps_back, 0) % h
            hv = self._hist_valid[slots][:, k].T & in_ep[None, :]  # [M, H]
            hp = np.transpose(self._hist_pos[slots][:, k], (1, 0, 2))
            hvel = np.transpose(self._hist_vel[slots][:, k], (1, 0, 2))
            hh = self._hist_head[slots][:, k].T
            # in-episode steps of simulated agents come from the simulation only
            sub_valid = np.where(in_ep[None, :], hv, valid[sim])
            pos[sim] = np.where(hv[..., None], hp, pos[sim])
            vel[sim] = np.where(hv[..., None], hvel, vel[sim])
            head[sim] = np.where(hv, hh, head[sim])
            valid[sim] = sub_valid
        pos = np.where(valid[..., None], pos, sc.position[:, None, :])
        vel = np.where(valid[..., None], vel, 0.0)
        head = np.where(valid, head, sc.heading[:, None])
        pos[:, -1], vel[:, -1], head[:, -1] = sc.position, sc.velocity, sc.heading
        valid[:, -1] = True
        history = AgentHistory(position=pos, velocity=vel, heading=head, valid=valid, dt=self.dt)
        return dataclasses.replace(sc, history=history)

    # ------------------------------------------------------------------ render
    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode to gym.make")
            return None
        frame = self._render_frame()
        if self.render_mode == "human":
            self._renderer.show(frame, float(self.metadata["render_fps"]))
            return None
        return frame

    def _render_frame(self) -> np.ndarray:
        if self._renderer is None:
            from glk_env.envs.render import TopDownRenderer

            self._renderer = TopDownRenderer(
                self.config["screen_width"], self.config["screen_height"], self.config["scaling"])
        reactive_ids = (self.recording.agent_ids[self._reactive.k]
                        if self._reactive is not None else None)
        return self._renderer.render(self._current, self.lanes, self._crashed, reactive_ids)

    def world_to_pixel(self, xy: np.ndarray) -> np.ndarray:
        """World points `[N, 2]` m -> pixel `(col, row)` `[N, 2]` of the last rendered frame."""
        if self._renderer is None:
            raise RuntimeError("world_to_pixel needs a rendered frame; call render() first")
        return self._renderer.world_to_pixel(xy)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
