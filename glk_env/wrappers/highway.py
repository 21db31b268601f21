"""highway-env -> `Scene`: the road network as a `LaneMap`, the vehicles as batched arrays.

Frame: highway-env's own world frame, unchanged (x, y in m; headings in rad counter-clockwise
from +x in that frame, i.e. `atan2(vy, vx)`; highway-env draws y downwards on screen, which
does not change the maths).

Two pieces:

- `lane_map_from_road(network)` samples every lane of a `RoadNetwork` (any `AbstractLane`:
  straight, circular, sine, poly lanes) along its centre line `lane.position(s, 0)`, and builds
  the successor graph from the network graph with highway-env's own rule (`next_lane`).
- `HighwaySceneAdapter(env)` turns the env's vehicles into a `Scene` each step, with stable
  integer ids and a short history, caching the lane map per road object.
- `HighwaySource(env)`: the env as a `glk_env.wrappers.source.SceneSource` for
  `PredictionWrapper` (the vehicles behind the Kinematics rows, the observation's layout,
  drawing through the viewer).

This is the only module of glk_env outside `envs/` that reads highway-env's live objects
(observation type, road, vehicles, viewer).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable
from typing import Any

import numpy as np

from glk_env.geometry.lane_map import LaneMap
from glk_env.history import STATE_DIM, HistoryBuffer
from glk_env.scene import AgentHistory, Scene
from glk_env.wrappers.source import ObservationLayout, ObservedRows, timing_of

__all__ = [
    "HighwaySceneAdapter",
    "HighwaySource",
    "LaneIndex",
    "lane_id_of",
    "lane_map_from_road",
    "sample_lane",
    "scene_from_env",
]

LaneIndex = tuple[Hashable, Hashable, int]

# Heading change allowed between two consecutive samples of a curved lane (rad). With a chord
# of angle dphi the polyline's turning-angle curvature is dphi / (2 r sin(dphi / 2)), which
# overestimates 1/r by dphi^2 / 24: 0.01 % at 0.05 rad.
_MAX_TURN_PER_SAMPLE = 0.05


def lane_id_of(lane_index: LaneIndex) -> str:
    """The LaneMap id of a highway-env lane index: `("a", "b", 0) -> "a>b>0"`."""
    a, b, i = lane_index
    return f"{a}>{b}>{i}"


def _sample_count(length: float, spacing: float) -> int:
    return max(1, math.ceil(length / spacing - 1e-9))


def sample_lane(
    lane: Any,
    spacing_m: float = 1.0,
    straight_spacing_m: float | None = None,
) -> np.ndarray:
    """`[K, 2]` m, the centre line `lane.position(s, 0)` of one highway-env lane.

    Samples are evenly spaced in s at most `spacing_m` apart and always include both ends
    (s = 0 and s = lane.length). Curved lanes are sampled more densely where needed so that
    consecutive samples differ by at most 0.05 rad of heading (arcs: spacing <= 0.05 r), which
    keeps the polyline's turning-angle curvature within 0.01 % of the lane's.

    Args:
        lane: a highway-env `AbstractLane` (needs `length`, `position(s, lateral)`;
            `heading_at(s)` is used to refine curved lanes of unknown type).
        spacing_m: maximum sample spacing along s, m (> 0).
        straight_spacing_m: spacing for exact `StraightLane`s (which need only their two
            ends for exact geometry); default `spacing_m`.
    """
    from highway_env.road.lane import CircularLane, StraightLane

    if not (np.isfinite(spacing_m) and spacing_m > 0):
        raise ValueError(f"spacing_m must be > 0, got {spacing_m!r}")
    if straight_spacing_m is not None and not (
        np.isfinite(straight_spacing_m) and straight_spacing_m > 0
    ):
        raise ValueError(f"straight_spacing_m must be > 0, got {straight_spacing_m!r}")
    length = float(lane.length)
    if not np.isfinite(length):
        raise ValueError(f"lane {lane!r} has non-finite length {length!r}")
    kind = type(lane)
    if length <= 0.0:
        # A zero-length StraightLane has a NaN direction, so position() is NaN: use its start.
        point = lane.start if kind is StraightLane else lane.position(0.0, 0.0)
        point = np.asarray(point, dtype=np.float64).reshape(1, 2)
        if not np.all(np.isfinite(point)):
            raise ValueError(f"lane {lane!r} of length {length} has no finite position")
        return point

    if kind is StraightLane:
        step = spacing_m if straight_spacing_m is None else straight_spacing_m
        s = np.linspace(0.0, length, _sample_count(length, step) + 1)
        # position(s, 0) = start + s * direction
        return lane.start[None, :] + s[:, None] * lane.direction[None, :]
    if kind is CircularLane:
        radius = float(lane.radius)
        step = min(spacing_m, _MAX_TURN_PER_SAMPLE * radius) if radius > 0 else spacing_m
        s = np.linspace(0.0, length, _sample_count(length, step) + 1)
        # position(s, 0) = center + r (cos phi, sin phi), phi = direction s / r + start_phase
        phi = lane.direction * s / radius + lane.start_phase
        return lane.center[None, :] + radius * np.stack([np.cos(phi), np.sin(phi)], axis=1)

    # Any other lane type: sample through its own API, refining until the heading change
    # between consecutive samples is small (SineLane, PolyLane, user lanes).
    count = _sample_count(length, spacing_m)
    for _ in range(6):
        s = np.linspace(0.0, length, count + 1)
        heading = np.array([float(lane.heading_at(si)) for si in s])
        turn = np.abs((np.diff(heading) + np.pi) % (2 * np.pi) - np.pi)
        worst = float(turn.max()) if turn.size else 0.0
        if worst <= _MAX_TURN_PER_SAMPLE or not np.isfinite(worst):
            break
        count = math.ceil(count * min(8.0, worst / _MAX_TURN_PER_SAMPLE * 1.05))
    return np.array([lane.position(si, 0.0) for si in s], dtype=np.float64).reshape(-1, 2)


def _lane_width(lane: Any) -> float | None:
    try:
        width = float(lane.width_at(0.0))
    except (AttributeError, TypeError, ValueError):
        return None
    return width if np.isfinite(width) and width > 0 else None


def _successors(graph: dict[Any, Any], indices: list[LaneIndex], lanes: list[Any],
                polylines: list[np.ndarray], max_gap_m: float,
                max_heading_change_rad: float) -> list[list[int]]:
    """Per lane, the indices of its successors by `RoadNetwork.next_lane`'s rule, kept when
    the joint is at most `max_gap_m` wide and turns at most `max_heading_change_rad`."""
    index = {li: k for k, li in enumerate(indices)}
    successors: list[list[int]] = []
    for (a, b, i), lane, poly in zip(indices, lanes, polylines, strict=True):
        end = poly[-1]
        end_heading = float(lane.heading_at(float(lane.length)))
        nexts: list[int] = []
        for c, next_lanes in graph.get(b, {}).items():
            if not next_lanes:
                continue
            if len(next_lanes) == len(graph[a][b]):
                j = i
            else:
                j = int(np.argmin([float(nl.distance(end)) for nl in next_lanes]))
            nxt = next_lanes[j]
            start = polylines[index[(b, c, j)]][0]
            turn = abs((float(nxt.heading_at(0.0)) - end_heading + np.pi) % (2 * np.pi) - np.pi)
            if float(np.hypot(*(start - end))) <= max_gap_m and turn <= max_heading_change_rad:
                nexts.append(index[(b, c, j)])
        successors.append(nexts)
    return successors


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
        spacing_m: maximum sample spacing along each lane, m (see `sample_lane`).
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
    network = getattr(road_network, "network", road_network)
    graph = getattr(network, "graph", None)
    if not isinstance(graph, dict):
        raise ValueError(
            f"road_network must be a highway-env RoadNetwork (with a .graph dict), "
            f"got {type(road_network).__name__}"
        )
    if not (np.isfinite(max_gap_m) and max_gap_m >= 0):
        raise ValueError(f"max_gap_m must be >= 0, got {max_gap_m!r}")
    if not (max_heading_change_rad >= 0):
        raise ValueError(f"max_heading_change_rad must be >= 0, got {max_heading_change_rad!r}")

    indices: list[LaneIndex] = []
    lanes: list[Any] = []
    for a, to_dict in graph.items():
        for b, road_lanes in to_dict.items():
            for i, lane in enumerate(road_lanes):
                indices.append((a, b, i))
                lanes.append(lane)
    index = {li: k for k, li in enumerate(indices)}
    polylines = [sample_lane(lane, spacing_m, straight_spacing_m) for lane in lanes]
    widths = [_lane_width(lane) for lane in lanes]

    successors = _successors(graph, indices, lanes, polylines, max_gap_m,
                             max_heading_change_rad)
    lane_map = LaneMap.from_polylines(
        polylines,
        ids=[lane_id_of(li) for li in indices],
        widths=widths,
        successors=successors,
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
        return self._env.unwrapped

    def _sync_road(self) -> Any:
        road = getattr(self.env, "road", None)
        if road is None:
            raise ValueError("the env has no road yet: call env.reset() before building scenes")
        if road is not self._road:
            self._road = road
            self._lanes, self._lane_index = lane_map_from_road(
                road.network, self.spacing_m, straight_spacing_m=self.straight_spacing_m,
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
        return self.env.vehicle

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
        out = []
        for v in vehicles:
            k = self._id_of.get(id(v))
            if k is None:
                k = len(self._vehicles)
                self._id_of[id(v)] = k
                self._vehicles.append(v)
            out.append(k)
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
        return self._ring.history(self._step_of(time, dt), rows, pos, vel, head)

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
        road = self._sync_road()
        env = self.env
        controlled = [v for v in (getattr(env, "controlled_vehicles", None) or []) if v is not None]
        ego = env.vehicle
        if ego is not None and all(v is not ego for v in controlled):
            controlled.insert(0, ego)
        controlled_ids = {id(v) for v in controlled}
        on_road = {id(v) for v in road.vehicles}
        others = [v for v in road.vehicles if id(v) not in controlled_ids]
        # Record every vehicle on the road (also the ones left out of this scene), so
        # switching include_ego does not punch holes in the history.
        all_vehicles = [v for v in controlled if id(v) in on_road] + others
        n = len(all_vehicles) if include_ego else len(others)

        time = float(env.time)
        dt = self.dt
        all_ids = self._ids_for(all_vehicles)
        all_rows = np.asarray(all_ids, dtype=np.int64)
        state, all_size = _vehicle_states(all_vehicles)  # [n_all, 5], [n_all, 2]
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
            li = getattr(self.vehicle_of(agent), "lane_index", None)
            if li is not None:
                out[k] = self._lane_index.get(tuple(li), -1)
        return out


def _plain_kinematics(cls: type) -> bool:
    """Whether vehicles of `cls` have highway-env's own `velocity`, `speed * (cos heading,
    sin heading)` (`RoadObject.direction`): a few attribute look-ups per class and step."""
    from highway_env.vehicle.kinematics import Vehicle
    from highway_env.vehicle.objects import RoadObject

    velocity = getattr(cls, "velocity", None)
    return (velocity is Vehicle.velocity or velocity is RoadObject.velocity) and (
        getattr(cls, "direction", None) is RoadObject.direction
    )


def _vehicle_states(vehicles: list[Any]) -> tuple[np.ndarray, np.ndarray]:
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


def scene_from_env(env: Any, include_ego: bool = True) -> Scene:
    """One-off `Scene` of an env (fresh ids 0..N-1 in road order, history of one step).

    Use a `HighwaySceneAdapter` across steps: it keeps ids stable, caches the lane map and
    fills the history.
    """
    return HighwaySceneAdapter(env, history_steps=1).scene(include_ego=include_ego)



# ---------------------------------------------------------------------- SceneSource
_STRAIGHT_SPACING_M = 1.0e6  # m, one segment per straight highway-env lane
_KINEMATICS = ("vehicles_count", "features", "absolute", "normalize")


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
    `listed`), then observes. Some envs change the road after observing it in `step`
    (intersection-v0 removes and spawns vehicles), so listing the road afterwards could pair
    a row with another vehicle's prediction. A plain object, not a closure over the source,
    so that copies of the env carry their own."""

    def __init__(self, obs_type: Any, k_slots: int) -> None:
        self.obs_type = obs_type
        self.observe = obs_type.observe  # the bound original
        self.k_slots = k_slots
        self.listed: list[Any] | None = None  # None: not observed since the hook was set

    def __call__(self) -> Any:
        self.listed = _listing(self.obs_type, self.k_slots)
        return self.observe()


def _unshuffle(objs: list[Any], obs_type: Any, observation: Any) -> list[Any]:
    """Reorder `objs[1:vehicles_count]` the way highway-env shuffled the observation's rows
    (`order="shuffled"`): rows and objects are matched on their presence/x/y/vx/vy features,
    normalised as Kinematics does (`linear_sum_assignment`)."""
    from scipy.optimize import linear_sum_assignment

    vc = int(obs_type.vehicles_count)
    feats = [f for f in ("presence", "x", "y", "vx", "vy") if f in obs_type.features]
    obs = np.asarray(observation["observation"] if isinstance(observation, dict)
                     else observation).reshape(vc, len(obs_type.features))
    shuffled = obs[1:, [obs_type.features.index(f) for f in feats]].astype(np.float64)
    ego, others = objs[0], objs[1:vc]
    mine = np.zeros_like(shuffled)  # [vc-1, F]
    if others:
        pos = np.array([o.position for o in others], dtype=np.float64)
        vel = np.array([o.velocity for o in others], dtype=np.float64)
        if not obs_type.absolute:
            pos, vel = pos - ego.position, vel - ego.velocity
        table = {"presence": np.ones(len(others)), "x": pos[:, 0], "y": pos[:, 1],
                 "vx": vel[:, 0], "vy": vel[:, 1]}
        fr = obs_type.features_range or {}
        for j, f in enumerate(feats):
            v = table[f]
            if obs_type.normalize and f in fr:
                lo, hi = fr[f]
                v = -1.0 + (v - lo) * 2.0 / (hi - lo)  # utils.lmap to [-1, 1]
                if obs_type.clip:
                    v = np.clip(v, -1.0, 1.0)
            mine[: len(others), j] = v.astype(np.float32)
    cost = np.abs(shuffled[:, None, :] - mine[None, :, :]).sum(axis=2)
    r, c = linear_sum_assignment(cost)
    padded = [*others, *([None] * (vc - 1 - len(others)))]
    return [ego, *[padded[j] for j in c[np.argsort(r)]], *objs[vc:]]


class HighwaySource:
    """A highway-env env as a `glk_env.wrappers.source.SceneSource`.

    - Scene: a `HighwaySceneAdapter` (straight lanes as single segments: highway-env's 10 km
      roads sampled every metre would make every lane projection 5000x dearer).
    - Observed rows with a Kinematics observation: the ego, then
      `road.close_objects_to(ego, PERCEPTION_DISTANCE, count, see_behind, sort=order ==
      "sorted", vehicles_only=not include_obstacles)`, listed when the observation is made
      (the observation's `observe` is wrapped to record it, from the first scene after each
      reset): envs such as intersection-v0 remove and spawn vehicles after observing, and a
      vehicle removed after the observation is an empty row. With `order="shuffled"` the
      rows are matched back to the list (`_unshuffle`, needs x and y among the features).
      Static road objects (obstacles) in the rows are listed with their positions. Any other
      observation type: the ego and its `count - 1` nearest vehicles within
      `PERCEPTION_DISTANCE`.
    - Layout: the Kinematics options (`ObservationLayout.from_kinematics`).
    - Drawing: highway-env's viewer (`sim_surface.origin`, `.scaling`: the map of `pos2pix`)
      as left by the last render; crashed vehicles and vehicles off the road are hidden.

    Args:
        env: a highway-env env (wrappers are looked through via `.unwrapped`).
        adapter: the scene adapter (`scene(include_ego=True) -> Scene`, `id_of(vehicle)`,
            `vehicle_of(id)`), default a new `HighwaySceneAdapter`.

    Raises:
        ValueError: not a highway-env env, or `order="shuffled"` without x and y features.
    """

    def __init__(self, env: Any, adapter: Any = None) -> None:
        base = env.unwrapped
        if not hasattr(base, "road"):
            raise ValueError(
                f"{type(base).__name__} is neither a highway-env env nor a SceneSource: pass "
                "PredictionWrapper(env, source=...) (see glk_env.wrappers.source)"
            )
        self._env = env
        self._base = base  # the same object for the env's life; `.unwrapped` walks wrappers
        self.adapter = adapter if adapter is not None else HighwaySceneAdapter(
            env, straight_spacing_m=_STRAIGHT_SPACING_M)
        obs_type: Any = getattr(base, "observation_type", None)
        self._kinematic = all(hasattr(obs_type, a) for a in _KINEMATICS)
        if (self._kinematic and obs_type.order == "shuffled"
                and int(obs_type.vehicles_count) > 2 and not {"x", "y"} <= set(obs_type.features)):
            raise ValueError(
                f"observation order='shuffled' needs 'x' and 'y' among the Kinematics features "
                f"(got {list(obs_type.features)}): the wrapper follows highway-env's shuffle by "
                "matching rows to vehicles on their positions"
            )
        self._count = 1  # slots asked for (the hook lists as many)
        self._scene: Scene | None = None  # the last scene built (for `_nearest`)

    def glk_scene(self) -> Scene:
        obs_type = self._base.observation_type
        # highway-env makes a new observation type at every reset: hook it before its next
        # observation (the reset's own was made from the road as it is now)
        if self._kinematic and not isinstance(obs_type.observe, _ListingObserve):
            obs_type.observe = _ListingObserve(obs_type, self._count)
        self._scene = self.adapter.scene(include_ego=True)
        return self._scene

    def glk_observed(self, count: int, observation: Any = None) -> ObservedRows:
        base = self._base
        ego = getattr(base, "vehicle", None)
        none = ObservedRows(np.full(count, -1, dtype=np.int64), origin=np.zeros(2))
        if ego is None or not base.road.vehicles:
            return none
        origin = np.asarray(ego.position, dtype=np.float64)
        if not self._kinematic:
            return ObservedRows(self._nearest(ego, origin, count), origin=origin)
        obs_type = base.observation_type
        hook = obs_type.observe
        if isinstance(hook, _ListingObserve):
            hook.k_slots = self._count = max(self._count, count)
        listed = hook.listed if isinstance(hook, _ListingObserve) else None
        objs = list(listed) if listed is not None else _listing(obs_type, count)
        if obs_type.order == "shuffled" and int(obs_type.vehicles_count) > 2 and \
                observation is not None:
            objs = _unshuffle(objs, obs_type, observation)
        objs = objs[:count]  # None marks an empty row shuffled into the middle
        vehicles = {id(v) for v in base.road.vehicles}
        objects = {id(o) for o in getattr(base.road, "objects", ())}
        ids = np.full(count, -1, dtype=np.int64)
        static_xy = None
        for k, o in enumerate(objs):
            # a vehicle the env removed after observing it is no longer on the road: its
            # row is empty, not a static object
            if o is not None and id(o) in vehicles:
                ids[k] = self.adapter.id_of(o)
            elif o is not None and id(o) in objects:
                if static_xy is None:
                    static_xy = np.full((count, 2), np.nan)
                static_xy[k] = o.position
        return ObservedRows(ids, origin=origin, static_xy=static_xy)

    def _nearest(self, ego: Any, origin: np.ndarray, count: int) -> np.ndarray:
        """`[count]` ids: the ego, then its `count - 1` nearest vehicles within
        `PERCEPTION_DISTANCE` (nearest first, -1 padded)."""
        scene = self._scene if self._scene is not None else self.glk_scene()
        ego_id = self.adapter.id_of(ego)
        dist = np.hypot(*(scene.position - origin).T)
        dist[scene.ids == ego_id] = np.inf
        dist[~scene.valid] = np.inf
        near = np.argsort(dist, kind="stable")[: count - 1]
        near = near[dist[near] < float(self._base.PERCEPTION_DISTANCE)]
        ids = np.full(count, -1, dtype=np.int64)
        ids[0] = ego_id
        ids[1 : 1 + near.size] = scene.ids[near]
        return ids

    def glk_layout(self) -> ObservationLayout:
        base = self._base
        if self._kinematic:
            return ObservationLayout.from_kinematics(base.observation_type, base.config)
        duration, step, options = timing_of(base.config)
        return ObservationLayout(duration_s=duration, step_s=step, options=options)

    def glk_pixel_map(self) -> Callable[[np.ndarray], np.ndarray] | None:
        surface = getattr(getattr(self._base, "viewer", None), "sim_surface", None)
        if surface is None:
            return None
        from glk_env.render.draw import world_to_pixel

        origin = np.asarray(surface.origin, dtype=np.float64)
        scaling = float(surface.scaling)
        return lambda xy: world_to_pixel(xy, origin, scaling)

    def glk_hidden_ids(self, scene: Scene) -> np.ndarray:
        """Ids of `scene` whose vehicle has crashed or is no longer on the road."""
        on_road = {id(v) for v in self._base.road.vehicles}
        hidden = []
        for agent in scene.ids.tolist():
            try:
                vehicle = self.adapter.vehicle_of(agent)
            except KeyError:
                hidden.append(agent)
                continue
            if bool(getattr(vehicle, "crashed", False)) or id(vehicle) not in on_road:
                hidden.append(agent)
        return np.asarray(hidden, dtype=np.int64)
