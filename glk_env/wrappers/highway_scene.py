"""highway-env -> `Scene`: the road network as a `LaneMap`, the vehicles as batched arrays.

Frame: highway-env's own world frame, unchanged (x, y in m; headings in rad counter-clockwise
from +x in that frame, i.e. `atan2(vy, vx)`; highway-env draws y downwards on screen, which
does not change the maths).

- `lane_map_from_road(network)` builds a `LaneMap` from every lane of a `RoadNetwork`
  sampled along its centre line, with the successor graph of highway-env's own rule
  (`glk_env.sim.highway_env.road_lanes`).
- `HighwaySceneAdapter(env)` turns the env's vehicles into a `Scene` each step, with stable
  integer ids and a short history, caching the lane map per road object.

What is read from highway-env's live objects is read by `glk_env.sim.highway_env`; this module
keeps the ids, the history and the lane maps.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from glk_env.geometry.lane_map import LaneMap
from glk_env.history import HistoryBuffer
from glk_env.scene import AgentHistory, Scene
from glk_env.sim import highway_env as hw
from glk_env.sim.highway_env import LaneIndex

__all__ = [
    "KNOWN_MAPS_MAX",
    "HighwaySceneAdapter",
    "LaneIndex",
    "lane_id_of",
    "lane_map_from_road",
    "reuse_equal_map",
    "scene_from_env",
]


def lane_id_of(lane_index: LaneIndex) -> str:
    """The LaneMap id of a highway-env lane index: `("a", "b", 0) -> "a>b>0"`."""
    a, b, i = lane_index
    return f"{a}>{b}>{i}"


def lane_map_from_road(
    road_network: Any,
    spacing_m: float = 1.0,
    *,
    straight_spacing_m: float | None = None,
    max_gap_m: float = 8.0,
    max_heading_change_rad: float = 0.5 * np.pi,
    known_maps: dict[tuple[object, ...], LaneMap] | None = None,
) -> tuple[LaneMap, dict[LaneIndex, int]]:
    """Sample a highway-env `RoadNetwork` (or a `Road`) into a `LaneMap`.

    Lane ids are `"from>to>index"` (`lane_id_of`), in the network's graph order. Widths are
    `lane.width_at(0)` (`DEFAULT_LANE_WIDTH` when a lane has none).

    Successors follow highway-env's `RoadNetwork.next_lane` rule: lane `(a, b, i)` continues
    into every road `(b, c)`; into lane `(b, c, i)` when both roads have the same lane count,
    else into the lane of `(b, c)` closest (`lane.distance`) to the end of `(a, b, i)`.
    Two geometric filters drop graph edges no vehicle drives without a jump: the successor's
    start must lie within `max_gap_m` of the lane's end, and the heading must not change by
    more than `max_heading_change_rad` across the joint (this removes the U-turn edges
    highway-env uses to close its graphs, e.g. intersection exits back into entries). The 8 m
    default keeps highway-env's roundabout joints (entries and exits meet the ring 5.6 m and,
    from the inner ring lane, 7.7 m away) and drops longer jumps (exit-v0's far lanes into the
    exit, 12-24 m).

    Args:
        road_network: `highway_env.road.road.RoadNetwork` (a `Road` is accepted too).
        spacing_m: maximum sample spacing along each lane, m (see
            `glk_env.sim.highway_env.sample_lane`).
        straight_spacing_m: spacing for straight lanes, default `spacing_m`; a larger value
            keeps very long straight roads (highway-env uses 10 km) cheap to project onto.
        max_gap_m: largest end-to-start distance of a kept successor, m.
        max_heading_change_rad: largest heading change of a kept successor, rad.
        known_maps: the caller's maps made before (see `reuse_equal_map`); when one has the
            same ids, vertices, widths and successors (the same road after a reset), that
            earlier `LaneMap` object is returned, so what its holders built on it (a
            `MapIndex`) stays valid. None: always a new map.

    Returns:
        `(lane_map, index)` where `index[(a, b, i)]` is that lane's index in `lane_map`.

    Raises:
        ValueError: naming the parameter, on a non-positive spacing or negative tolerance.
    """
    lanes = hw.road_lanes(road_network, spacing_m, straight_spacing_m=straight_spacing_m,
                          max_gap_m=max_gap_m, max_heading_change_rad=max_heading_change_rad)
    index = {li: k for k, li in enumerate(lanes.indices)}
    lane_map = LaneMap.from_polylines(
        lanes.polylines,
        ids=[lane_id_of(li) for li in lanes.indices],
        widths=lanes.widths,
        successors=lanes.successors,
    )
    if known_maps is None:
        return lane_map, index
    return reuse_equal_map(lane_map, known_maps), index


KNOWN_MAPS_MAX = 8  # equal-map memo size of one adapter (roads it alternates between)


def _map_key(lane_map: LaneMap) -> tuple[object, ...]:
    return (
        lane_map.ids,
        lane_map.successors,
        lane_map.vertices.tobytes(),
        lane_map.offsets.tobytes(),
        lane_map.widths.tobytes(),
    )


def reuse_equal_map(lane_map: LaneMap, known: dict[tuple[object, ...], LaneMap]) -> LaneMap:
    """`lane_map`, or an equal map (same ids, vertices, widths, successors) from `known`, a
    memo its owner keeps (at most `KNOWN_MAPS_MAX`, least recent dropped first).

    highway-env builds a new road at every reset, mostly with the very same lanes; handing
    out the earlier, equal (immutable) map keeps the holders' map indexes valid."""
    key = _map_key(lane_map)
    hit = known.pop(key, None)  # re-inserted: most recent last
    if hit is None:
        if len(known) >= KNOWN_MAPS_MAX:
            del known[next(iter(known))]
        hit = lane_map
    known[key] = hit
    return hit


