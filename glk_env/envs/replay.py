"""`CitySimReplayEnv`: a recording replayed as a gymnasium env with highway-env's face.

`gym.make("glk_env/CitySimReplay-v0", config={...})`; `default_config()` (classmethod) and
`configure(config)` as highway-env (unknown keys raise ValueError listing the valid ones; a
new config applies at the next `reset`).

Time. One env step is `1 / policy_frequency` s and advances the recording by
`fps / policy_frequency` frames, which must be an integer (e.g. 30 fps CitySim with 5, 10 or
15 Hz; 10 fps AV2 with 5 or 10 Hz): replayed vehicles sit exactly on logged rows, no
interpolation. The ego (Continuous / DiscreteMetaAction) and reactive agents are integrated
at `simulation_frequency` (default: `policy_frequency`, an integer multiple of it); replayed
vehicles, collisions and rewards are evaluated at policy steps. The DiscreteMetaAction lane
follower is highway-env's controller, tuned for its 15 Hz simulation: below 10 Hz set
`simulation_frequency` to 10 or more, or the ego weaves (at 2 Hz unstepped: heading changes of
1.3 rad per step, IDM followers losing it as their leader; docs/rl.md).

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

from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym
import numpy as np

from glk_env.envs.actions import (
    ContinuousAction,
    DiscreteMetaAction,
    LaneFollower,
    LogReplayAction,
    make_action_type,
    side_lanes,
)
from glk_env.envs.collision import ego_overlaps, fill_sizes
from glk_env.envs.config import default_config, merged_config
from glk_env.envs.ego import EgoState
from glk_env.envs.loading import eligible_egos, frames_per_step, load_replay_data
from glk_env.envs.observation import KinematicsObservation
from glk_env.envs.reactive import ReactiveTraffic
from glk_env.envs.reward import reward_terms, weighted_reward
from glk_env.envs.road import RoadCheck
from glk_env.envs.route import LoggedRoute
from glk_env.envs.traffic import Traffic, replay_history
from glk_env.geometry.lane_map import LaneMap
from glk_env.geometry.map_index import MapIndex
from glk_env.geometry.projection import project_onto_map
from glk_env.history import HistoryBuffer
from glk_env.scene import Scene
from glk_env.wrappers.source import ObservationLayout, ObservedRows

__all__ = ["CitySimReplayEnv"]


class CitySimReplayEnv(gym.Env):
    """Replay of a recorded (CitySim, AV2 or synthetic) traffic file; see the module docstring.

    The parts: the config (`glk_env.envs.config`), the recording (`loading`), the ego's state
    and dynamics (`ego.EgoState`), its logged route (`route`), the other vehicles (`traffic`),
    collisions (`collision`), the road check (`road`), the reward (`reward`), the observation
    (`observation`), actions (`actions`), the history ring (`glk_env.history`) and rendering
    (`render`). `reset` and `step` call them in order.

    Args:
        config: overrides of `default_config()`.
        render_mode: None, "rgb_array" (frames `(screen_height, screen_width, 3)` uint8) or
            "human" (a pygame window; off-screen, with a warning, without a display).
    """

    # not a ClassVar: gym.Env declares an instance attribute, and `_build` sets it per env
    metadata: dict[str, Any] = {"render_modes": ["human", "rgb_array"], "render_fps": 10}  # noqa: RUF012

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
        """The default configuration (a fresh dict, `glk_env.envs.config.default_config`)."""
        return default_config()

    def configure(self, config: Mapping[str, Any]) -> None:
        """Update the config (applies at the next `reset`); ValueError on unknown or bad keys."""
        self.config = merged_config(self.config, config, self.default_config())
        self._dirty = True

    # ------------------------------------------------------------------ build
    def _build(self) -> None:
        """The parts a config makes: recording, lanes, spaces, traffic, road check, ring."""
        cfg = self.config
        rec, lanes = load_replay_data(cfg)
        self.recording = rec
        self.lanes: LaneMap | None = lanes
        # the env's map index (built once per map; the env owns it)
        self.map_index: MapIndex | None = None if lanes is None else MapIndex.build(lanes)
        pf = float(cfg["policy_frequency"])
        self._frames_per_step = frames_per_step(rec.fps, cfg["policy_frequency"])
        self._substeps = round((cfg["simulation_frequency"] or pf) / pf)
        self.metadata = {**type(self).metadata, "render_fps": pf}
        self._eligible = eligible_egos(rec, cfg["ego"], cfg["min_ego_track_s"])
        self._build_spaces(lanes)
        self._road_check = (
            RoadCheck(lanes) if lanes is not None and lanes.num_segments > 0 else None
        )
        # per-row sizes with highway-env's defaults where unknown
        sizes = fill_sizes(np.stack([rec.length, rec.width], axis=1))
        reactive = ReactiveTraffic(rec) if cfg["reactive"] in (True, "idm") else None
        self._traffic = Traffic(rec, sizes, reactive)
        # simulated states by recording agent row (`_record_history`), one step = 1 / pf
        self._ring = HistoryBuffer(max(2, round(float(cfg["history_s"]) * pf) + 1),
                                   rec.agent_ids.shape[0], 1.0 / pf)
        self._dirty = False

    def _build_spaces(self, lanes: LaneMap | None) -> None:
        cfg = self.config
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
        self._start_episode(self._draw_episode())
        self._current = self._traffic.scene(self._f0, self._ego_id, self._ego, self.lanes)
        self._record_history()
        self.observation_type.reset(self._side_lane_count())
        self._crashed = self._collides()
        self._on_road = self._check_on_road()
        obs = self.observation_type.observe(self._current, self.lanes)
        info = self._info(None)
        if self.render_mode == "human":
            self.render()
        return obs, info

    def _draw_episode(self) -> int:
        """Draw the ego and its start frame (`np_random`); returns the ego's first row."""
        rec, cfg, rng = self.recording, self.config, self.np_random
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
        self._f0 = int(frames[k0])
        self.steps = 0
        self.time = 0.0
        return sl.start + k0

    def _start_episode(self, row0: int) -> None:
        """The ego at its logged row `row0`, its route and controller; everything else fresh."""
        rec, at = self.recording, self.action_type
        self._ego = EgoState.from_log(rec, row0, self._traffic.sizes[row0])
        self._route = LoggedRoute.of_track(rec, self._ego_id, row0, self._ego.position,
                                           self._ego.heading)
        self._follower: LaneFollower | None = None
        if isinstance(at, DiscreteMetaAction):
            assert self.lanes is not None
            ego = self._ego
            self._follower = LaneFollower(self.lanes, ego.position, ego.heading, ego.speed,
                                          at.target_speeds, ego.length)
        at.last_action = (
            np.zeros(at.size, np.float32)  # action_space.shape == (size,)
            if isinstance(at, ContinuousAction) else 0
        )
        self._ring.clear()
        self._traffic.reset()
        self._crashed = False
        self._on_road = True
        self._past_map_end = False
        self._progress = 0.0

    def _side_lane_count(self) -> int:
        """Lanes side by side with the ego's (1 without lanes): the observation's y range."""
        if self.lanes is None or not self.lanes.num_segments:
            return 1
        pos = self._ego.position
        lane = int(project_onto_map(self.lanes, pos[None], index=self.map_index).lane[0])
        return side_lanes(self.lanes, pos, lane, index=self.map_index)[2]

    # ------------------------------------------------------------------ step
    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not hasattr(self, "_f0"):
            raise RuntimeError("call reset() before step()")
        self._drive(action)
        self.steps += 1
        self.time = self.steps * self.dt
        self._current = self._traffic.scene(self._frame(self.steps), self._ego_id, self._ego,
                                            self.lanes)
        self._record_history()
        self._progress = self._route.advance(self._ego.position)
        # highway-env's crashes are sticky; in LogReplay an overlap is only the current frame's
        sticky = self._crashed and not isinstance(self.action_type, LogReplayAction)
        self._crashed = sticky or self._collides()
        self._on_road = self._check_on_road()
        obs = self.observation_type.observe(self._current, self.lanes)
        rewards = self._rewards()
        reward = weighted_reward(rewards, self.config)
        terminated = self._is_terminated()
        truncated = self._is_truncated()
        info = self._info(action, rewards)
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, truncated, info

    def _frame(self, step: int) -> int:
        """The recording frame of env step `step` of this episode."""
        return self._f0 + step * self._frames_per_step

    def _drive(self, action: Any) -> None:
        """Move the ego and the reactive traffic through one policy step, in
        `simulation_frequency / policy_frequency` sub-steps (the ego leads the traffic)."""
        at = self.action_type
        sub_dt = self.dt / self._substeps
        if isinstance(at, LogReplayAction):
            row = self.recording.row_of(self._ego_id, self._frame(self.steps + 1))
            if row >= 0:
                self._ego = EgoState.from_log(self.recording, row, self._traffic.sizes[row])
            for _ in range(self._substeps):
                self._traffic.step(sub_dt, self._ego)
            at.last_action = action
            return
        controls = self._controls(action)
        speed_range = getattr(at, "speed_range", (-40.0, 40.0))
        for _ in range(self._substeps):
            acc, steer = controls()
            self._traffic.step(sub_dt, self._ego)
            if self._crashed:  # highway-env: a crashed vehicle brakes, no steering
                acc, steer = self._ego.crash_controls()
            self._ego = self._ego.bicycle_step(acc, steer, sub_dt, speed_range)

    def _controls(self, action: Any) -> Callable[[], tuple[float, float]]:
        """The ego's (acceleration m/s^2, steering rad) for each sub-step of `action`."""
        at = self.action_type
        if isinstance(at, ContinuousAction):
            acc, steer = at.get_action(action)
            at.last_action = np.asarray(action, dtype=np.float32)
            return lambda: (acc, steer)
        assert isinstance(at, DiscreteMetaAction) and self._follower is not None
        follower, ego = self._follower, self._ego
        follower.act(at.label(action), ego.position, ego.heading, ego.speed)
        at.last_action = int(np.asarray(action).reshape(-1)[0])
        return lambda: follower.control(self._ego.position, self._ego.heading, self._ego.speed)

    def _is_terminated(self) -> bool:
        """A collision (when `collision_terminal`, by default except in LogReplay) or leaving
        the road (when `offroad_terminal`)."""
        collision_terminal = self.config["collision_terminal"]
        if collision_terminal is None:
            collision_terminal = not isinstance(self.action_type, LogReplayAction)
        return bool(
            (self._crashed and collision_terminal)
            or (self.config["offroad_terminal"] and not self._on_road)
        )

    def _is_truncated(self) -> bool:
        if self.time >= float(self.config["duration"]) - 1e-9 or self._past_map_end:
            return True
        frame_next = self._frame(self.steps + 1)
        if isinstance(self.action_type, LogReplayAction):
            return self.recording.row_of(self._ego_id, frame_next) < 0
        return frame_next > int(self.recording.frames[-1])

    # ------------------------------------------------------------------ state
    def _simulated(self) -> np.ndarray:
        """`[M]` bool over the current scene's rows: states that come from the simulation."""
        return self._traffic.simulated(self._current,
                                       not isinstance(self.action_type, LogReplayAction))

    def _record_history(self) -> None:
        self._traffic.record(self._ring, self.steps, self._current, self._simulated())

    def _collides(self) -> bool:
        return ego_overlaps(self._current).size > 0

    def _check_on_road(self) -> bool:
        """On road; sets `_past_map_end` when the ego drove out through an open lane end."""
        if self._road_check is None:
            self._past_map_end = False
            return True
        on_road, self._past_map_end = self._road_check.on_road(self._ego.position)
        return on_road

    # ------------------------------------------------------------------ reward
    def _rewards(self) -> dict[str, float]:
        lo, hi = (float(v) for v in self.config["reward_speed_range"])
        return reward_terms(self._ego, self._route.heading, self._progress, self._crashed,
                            self._on_road, (lo, hi), self.dt)

    def _info(self, action: Any, rewards: dict[str, float] | None = None) -> dict[str, Any]:
        return {
            "speed": self._ego.speed,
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
        rows = np.r_[0, ego_overlaps(self._current)].astype(np.int64)
        return np.asarray(self._current.ids, dtype=np.int64)[rows]

    def glk_observed_ids(self, count: int | None = None) -> np.ndarray:
        """`[vehicles_count]` int64 agent ids of the last observation's rows (ego first, -1 pad).

        With `count` > vehicles_count, `[count]`: those rows, then the next vehicles the
        observation would have listed with more rows (as highway-env's `close_objects_to`
        with a larger count), -1 padded.
        """
        return self.observation_type.listed_ids(self._current, count)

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
        back = np.arange(self._ring.num_steps - 1, -1, -1)  # steps back, oldest first
        frames = self._f0 + (self.steps - back) * self._frames_per_step
        return replay_history(self.recording, self._current, self._ring, self._simulated(),
                              self.steps, frames, agents=self._traffic.agents)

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
        return self._renderer.render(self._current, self.lanes, self._crashed,
                                     self._traffic.reactive_ids())

    def world_to_pixel(self, xy: np.ndarray) -> np.ndarray:
        """World points `[N, 2]` m -> pixel `(col, row)` `[N, 2]` of the last rendered frame."""
        if self._renderer is None:
            raise RuntimeError("world_to_pixel needs a rendered frame; call render() first")
        return self._renderer.world_to_pixel(xy)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
