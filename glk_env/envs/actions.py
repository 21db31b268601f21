"""Action types of the replay env, with highway-env's names, spaces and ranges.

- `LogReplayAction` ("LogReplay"): the ego follows its logged track; the space is `Discrete(1)`
  (one no-op action, so SB3's `check_env` and PPO run unchanged) and the action is ignored.
- `ContinuousAction`: `Box(-1, 1, (2,))` = (acceleration, steering), mapped linearly to
  `acceleration_range` (default +-5 m/s^2) and `steering_range` (default +-pi/4 rad) as
  highway-env; with `longitudinal` or `lateral` off the space has one component. The ego moves
  with highway-env's kinematic bicycle model (`bicycle_step`).
- `DiscreteMetaAction`: `Discrete(5)` = 0 LANE_LEFT, 1 IDLE, 2 LANE_RIGHT, 3 FASTER, 4 SLOWER
  (or the 3-action longitudinal / lateral subsets). `LaneFollower` is the low-level controller:
  highway-env's cascaded lateral-position / heading controller toward the target lane's centre
  line and a proportional speed controller toward `target_speeds[speed_index]`. "Left" is the
  positive-lateral side of the driving direction in the recording's frame (counter-clockwise).
  A lane change is accepted when a lane of the same direction (heading within pi/6) lies beside
  the target lane at 0.5 to 1.5 lane widths; at a lane's end the follower continues into the
  successor closest to the ego.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces

from glk_env.geometry import kernels
from glk_env.geometry.lane_map import LaneMap
from glk_env.geometry.map_index import MapIndex
from glk_env.geometry.projection import project_onto_lanes
from glk_env.scene import wrap_angle

__all__ = [
    "ACTION_DEFAULTS",
    "ContinuousAction",
    "DiscreteMetaAction",
    "LaneFollower",
    "LogReplayAction",
    "bicycle_step",
    "make_action_type",
    "side_lanes",
]

MAX_SPEED = 40.0  # m/s, highway-env's Vehicle.MAX_SPEED
MIN_SPEED = -40.0  # m/s, highway-env's Vehicle.MIN_SPEED

ACTION_DEFAULTS: dict[str, dict[str, Any]] = {
    "LogReplay": {"type": "LogReplay"},
    "ContinuousAction": {
        "type": "ContinuousAction",
        "acceleration_range": None,
        "steering_range": None,
        "speed_range": None,
        "longitudinal": True,
        "lateral": True,
        "dynamical": False,
        "clip": True,
    },
    "DiscreteMetaAction": {
        "type": "DiscreteMetaAction",
        "longitudinal": True,
        "lateral": True,
        "target_speeds": None,
    },
}


def bicycle_step(
    position: np.ndarray, heading: float, speed: float, acceleration: float, steering: float,
    length: float, dt: float, speed_range: tuple[float, float] = (MIN_SPEED, MAX_SPEED),
) -> tuple[np.ndarray, float, float]:
    """One step of highway-env's kinematic bicycle model (`Vehicle.step`).

    `beta = atan(tan(delta) / 2)`; `p += v (cos(h + beta), sin(h + beta)) dt`;
    `h += v sin(beta) / (L / 2) dt`; `v += a dt`, with `a` limited so `v` returns into
    `speed_range` (m/s) as highway-env's `clip_actions`.

    Args:
        position: `[2]` m. heading: rad. speed: m/s. acceleration: m/s^2. steering: rad.
        length: vehicle length L, m. dt: s.

    Returns:
        (position `[2]` m, heading rad, speed m/s).
    """
    lo, hi = speed_range
    if speed > hi:
        acceleration = min(acceleration, 1.0 * (hi - speed))
    elif speed < lo:
        acceleration = max(acceleration, 1.0 * (lo - speed))
    beta = math.atan(0.5 * math.tan(steering))
    pos = np.array([position[0] + speed * math.cos(heading + beta) * dt,
                    position[1] + speed * math.sin(heading + beta) * dt])
    heading = heading + speed * math.sin(beta) / (length / 2.0) * dt
    return pos, float(heading), float(speed + acceleration * dt)


def _check_keys(config: Mapping[str, Any], defaults: Mapping[str, Any]) -> dict[str, Any]:
    unknown = sorted(set(config) - set(defaults))
    if unknown:
        raise ValueError(
            f"unknown config['action'] keys {unknown} for type {defaults['type']!r}; "
            f"valid keys: {sorted(defaults)}"
        )
    return {**defaults, **config}


class LogReplayAction:
    """The ego replays its log; `Discrete(1)`, the action is ignored."""

    name = "LogReplay"

    def __init__(self, config: Mapping[str, Any]):
        self.config = _check_keys(config, ACTION_DEFAULTS["LogReplay"])
        self.last_action: Any = 0

    def space(self) -> spaces.Discrete:
        return spaces.Discrete(1)


class ContinuousAction:
    """(acceleration, steering) in `[-1, 1]`, mapped to highway-env's ranges."""

    name = "ContinuousAction"
    ACCELERATION_RANGE = (-5.0, 5.0)  # m/s^2
    STEERING_RANGE = (-np.pi / 4, np.pi / 4)  # rad

    def __init__(self, config: Mapping[str, Any]):
        cfg = _check_keys(config, ACTION_DEFAULTS["ContinuousAction"])
        if cfg["dynamical"]:
            raise ValueError(
                "config['action']['dynamical'] = True is not supported (kinematic model only)"
            )
        if not (cfg["longitudinal"] or cfg["lateral"]):
            raise ValueError(
                "config['action']: at least one of 'longitudinal' and 'lateral' must be True"
            )
        self.config = cfg
        self.acceleration_range = tuple(cfg["acceleration_range"] or self.ACCELERATION_RANGE)
        self.steering_range = tuple(cfg["steering_range"] or self.STEERING_RANGE)
        self.speed_range = tuple(cfg["speed_range"] or (MIN_SPEED, MAX_SPEED))
        for key, rng in (("acceleration_range", self.acceleration_range),
                         ("steering_range", self.steering_range),
                         ("speed_range", self.speed_range)):
            if len(rng) != 2 or not float(rng[0]) < float(rng[1]):
                raise ValueError(f"config['action'][{key!r}] = {rng!r} must be [lo, hi], lo < hi")
        self.longitudinal = bool(cfg["longitudinal"])
        self.lateral = bool(cfg["lateral"])
        self.clip = bool(cfg["clip"])
        self.size = 2 if self.longitudinal and self.lateral else 1
        self.last_action = np.zeros(self.size, dtype=np.float32)

    def space(self) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, shape=(self.size,), dtype=np.float32)

    def get_action(self, action: np.ndarray) -> tuple[float, float]:
        """(acceleration m/s^2, steering rad) of an action in `[-1, 1]^size`."""
        a = np.asarray(action, dtype=np.float64).reshape(self.size)
        if self.clip:
            a = np.clip(a, -1.0, 1.0)
        acc = steer = 0.0
        if self.longitudinal:
            acc = float(_lmap(a[0], self.acceleration_range))
        if self.lateral:
            steer = float(_lmap(a[-1], self.steering_range))
        return acc, steer