class HighwaySceneAdapter:
    """Builds `Scene`s from a (possibly wrapped) highway-env env, step after step.

    - The `LaneMap` is built once per road object and rebuilt when `env.unwrapped.road` is a
      different object (highway-env makes a new road at every `reset`).
    - Agent ids are stable integers per vehicle object (0, 1, ... in order of first sight),
      restarted on a new road. The adapter holds a reference to every vehicle it has named,
      so Python never reuses an `id()` while the mapping lives.
    - A history of the last `history_steps` env steps (policy steps, dt = 1 /
      policy_frequency) is recorded whenever a scene is built at a new `env.time`; calling
      `scene()` twice in one step records once. Steps where the vehicle was not seen, or that
      were skipped (no scene built), are `valid = False` and hold the vehicle's current
      state, so a model that ignores `valid` sees a vehicle at rest, never garbage.

    Args:
        env: a highway-env env (gymnasium wrappers are looked through via `.unwrapped`).
        history_steps: H >= 1, number of history steps kept, including the current one.
        spacing_m, straight_spacing_m: lane sampling, see `lane_map_from_road`.
    """

    def __init__(
        self,
        env: Any,
        history_steps: int = 5,
        spacing_m: float = 1.0,
        straight_spacing_m: float | None = None,
    ) -> None:
        if int(history_steps) != history_steps or history_steps < 1:
            raise ValueError(f"history_steps must be an integer >= 1, got {history_steps!r}")
        if not (np.isfinite(spacing_m) and spacing_m > 0):
            raise ValueError(f"spacing_m must be > 0, got {spacing_m!r}")
        self._env = env
        # `env.unwrapped` walks the wrapper chain: read once (the same object for the env's life)
        self._base = getattr(env, "unwrapped", env)
        self._reader = hw.VehicleReader()  # vehicles -> arrays (memo of vehicle classes)
        self.history_steps = int(history_steps)
        self.spacing_m = float(spacing_m)
        self.straight_spacing_m = straight_spacing_m
        self._road: Any = None
        self._lanes: LaneMap | None = None
        self._lane_index: dict[LaneIndex, int] = {}
        self._known_maps: dict[tuple[object, ...], LaneMap] = {}  # the roads seen so far
        self._reset_tracking()

    # ------------------------------------------------------------------ state
    def _reset_tracking(self) -> None:
        self._id_of: dict[int, int] = {}
        self._vehicles: list[Any] = []  # stable id -> vehicle (holds the references)
        # rows are stable ids; dt is the env's, set at the first `_record`
        self._ring = HistoryBuffer(self.history_steps, 64, dt=1.0)

    @property
    def env(self) -> Any:
        return self._base

    def _sync_road(self) -> Any:
        road = hw.road_of(self.env)
        if road is None:
            raise ValueError("the env has no road yet: call env.reset() before building scenes")
        if road is not self._road:
            self._road = road
            self._lanes, self._lane_index = lane_map_from_road(
                road, self.spacing_m, straight_spacing_m=self.straight_spacing_m,
                known_maps=self._known_maps,
            )
            self._reset_tracking()
        return road

    @property
    def lanes(self) -> LaneMap:
        """The `LaneMap` of the current road."""
        self._sync_road()
        assert self._lanes is not None
        return self._lanes

    @property
    def lane_index(self) -> dict[LaneIndex, int]:
        """highway-env lane index `(a, b, i)` -> index in `lanes`."""
        self._sync_road()
        return self._lane_index

    @property
    def ego_vehicle(self) -> Any:
        """The env's ego vehicle (`env.unwrapped.vehicle`), or None."""
        return hw.ego_of(self.env)

    @property
    def dt(self) -> float:
        """s, one env step (1 / policy_frequency)."""
        return 1.0 / float(self.env.config["policy_frequency"])

    def vehicle_of(self, agent_id: int) -> Any:
        """The highway-env vehicle object behind a stable id; KeyError naming the id."""
        self._sync_road()
        k = int(agent_id)
        if not 0 <= k < len(self._vehicles):
            raise KeyError(f"no vehicle has id {agent_id!r} on the current road")
        return self._vehicles[k]

    def id_of(self, vehicle: Any) -> int:
        """The stable id of a vehicle object (assigning a new one at first sight)."""
        self._sync_road()
        return self._ids_for([vehicle])[0]

    def _ids_for(self, vehicles: list[Any]) -> list[int]:
        known = self._id_of
        out = [known.get(id(v), -1) for v in vehicles]
        if -1 in out:  # first sight of some: named in order
            for j, v in enumerate(vehicles):
                k = known.get(id(v))
                if k is None:
                    k = known[id(v)] = len(self._vehicles)
                    self._vehicles.append(v)
                out[j] = k
            self._ring.reserve(len(self._vehicles))
        return out

    def _step_of(self, time: float, dt: float) -> int:
        # highway-env's clock advances by exactly dt a step: its step number is the ring key
        return round(time / dt)

    def _record(self, time: float, dt: float, rows: np.ndarray, state: np.ndarray) -> None:
        """Store `state [n, 5]` (x, y, vx, vy, heading) of the vehicles `rows [n]` at `time` s."""
        if dt != self._ring.dt:  # first record, or a new policy frequency: other steps
            self._ring.clear()
            self._ring.dt = dt
        self._ring.push(self._step_of(time, dt), rows, state)

    def _history(
        self,
        time: float,
        dt: float,
        rows: np.ndarray,
        pos: np.ndarray,
        vel: np.ndarray,
        head: np.ndarray,
    ) -> AgentHistory:
        # one compiled call; `backend="numpy"` is its reference (tests/test_history.py)
        return self._ring.history(self._step_of(time, dt), rows, pos, vel, head,
                                  backend="numba")

    # ------------------------------------------------------------------ scene
    def scene(self, include_ego: bool = True) -> Scene:
        """The current `Scene`: all road vehicles, controlled ones first when included.

        Args:
            include_ego: put the controlled vehicles (ego first) at the head of the scene;
                when False they are left out (the scene holds the surrounding traffic only).

        Returns:
            `Scene` with ids `[N]`, position `[N, 2]` m, velocity `[N, 2]` m/s
            (`vehicle.velocity`), heading `[N]` rad, size `[N, 2]` (LENGTH, WIDTH) m, time =
            `env.time` s, lanes = the road's `LaneMap`, history `[N, H, ...]` with dt = 1 /
            policy_frequency s. Static road objects (obstacles, landmarks) are not agents.
        """
        self._sync_road()
        # controlled vehicles first (the ego first): a scene without them is a tail slice.
        # Record every vehicle on the road (also the ones left out of this scene), so
        # switching include_ego does not punch holes in the history.
        env = self._base
        all_vehicles, n_controlled = self._reader.scene_vehicles(env)
        n = len(all_vehicles) if include_ego else len(all_vehicles) - n_controlled

        time = hw.sim_time(env)
        dt = self.dt
        all_ids = self._ids_for(all_vehicles)
        all_rows = np.asarray(all_ids, dtype=np.int64)
        state, all_size = self._reader.states(all_vehicles)  # [n_all, 5], [n_all, 2]
        self._record(time, dt, all_rows, state)

        take = slice(len(all_vehicles) - n, None)  # the scene's vehicles come last
        rows = all_rows[take]
        pos = state[take, 0:2].copy()
        vel = state[take, 2:4].copy()
        head = state[take, 4].copy()
        size = all_size[take]
        history = self._history(time, dt, rows, pos, vel, head)
        # The arrays have the Scene's shapes and dtypes by construction; only finiteness and
        # unique ids (distinct vehicle objects) can fail, checked here in two cheap steps.
        # When one fails (or the scene is empty), `Scene.create` validates (and raises its
        # usual error).
        ids = all_ids[len(all_ids) - n :]
        if n and np.isfinite(state[take]).all() and len(set(ids)) == n:
            return Scene(
                ids=rows,
                position=pos,
                velocity=vel,
                heading=head,
                size=size,
                valid=np.ones(n, dtype=bool),
                time=time,
                lanes=self._lanes,
                history=history,
            )
        return Scene.create(
            pos,
            vel,
            ids=rows,
            heading=head,
            size=size,
            time=time,
            lanes=self._lanes,
            history=history,
        )

    def lane_of(self, agent_ids: np.ndarray) -> np.ndarray:
        """`[N]` int, each vehicle's own highway-env lane (`vehicle.lane_index`) as an index
        into `lanes`, -1 where the vehicle has no lane index in the map."""
        self._sync_road()
        ids = np.asarray(agent_ids, dtype=np.int64).reshape(-1)
        out = np.full(ids.shape[0], -1, dtype=np.int64)
        for k, agent in enumerate(ids.tolist()):
            li = hw.lane_index_of(self.vehicle_of(agent))
            if li is not None:
                out[k] = self._lane_index.get(li, -1)
        return out


def scene_from_env(env: Any, include_ego: bool = True) -> Scene:
    """One-off `Scene` of an env (fresh ids 0..N-1 in road order, history of one step).

    Use a `HighwaySceneAdapter` across steps: it keeps ids stable, caches the lane map and
    fills the history.
    """
    return HighwaySceneAdapter(env, history_steps=1).scene(include_ego=include_ego)
