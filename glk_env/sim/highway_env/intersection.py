"""highway-env's intersection-v0 road driven by IDM cars, for `glk_env.data.synthetic`."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

from glk_env.sim.highway_env.vehicles import positions

__all__ = ["IntersectionRoad", "intersection_road"]

_IDM_CLASS_SETTINGS = ("DISTANCE_WANTED", "COMFORT_ACC_MAX", "COMFORT_ACC_MIN")
"""IDMVehicle class attributes that highway-env's intersection-v0 overwrites on reset."""


def _intersection_idm(dt: float, stuck_after_s: float) -> type:
    """The IDM vehicle class of the simulation (intersection-v0's settings on a subclass;
    leaders kept only ahead, a yield order between two cars ahead of each other, and a
    gridlock breaker), for simulation step `dt` s."""
    from highway_env.vehicle.behavior import IDMVehicle

    class _IntersectionIDM(IDMVehicle):
        # intersection-v0's settings, set on a subclass: highway-env sets them on IDMVehicle
        # itself, and this module must neither depend on nor change that global state.
        DISTANCE_WANTED = 7.0
        COMFORT_ACC_MAX = 6.0
        COMFORT_ACC_MIN = -3.0

        synth_id = 0
        stuck_s = 0.0

        def _junction(self) -> bool:
            a, b = str(self.lane_index[0]), str(self.lane_index[1])
            return a.startswith("ir") and b.startswith("il")

        def acceleration(self, ego_vehicle, front_vehicle=None, rear_vehicle=None):  # type: ignore[override]
            # highway-env takes as "front" any car geometrically on the ego's lane, which
            # inside the junction includes crossing cars and cars behind: two cars can each
            # be the other's leader and stop for good. Keep a leader only if it is ahead of
            # the ego; when each is ahead of the other, the one on the lower-priority lane
            # (then the younger car) waits. A car stuck inside the junction for
            # `stuck_after_s` ignores its leader (it creeps through a gridlock cycle).
            if ego_vehicle is self and front_vehicle is not None:
                rel = front_vehicle.position - self.position
                if float(rel @ self.direction) <= 0.0:
                    front_vehicle = None
                elif float(-rel @ front_vehicle.direction) > 0.0:
                    mine = (self.lane.priority, -self.synth_id)
                    theirs = (front_vehicle.lane.priority, -getattr(front_vehicle, "synth_id", 0))
                    if mine > theirs:
                        front_vehicle = None
                if front_vehicle is not None and self.stuck_s > stuck_after_s and self._junction():
                    front_vehicle = None
            return super().acceleration(ego_vehicle, front_vehicle, rear_vehicle)

        def act(self, action=None):  # type: ignore[override]
            if self.stuck_s > stuck_after_s and self._junction():
                self.target_speed = self.lane.speed_limit  # overrides a standing yield order
            super().act(action)

        def clip_actions(self) -> None:
            super().clip_actions()
            # IDM brakes hard enough to reverse a stopped car; cars here stop at 0 m/s.
            self.action["acceleration"] = max(self.action["acceleration"], -self.speed / dt)

        def step(self, dt: float) -> None:
            super().step(dt)
            self.stuck_s = self.stuck_s + dt if self.speed < 0.5 else 0.0

    return _IntersectionIDM


@contextmanager
def _isolated_highway_env(seed: int) -> Iterator[None]:
    """numpy's global generator seeded with `seed` inside, and it and highway-env's
    IDMVehicle class settings restored afterwards (whatever happens inside)."""
    from highway_env.vehicle.behavior import IDMVehicle

    saved_state = np.random.get_state()
    # intersection-v0's reset writes its IDM settings onto highway-env's IDMVehicle class
    # itself; put them back afterwards, or every later highway-env run in this process (say
    # highway-fast-v0) drives with the intersection's gaps and accelerations
    saved_idm = {a: IDMVehicle.__dict__[a] for a in _IDM_CLASS_SETTINGS if a in IDMVehicle.__dict__}
    np.random.seed(seed % 2**32)
    try:
        yield
    finally:
        np.random.set_state(saved_state)
        for attr in _IDM_CLASS_SETTINGS:
            if attr in saved_idm:
                setattr(IDMVehicle, attr, saved_idm[attr])
            elif attr in IDMVehicle.__dict__:
                delattr(IDMVehicle, attr)