def _lmap(v: float, rng: tuple[float, float]) -> float:
    return rng[0] + (v + 1.0) * (rng[1] - rng[0]) / 2.0


class DiscreteMetaAction:
    """highway-env's meta-actions: lane changes and cruise-control set points."""

    name = "DiscreteMetaAction"
    ACTIONS_ALL: ClassVar[dict[int, str]] = {
        0: "LANE_LEFT", 1: "IDLE", 2: "LANE_RIGHT", 3: "FASTER", 4: "SLOWER"
    }
    ACTIONS_LONGI: ClassVar[dict[int, str]] = {0: "SLOWER", 1: "IDLE", 2: "FASTER"}
    ACTIONS_LAT: ClassVar[dict[int, str]] = {0: "LANE_LEFT", 1: "IDLE", 2: "LANE_RIGHT"}
    # Recorded urban traffic spans 0..15 m/s, highway traffic 20..30 m/s: cover both.
    DEFAULT_TARGET_SPEEDS = np.array([0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0])

    def __init__(self, config: Mapping[str, Any]):
        cfg = _check_keys(config, ACTION_DEFAULTS["DiscreteMetaAction"])
        self.config = cfg
        self.longitudinal = bool(cfg["longitudinal"])
        self.lateral = bool(cfg["lateral"])
        if self.longitudinal and self.lateral:
            self.actions = self.ACTIONS_ALL
        elif self.longitudinal:
            self.actions = self.ACTIONS_LONGI
        elif self.lateral:
            self.actions = self.ACTIONS_LAT
        else:
            raise ValueError(
                "config['action']: at least one of 'longitudinal' and 'lateral' must be True"
            )
        ts = cfg["target_speeds"]
        self.target_speeds = (
            np.asarray(ts, dtype=np.float64).ravel() if ts is not None
            else self.DEFAULT_TARGET_SPEEDS.copy()
        )
        if self.target_speeds.size == 0 or not np.all(np.isfinite(self.target_speeds)):
            raise ValueError(
                f"config['action']['target_speeds'] must be finite speeds (m/s), got {ts!r}"
            )
        self.actions_indexes = {v: k for k, v in self.actions.items()}
        self.last_action: Any = self.actions_indexes["IDLE"]

    def space(self) -> spaces.Discrete:
        return spaces.Discrete(len(self.actions))

    def label(self, action: Any) -> str:
        a = int(np.asarray(action).reshape(-1)[0])
        if a not in self.actions:
            raise ValueError(f"action {a} is not in {self.actions}")
        return self.actions[a]


