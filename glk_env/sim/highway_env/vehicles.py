"""highway-env's env, road and vehicles read into arrays and opaque handles."""

from __future__ import annotations

from collections.abc import Sequence
from itertools import chain
from operator import attrgetter
from typing import Any

import numpy as np

from glk_env.history import STATE_DIM
from glk_env.sim.highway_env.lanes import LaneIndex

__all__ = [
    "VehicleReader",
    "circle_road_vehicles",
    "ego_of",
    "has_road",
    "idle_action",
    "is_crashed",
    "lane_index_of",
    "object_motion",
    "perception_distance",
    "positions",
    "predict_constant_speed",
    "replace_ego_by_idm",
    "road_object_ids",
    "road_of",
    "road_vehicle_ids",
    "road_vehicles",
    "scene_vehicles",
    "sim_time",
    "static_parts",
    "vehicle_states",
]


def _base(env: Any) -> Any:
    """The innermost env (gymnasium wrappers looked through)."""
    return getattr(env, "unwrapped", env)


def has_road(env: Any) -> bool:
    """Whether `env` is a highway-env env (it has a `road`, possibly not built yet)."""
    return hasattr(_base(env), "road")


def road_of(env: Any) -> Any:
    """The env's current road (a new object after every reset), or None before the first."""
    return getattr(_base(env), "road", None)


def road_vehicles(env: Any) -> list[Any]:
    """The vehicles on the env's road, in road order."""
    return list(_base(env).road.vehicles)


def road_vehicle_ids(env: Any) -> set[int]:
    """`id()` of every vehicle on the env's road."""
    return {id(v) for v in _base(env).road.vehicles}


def road_object_ids(env: Any) -> set[int]:
    """`id()` of every static road object (obstacle, landmark) of the env's road."""
    return {id(o) for o in getattr(_base(env).road, "objects", ())}


def ego_of(env: Any) -> Any:
    """The env's ego vehicle (`vehicle`), or None."""
    return getattr(_base(env), "vehicle", None)


def sim_time(env: Any) -> float:
    """s, the env's clock (`time`: + 1 / policy_frequency per step)."""
    return float(_base(env).time)


def scene_vehicles(env: Any) -> tuple[list[Any], int]:
    """`(vehicles, n_controlled)`: the road's vehicles with the controlled ones on the road
    first (the ego first of them), then the others in road order."""
    base = _base(env)
    road = base.road
    controlled = [v for v in (getattr(base, "controlled_vehicles", None) or []) if v is not None]
    ego = base.vehicle
    if ego is not None and all(v is not ego for v in controlled):
        controlled.insert(0, ego)
    controlled_ids = {id(v) for v in controlled}
    on_road = {id(v) for v in road.vehicles}
    mine = [v for v in controlled if id(v) in on_road]
    return mine + [v for v in road.vehicles if id(v) not in controlled_ids], len(mine)


def _plain_kinematics(cls: type) -> bool:
    """Whether vehicles of `cls` have highway-env's own `velocity`, `speed * (cos heading,
    sin heading)` (`RoadObject.direction`): a few attribute look-ups per class and step."""
    from highway_env.vehicle.kinematics import Vehicle
    from highway_env.vehicle.objects import RoadObject

    velocity = getattr(cls, "velocity", None)
    return (velocity is Vehicle.velocity or velocity is RoadObject.velocity) and (
        getattr(cls, "direction", None) is RoadObject.direction
    )


def vehicle_states(vehicles: Sequence[Any]) -> tuple[np.ndarray, np.ndarray]:
    """`(state [n, 5], size [n, 2])` of highway-env vehicles: x, y (m), `vehicle.velocity`
    (m/s), heading (rad); (LENGTH, WIDTH) (m).

    Reads each vehicle's attributes once, into two arrays. `velocity` is a property that
    builds two small arrays per vehicle; for highway-env's own kinematics it is computed
    here for all vehicles at once, with the same float operations (numpy's cos and sin give
    the same bits on an array as on each scalar), so the values are identical.
    """
    n = len(vehicles)
    state = np.empty((n, STATE_DIM))
    if n == 0:
        return state, np.zeros((0, 2))
    state[:, 0:2] = [v.position for v in vehicles]
    scalars = np.array(
        [(v.speed, v.heading, v.LENGTH, v.WIDTH) for v in vehicles], dtype=np.float64
    )
    heading = scalars[:, 1]
    state[:, 4] = heading
    if all(_plain_kinematics(cls) for cls in {type(v) for v in vehicles}):
        np.cos(heading, out=state[:, 2])
        np.sin(heading, out=state[:, 3])
        state[:, 2:4] *= scalars[:, 0:1]  # speed
    else:
        state[:, 2:4] = [v.velocity for v in vehicles]
    return state, scalars[:, 2:4].copy()


_SCALARS = attrgetter("speed", "heading", "LENGTH", "WIDTH")


