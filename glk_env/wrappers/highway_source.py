"""`HighwaySource`: a highway-env env as a `glk_env.wrappers.source.SceneSource`.

The vehicles behind the Kinematics rows, the observation's layout and drawing through the
viewer. What is read from highway-env's live objects is read by `glk_env.sim.highway_env`;
this module pairs rows with agent ids and undoes the row shuffle (`unshuffle`, pure numpy).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from glk_env.scene import Scene
from glk_env.sim import highway_env as hw
from glk_env.wrappers.highway_scene import HighwaySceneAdapter
from glk_env.wrappers.source import ObservationLayout, ObservedRows, timing_of

__all__ = ["HighwaySource", "unshuffle"]

_STRAIGHT_SPACING_M = 1.0e6  # m, one segment per straight highway-env lane


def _normalised(values: dict[str, np.ndarray], feats: Sequence[str],
                options: hw.KinematicsOptions) -> np.ndarray:
    """`[n, F]` float32, `values[f]` for each of `feats`, normalised as Kinematics does:
    `v -> -1 + (v - lo) * 2 / (hi - lo)` (`utils.lmap` to [-1, 1]) for the features in
    `features_range`, clipped to [-1, 1] when `clip`."""
    fr = options.features_range or {}
    n = len(next(iter(values.values())))
    out = np.zeros((n, len(feats)), dtype=np.float32)
    for j, f in enumerate(feats):
        v = values[f]
        if options.normalize and f in fr:
            lo, hi = fr[f]
            v = -1.0 + (v - lo) * 2.0 / (hi - lo)
            if options.clip:
                v = np.clip(v, -1.0, 1.0)
        out[:, j] = v.astype(np.float32)
    return out


def unshuffle(objs: list[Any], options: hw.KinematicsOptions, observation: Any,
              position: np.ndarray, velocity: np.ndarray) -> list[Any]:
    """Reorder `objs[1:vehicles_count]` the way highway-env shuffled the observation's rows
    (`order="shuffled"`): rows and objects are matched on their presence/x/y/vx/vy features,
    normalised as Kinematics does, by least total absolute difference (`linear_sum_assignment`).

    Args:
        objs: the ego, then the listed objects (handles, only moved around).
        options: the observation's Kinematics options.
        observation: the observation (`[vehicles_count, F]`, or a dict with "observation").
        position, velocity: `[m, 2]` m, m/s of `objs[:vehicles_count]` (ego first).

    Returns:
        `objs` with rows 1..vehicles_count-1 in the observation's order; None marks an empty
        row shuffled into the middle.
    """
    from scipy.optimize import linear_sum_assignment

    vc = int(options.vehicles_count)
    feats = [f for f in ("presence", "x", "y", "vx", "vy") if f in options.features]
    obs = np.asarray(observation["observation"] if isinstance(observation, dict)
                     else observation).reshape(vc, len(options.features))
    shuffled = obs[1:, [options.features.index(f) for f in feats]].astype(np.float64)
    ego, others = objs[0], objs[1:vc]
    mine = np.zeros_like(shuffled)  # [vc-1, F]
    if others:
        pos, vel = position[1 : 1 + len(others)], velocity[1 : 1 + len(others)]
        if not options.absolute:
            pos, vel = pos - position[0], vel - velocity[0]
        table = {"presence": np.ones(len(others)), "x": pos[:, 0], "y": pos[:, 1],
                 "vx": vel[:, 0], "vy": vel[:, 1]}
        mine[: len(others)] = _normalised(table, feats, options)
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
      reset: `glk_env.sim.highway_env.hook_listing`): envs such as intersection-v0 remove and
      spawn vehicles after observing, and a vehicle removed after the observation is an
      empty row. With `order="shuffled"` the rows are matched back to the list (`unshuffle`,
      needs x and y among the features). Static road objects (obstacles) in the rows are
      listed with their positions. Any other observation type: the ego and its `count - 1`
      nearest vehicles within `PERCEPTION_DISTANCE`.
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
        if not hw.has_road(base):
            raise ValueError(
                f"{type(base).__name__} is neither a highway-env env nor a SceneSource: pass "
                "PredictionWrapper(env, source=...) (see glk_env.wrappers.source)"
            )
        self._env = env
        self._base = base  # the same object for the env's life; `.unwrapped` walks wrappers
        self.adapter = adapter if adapter is not None else HighwaySceneAdapter(
            env, straight_spacing_m=_STRAIGHT_SPACING_M)
        options = hw.kinematics_options(base)
        self._kinematic = options is not None
        if (options is not None and options.order == "shuffled"
                and int(options.vehicles_count) > 2 and not {"x", "y"} <= set(options.features)):
            raise ValueError(
                f"observation order='shuffled' needs 'x' and 'y' among the Kinematics features "
                f"(got {list(options.features)}): the wrapper follows highway-env's shuffle by "
                "matching rows to vehicles on their positions"
            )
        self._count = 1  # slots asked for (the hook lists as many)
        self._scene: Scene | None = None  # the last scene built (for `_nearest`)

    def glk_scene(self) -> Scene:
        # highway-env makes a new observation type at every reset: hook it before its next
        # observation (the reset's own was made from the road as it is now)
        if self._kinematic:
            hw.hook_listing(self._base, self._count)
        self._scene = self.adapter.scene(include_ego=True)
        return self._scene

    def glk_observed(self, count: int, observation: Any = None) -> ObservedRows:
        base = self._base
        ego = hw.ego_of(base)
        vehicles = hw.road_vehicle_ids(base) if ego is not None else set()
        if not vehicles:
            return ObservedRows(np.full(count, -1, dtype=np.int64), origin=np.zeros(2))
        origin = hw.positions([ego])[0]
        rows = hw.kinematics_rows(base) if self._kinematic else None
        if rows is None:
            return ObservedRows(self._nearest(ego, origin, count), origin=origin)
        vc, order = rows
        self._count = max(self._count, count)
        objs = hw.listed_objects(base, count)
        if order == "shuffled" and vc > 2 and observation is not None:
            options = hw.kinematics_options(base)
            assert options is not None
            position, velocity = hw.object_motion(objs[:vc])
            objs = unshuffle(objs, options, observation, position, velocity)
        objs = objs[:count]  # None marks an empty row shuffled into the middle
        id_of = self.adapter.id_of
        # a vehicle the env removed after observing it is no longer on the road: its row is
        # empty, not a static object
        ids = [id_of(o) if o is not None and id(o) in vehicles else -1 for o in objs]
        ids += [-1] * (count - len(ids))
        static_xy = None
        if any(o is not None and k < 0 for o, k in zip(objs, ids, strict=False)):
            objects = hw.road_object_ids(base)
            for k, o in enumerate(objs):
                if o is not None and ids[k] < 0 and id(o) in objects:
                    if static_xy is None:
                        static_xy = np.full((count, 2), np.nan)
                    static_xy[k] = hw.positions([o])[0]
        return ObservedRows(np.array(ids, dtype=np.int64), origin=origin, static_xy=static_xy)

    def _nearest(self, ego: Any, origin: np.ndarray, count: int) -> np.ndarray:
        """`[count]` ids: the ego, then its `count - 1` nearest vehicles within
        `PERCEPTION_DISTANCE` (nearest first, -1 padded)."""
        scene = self._scene if self._scene is not None else self.glk_scene()
        ego_id = self.adapter.id_of(ego)
        dist = np.hypot(*(scene.position - origin).T)
        dist[scene.ids == ego_id] = np.inf
        dist[~scene.valid] = np.inf
        near = np.argsort(dist, kind="stable")[: count - 1]
        near = near[dist[near] < hw.perception_distance(self._base)]
        ids = np.full(count, -1, dtype=np.int64)
        ids[0] = ego_id
        ids[1 : 1 + near.size] = scene.ids[near]
        return ids

    def glk_layout(self) -> ObservationLayout:
        base = self._base
        options = hw.kinematics_options(base) if self._kinematic else None
        if options is not None:
            return ObservationLayout.from_kinematics(options, base.config)
        duration, step, timing = timing_of(base.config)
        return ObservationLayout(duration_s=duration, step_s=step, options=timing)

    def glk_pixel_map(self) -> Callable[[np.ndarray], np.ndarray] | None:
        transform = hw.viewer_transform(self._base)
        if transform is None:
            return None
        from glk_env.render.draw import world_to_pixel

        origin, scaling = transform
        return lambda xy: world_to_pixel(xy, origin, scaling)

    def glk_hidden_ids(self, scene: Scene) -> np.ndarray:
        """Ids of `scene` whose vehicle has crashed or is no longer on the road."""
        on_road = hw.road_vehicle_ids(self._base)
        hidden = []
        for agent in scene.ids.tolist():
            try:
                vehicle = self.adapter.vehicle_of(agent)
            except KeyError:
                hidden.append(agent)
                continue
            if hw.is_crashed(vehicle) or id(vehicle) not in on_road:
                hidden.append(agent)
        return np.asarray(hidden, dtype=np.int64)