def make_action_type(config: Any) -> LogReplayAction | ContinuousAction | DiscreteMetaAction:
    """The action type of `config['action']` (None, a type name, or a dict with 'type')."""
    if config is None:
        config = {"type": "LogReplay"}
    elif isinstance(config, str):
        config = {"type": config}
    if not isinstance(config, Mapping) or "type" not in config:
        raise ValueError(
            f"config['action'] must be None, a type name or a dict with 'type', got {config!r}"
        )
    kind = config["type"]
    classes: dict[str, type[LogReplayAction | ContinuousAction | DiscreteMetaAction]] = {
        "LogReplay": LogReplayAction, "ContinuousAction": ContinuousAction,
        "DiscreteMetaAction": DiscreteMetaAction,
    }
    if kind not in classes:
        raise ValueError(
            f"config['action']['type'] = {kind!r} is unknown; valid types: {sorted(classes)}"
        )
    return classes[kind](config)


def side_lanes(
    lanes: LaneMap, position: np.ndarray, lane: int, max_widths: float = 1.5,
    *, index: MapIndex | None = None,
) -> tuple[int, int, int]:
    """Lanes beside `lane` at `position` `[2]` m: `(left, right, count)`.

    left / right: the nearest same-direction lane (heading within pi/6) whose centre lies
    0.5..`max_widths` lane widths to the left / right (-1 if none). count: 1 + the number of
    same-direction lanes within 10 widths on either side (for the observation's y range).
    `index`: the map's `MapIndex` (its packed segments are reused).
    """
    n = lanes.num_lanes
    if n == 0 or lane < 0:
        return -1, -1, 1
    pts = np.broadcast_to(np.asarray(position, dtype=np.float64).reshape(1, 2), (n, 2))
    proj = project_onto_lanes(lanes, np.ascontiguousarray(pts), np.arange(n), index=index)
    w = float(lanes.widths[lane])
    # lane j's centre lies sep = d_lane - d_j to the left of `lane`'s centre
    sep = proj.d[lane] - proj.d
    same_dir = np.abs(wrap_angle(proj.heading - proj.heading[lane])) < np.pi / 6
    within = (proj.s >= -1e-9) & (proj.s <= lanes.lengths + 1e-9)
    ok = proj.valid & same_dir & within
    ok[lane] = False
    near = ok & (np.abs(sep) > 0.5 * w) & (np.abs(sep) < max_widths * w)
    left_c = np.where(near & (sep > 0), sep, np.inf)
    right_c = np.where(near & (sep < 0), -sep, np.inf)
    left = int(np.argmin(left_c)) if np.isfinite(left_c).any() else -1
    right = int(np.argmin(right_c)) if np.isfinite(right_c).any() else -1
    count = 1 + int(np.count_nonzero(ok & (np.abs(sep) > 0.5 * w) & (np.abs(sep) < 10 * w)))
    return left, right, count