class VehicleReader:
    """`scene_vehicles` and `vehicle_states` of an env, step after step, with less Python per
    vehicle: the same vehicles in the same order and the same numbers, bit for bit
    (`tests/test_highway_fast_paths.py` holds the two equal).

    Per vehicle it reads `position` into one concatenation and (speed, heading, LENGTH, WIDTH)
    into one `np.fromiter`, and it remembers per vehicle class whether the class has
    highway-env's own kinematics (`_plain_kinematics`, a handful of look-ups and two imports
    per class and step otherwise). One reader per scene adapter (it owns the memo).
    """

    def __init__(self) -> None:
        self._plain: dict[type, bool] = {}  # vehicle class -> highway-env's own velocity

    def _all_plain(self, vehicles: Sequence[Any]) -> bool:
        memo = self._plain
        for cls in {type(v) for v in vehicles}:
            plain = memo.get(cls)
            if plain is None:
                plain = memo[cls] = _plain_kinematics(cls)
            if not plain:
                return False
        return True

    def scene_vehicles(self, env: Any) -> tuple[list[Any], int]:
        """`scene_vehicles(env)`; the common case (the ego the only controlled vehicle, on the
        road) without the id sets."""
        base = _base(env)
        ego = base.vehicle
        controlled = getattr(base, "controlled_vehicles", None)
        if ego is not None and controlled is not None and len(controlled) == 1 and (
                controlled[0] is ego):
            others = [v for v in base.road.vehicles if v is not ego]
            if len(others) < len(base.road.vehicles):  # the ego is on the road
                return [ego, *others], 1
        return scene_vehicles(env)

    def states(self, vehicles: Sequence[Any]) -> tuple[np.ndarray, np.ndarray]:
        """`vehicle_states(vehicles)`: `(state [n, 5], size [n, 2])`, the same numbers."""
        n = len(vehicles)
        if n == 0 or not self._all_plain(vehicles):
            return vehicle_states(vehicles)
        state = np.empty((n, STATE_DIM))
        state[:, 0:2] = np.concatenate([v.position for v in vehicles]).reshape(n, 2)
        scalars = np.fromiter(chain.from_iterable(map(_SCALARS, vehicles)), np.float64,
                              4 * n).reshape(n, 4)
        heading = scalars[:, 1]
        state[:, 4] = heading
        # as `vehicle_states`: speed * (cos heading, sin heading), on the whole column
        np.cos(heading, out=state[:, 2])
        np.sin(heading, out=state[:, 3])
        state[:, 2:4] *= scalars[:, 0:1]
        return state, scalars[:, 2:4].copy()


def positions(objects: Sequence[Any]) -> np.ndarray:
    """`[n, 2]` m, the positions of vehicles or road objects."""
    return np.array([np.asarray(o.position, dtype=np.float64) for o in objects]).reshape(-1, 2)


def object_motion(objects: Sequence[Any]) -> tuple[np.ndarray, np.ndarray]:
    """`(position [n, 2] m, velocity [n, 2] m/s)` of vehicles or road objects."""
    pos = np.array([o.position for o in objects], dtype=np.float64).reshape(-1, 2)
    vel = np.array([o.velocity for o in objects], dtype=np.float64).reshape(-1, 2)
    return pos, vel


def lane_index_of(vehicle: Any) -> LaneIndex | None:
    """The vehicle's own lane index `(from, to, i)`, or None."""
    li = getattr(vehicle, "lane_index", None)
    return None if li is None else tuple(li)  # type: ignore[return-value]


def is_crashed(vehicle: Any) -> bool:
    """Whether highway-env flagged the vehicle as crashed."""
    return bool(getattr(vehicle, "crashed", False))


def perception_distance(env: Any) -> float:
    """m, how far the env's observations see (`PERCEPTION_DISTANCE`)."""
    return float(_base(env).PERCEPTION_DISTANCE)


def idle_action(env: Any) -> int | None:
    """The IDLE index of the env's `DiscreteMetaAction` (the replay env has the same face),
    or None for other action types."""
    idle = getattr(getattr(_base(env), "action_type", None), "actions_indexes", {}).get("IDLE")
    return None if idle is None else int(idle)


def static_parts(env: Any) -> list[Any]:
    """The parts of a highway-env env that a step never changes (its road network): shared,
    not copied, by a look-ahead `copy.deepcopy`."""
    network = getattr(getattr(_base(env), "road", None), "network", None)
    return [] if network is None else [network]


def replace_ego_by_idm(env: Any, lane_change: bool = True) -> None:
    """Replace the env's controlled vehicle by an `IDMVehicle` with the same state, route and
    target speed (`IDMVehicle.create_from`); the env's actions no longer move it."""
    from highway_env.vehicle.behavior import IDMVehicle

    base = _base(env)
    old = base.vehicle
    new = IDMVehicle.create_from(old)
    new.enable_lane_change = bool(lane_change)
    road = base.road
    road.vehicles[road.vehicles.index(old)] = new
    base.controlled_vehicles[0] = new
    base.action_type.controlled_vehicle = new


def circle_road_vehicles(radii: Sequence[float], position: np.ndarray, heading: np.ndarray,
                         speed: np.ndarray) -> list[Any]:
    """highway-env `Vehicle`s at `position [N, 2]` m, `heading [N]` rad, `speed [N]` m/s on a
    road of full circles of `radii` m around the origin (two half-circle lanes each); their
    `predict_trajectory_constant_speed(times)` is the benchmarks' highway-env baseline."""
    from highway_env.road.lane import CircularLane
    from highway_env.road.road import Road, RoadNetwork
    from highway_env.vehicle.kinematics import Vehicle

    net = RoadNetwork()
    for k, r in enumerate(radii):
        net.add_lane(f"a{k}", f"b{k}", CircularLane([0.0, 0.0], r, 0.0, np.pi, clockwise=False))
        net.add_lane(
            f"b{k}", f"a{k}", CircularLane([0.0, 0.0], r, np.pi, 2 * np.pi, clockwise=False)
        )
    road = Road(network=net, np_random=np.random.default_rng(0), record_history=False)
    vehicles = [Vehicle(road, position[i], float(heading[i]), float(speed[i]))
                for i in range(len(position))]
    road.vehicles.extend(vehicles)
    return vehicles


def predict_constant_speed(vehicle: Any, times: np.ndarray) -> Any:
    """highway-env's own constant-speed prediction of one vehicle at `times [T]` s ahead
    (`Vehicle.predict_trajectory_constant_speed`: positions and headings along its lane)."""
    return vehicle.predict_trajectory_constant_speed(times)