class IntersectionRoad:
    """highway-env's intersection-v0 road without ego or traffic; cars enter by `spawn`.

    Entries are lanes `("o<k>", "ir<k>", 0)`, k = 0..3; exits end at nodes `"o<k>"`. Cars
    are IDM vehicles with intersection-v0's gap and comfort settings (on a subclass), that
    never crash (`collidable = False`) and stop at 0 m/s; car ids are 1, 2, ... in order
    of `spawn`. Made by `intersection_road`, valid inside its `with` block.
    """

    def __init__(self, road: Any, vehicle_class: type) -> None:
        self._road, self._vehicle_class = road, vehicle_class
        self._car_of: dict[int, int] = {}
        self._keep_alive: list[Any] = []  # every car ever spawned: no id() is reused

    @property
    def network(self) -> Any:
        """The road network (for `glk_env.wrappers.highway.lane_map_from_road`)."""
        return self._road.network

    def entry_points(self, longitudinal_m: float) -> np.ndarray:
        """`[4, 2]` m, the point `longitudinal_m` along each entry lane's centre line."""
        lanes = [self._road.network.get_lane((f"o{k}", f"ir{k}", 0)) for k in range(4)]
        return np.array([lane.position(longitudinal_m, 0.0) for lane in lanes])

    def positions(self) -> np.ndarray:
        """`[n, 2]` m, the cars on the road."""
        return positions(self._road.vehicles)

    def spawn(self, entry: int, destination: int, longitudinal_m: float, speed: float) -> int:
        """A car enters lane `entry` `longitudinal_m` along at `speed` m/s, routed to exit
        `destination`, its driver parameters drawn from the road's generator; its id."""
        vehicle = self._vehicle_class.make_on_lane(  # type: ignore[attr-defined]
            self._road, (f"o{entry}", f"ir{entry}", 0), longitudinal=longitudinal_m, speed=speed,
        )
        vehicle.plan_route_to(f"o{destination}")
        vehicle.randomize_behavior()
        # highway-env's priority rules do not prevent every conflict, and a crashed car
        # stops for good and jams the junction: cars here never crash (they may rarely
        # overlap for a moment instead).
        vehicle.collidable = False
        self._road.vehicles.append(vehicle)
        car = len(self._keep_alive) + 1
        self._car_of[id(vehicle)] = car
        vehicle.synth_id = car
        self._keep_alive.append(vehicle)
        return car

    def snapshot(self, lane_index: dict[Any, int]) -> tuple[np.ndarray, ...]:
        """`(car [n], state [n, 6], lane [n], crashed [n])` of the cars on the road: ids;
        x, y (m), heading (rad), speed (m/s), length, width (m); `lane_index` of each
        car's lane (-1 when absent); highway-env's crashed flag."""
        vs = self._road.vehicles
        car = np.array([self._car_of[id(v)] for v in vs], dtype=np.int64)
        state = np.array([(*v.position, v.heading, v.speed, v.LENGTH, v.WIDTH) for v in vs],
                         dtype=np.float64).reshape(-1, 6)
        lane = np.array([lane_index.get(tuple(v.lane_index), -1) for v in vs], dtype=np.int64)
        return car, state, lane, np.array([bool(v.crashed) for v in vs], dtype=bool)

    def step(self, dt: float) -> None:
        """Every car acts, then the road moves `dt` s."""
        self._road.act()
        self._road.step(dt)

    def depart(self, margin_m: float) -> None:
        """Cars within `margin_m` of the end of an exit lane (`"il*" -> "o*"`) leave."""
        self._road.vehicles = [
            v
            for v in self._road.vehicles
            if not (
                str(v.lane_index[0]).startswith("il")
                and str(v.lane_index[1]).startswith("o")
                and v.lane.local_coordinates(v.position)[0] >= v.lane.length - margin_m
            )
        ]


@contextmanager
def intersection_road(seed: int, dt: float, stuck_after_s: float,
                      rng: np.random.Generator) -> Iterator[IntersectionRoad]:
    """An empty `IntersectionRoad` for a simulation with step `dt` s, whose drivers draw from
    `rng`; a car stopped `stuck_after_s` s inside the junction ignores its leader and any
    yield order. Inside the block numpy's global generator is seeded with `seed`; it and
    highway-env's `IDMVehicle` class settings (which intersection-v0's reset overwrites)
    are restored afterwards, so the same arguments give the same traffic in any process."""
    from highway_env.envs.intersection_env import IntersectionEnv

    vehicle_class = _intersection_idm(dt, stuck_after_s)
    with _isolated_highway_env(seed):
        env = IntersectionEnv(config={"initial_vehicle_count": 1, "controlled_vehicles": 1})
        try:
            env.reset(seed=int(seed))
            road = env.road
            road.np_random = rng
            road.vehicles = []  # no ego, no pre-placed traffic
            env.controlled_vehicles = []
            yield IntersectionRoad(road, vehicle_class)
        finally:
            env.close()