class LaneFollower:
    """highway-env's `ControlledVehicle` controllers on a `LaneMap` lane, for one vehicle.

    Args:
        lanes: the map (at least one segment).
        position: `[2]` m, heading: rad, speed: m/s, the initial state.
        target_speeds: `[K]` m/s.
    """

    TAU_ACC = 0.6  # s
    TAU_HEADING = 0.2  # s
    TAU_LATERAL = 0.6  # s
    TAU_PURSUIT = 0.5 * TAU_HEADING  # s
    KP_A = 1.0 / TAU_ACC
    KP_HEADING = 1.0 / TAU_HEADING
    KP_LATERAL = 1.0 / TAU_LATERAL
    MAX_STEERING_ANGLE = np.pi / 3  # rad

    def __init__(self, lanes: LaneMap, position: np.ndarray, heading: float, speed: float,
                 target_speeds: np.ndarray, length: float):
        if lanes.num_segments == 0:
            raise ValueError("DiscreteMetaAction needs a LaneMap with lanes (config['lanes'])")
        self.lanes = lanes
        self.length = float(length)
        self._index = MapIndex.build(lanes)
        self._seg_off = self._index.seg_offsets
        self.target_speeds = np.asarray(target_speeds, dtype=np.float64)
        self.target_lane = self.closest_lane(position, heading)
        self.speed_index = int(np.argmin(np.abs(self.target_speeds - speed)))

    @property
    def target_speed(self) -> float:
        return float(self.target_speeds[self.speed_index])

    def closest_lane(self, position: np.ndarray, heading: float) -> int:
        """Index of the nearest lane with heading within pi/4 (else the nearest lane)."""
        n = self.lanes.num_lanes
        pts = np.repeat(np.asarray(position, float).reshape(1, 2), n, axis=0)
        proj = project_onto_lanes(self.lanes, pts, np.arange(n), index=self._index)
        dist = np.where(proj.valid, proj.distance, np.inf)
        aligned = np.abs(wrap_angle(proj.heading - heading)) < np.pi / 4
        score = np.where(aligned, dist, dist + 1e6)
        return int(np.argmin(score))

    def heading_at(self, lane: int, s: float) -> float:
        """Heading (rad) of `lane`'s segment at arc length `s` (m), clamped to the lane."""
        lo, hi = int(self._seg_off[lane]), int(self._seg_off[lane + 1])
        k = lo + int(np.searchsorted(self.lanes.seg_s0[lo:hi], s, side="right")) - 1
        return float(self.lanes.seg_heading[min(max(k, lo), hi - 1)])

    def act(self, label: str, position: np.ndarray, heading: float, speed: float) -> None:
        """Apply a meta-action (updates target lane / speed index).

        FASTER / SLOWER step from the target speed closest to the current `speed` (m/s), as
        highway-env's `MDPVehicle`.
        """
        if label in ("FASTER", "SLOWER"):
            closest = int(np.argmin(np.abs(self.target_speeds - speed)))
            step = 1 if label == "FASTER" else -1
            self.speed_index = min(max(closest + step, 0), self.target_speeds.size - 1)
        elif label in ("LANE_LEFT", "LANE_RIGHT"):
            left, right, _ = side_lanes(self.lanes, position, self.target_lane,
                                        index=self._index)
            new = left if label == "LANE_LEFT" else right
            if new >= 0:
                self.target_lane = new

    def _project(self, position: np.ndarray, lane: int) -> tuple[float, float]:
        """(s, d) m of `position [2]` on `lane` (nearest segment, exact ties to the lower
        one; ends extrapolate): the projection kernel's full search of the lane."""
        pk = self._index.segments
        s, d, _, _ = kernels.project_point(
            float(position[0]), float(position[1]), pk.ax, pk.ay, pk.ux, pk.uy, pk.ln, pk.s0,
            int(pk.lo[lane]), int(pk.hi[lane]), 0, -1, kernels.LOWER_INDEX_TIES)
        return float(s), float(d)

    def control(self, position: np.ndarray, heading: float, speed: float) -> tuple[float, float]:
        """(acceleration m/s^2, steering rad) toward the target lane and speed."""
        lane = self.target_lane
        s, d = self._project(position, lane)
        if s > self.lanes.lengths[lane] and self.lanes.successors[lane]:
            best = None
            for nxt in self.lanes.successors[lane]:  # a handful of successors, not agents
                sn, dn = self._project(position, nxt)
                if best is None or abs(dn) < best[2]:
                    best = (nxt, sn, abs(dn), dn)
            assert best is not None
            self.target_lane = lane = best[0]
            s, d = best[1], best[3]
        v = speed if abs(speed) > 1e-2 else 1e-2
        future_heading = self.heading_at(lane, s + speed * self.TAU_PURSUIT)
        lateral_speed_command = -self.KP_LATERAL * d
        heading_command = math.asin(min(max(lateral_speed_command / v, -1.0), 1.0))
        heading_ref = future_heading + min(max(heading_command, -math.pi / 4), math.pi / 4)
        err = (heading_ref - heading + math.pi) % (2 * math.pi) - math.pi
        heading_rate_command = self.KP_HEADING * err
        slip = math.asin(min(max(self.length / 2.0 / v * heading_rate_command, -1.0), 1.0))
        steering = math.atan(2.0 * math.tan(slip))
        steering = min(max(steering, -self.MAX_STEERING_ANGLE), self.MAX_STEERING_ANGLE)
        acceleration = self.KP_A * (self.target_speed - speed)
        return float(acceleration), float(steering)
