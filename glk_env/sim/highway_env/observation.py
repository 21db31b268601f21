"""highway-env's Kinematics observation (its options, the objects of its rows) and viewer."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from glk_env.sim.highway_env.vehicles import _base

__all__ = [
    "KinematicsOptions",
    "hook_listing",
    "kinematics_options",
    "kinematics_rows",
    "listed_objects",
    "observation_features",
    "viewer_transform",
]

_KINEMATICS = ("vehicles_count", "features", "absolute", "normalize")


@dataclass(frozen=True)
class KinematicsOptions:
    """The options of a Kinematics observation, as highway-env holds them (the attribute names
    `glk_env.wrappers.source.ObservationLayout.from_kinematics` reads)."""

    features: list[str]
    vehicles_count: Any
    features_range: Any
    absolute: Any
    normalize: Any
    clip: Any
    order: Any
    see_behind: Any


def kinematics_options(env: Any) -> KinematicsOptions | None:
    """The env's Kinematics observation options now (highway-env makes a new observation
    type at every reset), or None when its observation is no Kinematics one."""
    obs: Any = getattr(_base(env), "observation_type", None)
    if not all(hasattr(obs, a) for a in _KINEMATICS):
        return None
    return KinematicsOptions(
        features=list(obs.features), vehicles_count=obs.vehicles_count,
        features_range=getattr(obs, "features_range", None), absolute=obs.absolute,
        normalize=obs.normalize, clip=getattr(obs, "clip", True),
        order=getattr(obs, "order", None), see_behind=getattr(obs, "see_behind", None),
    )


def kinematics_rows(env: Any) -> tuple[int, Any] | None:
    """`(vehicles_count, order)` of the env's Kinematics observation now (what
    `kinematics_options` reads, without building the options), or None when its observation
    is no Kinematics one."""
    obs: Any = getattr(_base(env), "observation_type", None)
    if not all(hasattr(obs, a) for a in _KINEMATICS):
        return None
    return int(obs.vehicles_count), getattr(obs, "order", None)


def observation_features(env: Any) -> list[str] | None:
    """The feature names of the env's Kinematics-like observation (the replay env has the
    same `observation_type.features` face), or None."""
    features = getattr(getattr(_base(env), "observation_type", None), "features", None)
    return None if features is None else list(features)


def _listing_args(obs_type: Any, k_slots: int) -> tuple[Any, Any, int, dict[str, Any]]:
    """`(road, ego, count, keywords)` of the `close_objects_to` call that lists the ego's
    `max(k_slots, vehicles_count) - 1` objects, as the Kinematics observation calls it."""
    env = obs_type.env
    ego = getattr(obs_type, "observer_vehicle", None) or env.vehicle
    count = max(k_slots, int(obs_type.vehicles_count)) - 1
    keywords = {
        "count": count,
        "see_behind": obs_type.see_behind,
        "sort": obs_type.order == "sorted",
        "vehicles_only": not getattr(obs_type, "include_obstacles", True),
    }
    return env.road, ego, count, keywords


def _listing(obs_type: Any, k_slots: int) -> list[Any]:
    """The ego and the objects highway-env's Kinematics observation lists now, as many as
    `max(k_slots, vehicles_count)` (its own call: `close_objects_to` sorted or in road
    order, so the first `vehicles_count` are exactly the observation's rows)."""
    road, ego, count, keywords = _listing_args(obs_type, k_slots)
    if count <= 0:
        return [ego]
    close = road.close_objects_to(ego, obs_type.env.PERCEPTION_DISTANCE, **keywords)
    return [ego, *close]


class _RecordClose:
    """Stands in for `road.close_objects_to` during one `KinematicObservation.observe`: calls
    the road's own method and keeps the arguments and the result of its (single) call."""

    def __init__(self, close: Any) -> None:
        self.close = close  # the road's bound method
        self.calls: list[tuple[tuple[Any, ...], dict[str, Any], Any]] = []

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        out = self.close(*args, **kwargs)
        self.calls.append((args, kwargs, out))
        return out


def _observe_recording(obs_type: Any, observe: Any, k_slots: int) -> tuple[Any, list[Any] | None]:
    """`(observation, listing)`: `observe()` run once, with `_listing(obs_type, k_slots)` taken
    from the observation's own `close_objects_to` call when that call is the listing's (same
    ego, distance, count and flags), else None (the caller lists on its own).

    highway-env's `KinematicObservation.observe` lists the ego's `vehicles_count - 1`
    nearest objects with exactly the call `_listing` makes, and changes nothing on the road
    (`close_objects_to` is a pure function of the road), so its result is the listing; reusing
    it saves the second search of every vehicle on the road (~0.1 ms a highway-fast-v0 step).
    """
    env = obs_type.env
    road = getattr(env, "road", None)
    _, ego, count, keywords = _listing_args(obs_type, k_slots)
    if count <= 0 or not road or "close_objects_to" in getattr(road, "__dict__", {}):
        return observe(), None
    record = _RecordClose(road.close_objects_to)
    road.close_objects_to = record  # an instance attribute, only while observing
    try:
        out = observe()
    finally:
        del road.close_objects_to
    for args, kwargs, close in record.calls:
        if (len(args) == 2 and args[0] is ego and args[1] == env.PERCEPTION_DISTANCE
                and kwargs == keywords):
            return out, [ego, *close]
    return out, None


class _ListingObserve:
    """Stands in for a Kinematics observation's `observe`: records the objects of its rows
    (into `listed`) as it observes, read off the observation's own search where that is the
    listing's (`shares_search`), else listed first, then observed. Some envs change the road
    after observing it in `step` (intersection-v0 removes and spawns vehicles), so listing the
    road afterwards could pair a row with another vehicle's prediction. A plain object, not a
    closure over the source, so that copies of the env carry their own."""

    def __init__(self, obs_type: Any, k_slots: int) -> None:
        self.obs_type = obs_type
        self.observe = obs_type.observe  # the bound original
        self.k_slots = k_slots
        self.listed: list[Any] | None = None  # None: not observed since the hook was set

    def __call__(self) -> Any:
        if self.shares_search():
            out, listed = _observe_recording(self.obs_type, self.observe, self.k_slots)
            # not shared (no objects asked for): the road is as it was before observing
            self.listed = _listing(self.obs_type, self.k_slots) if listed is None else listed
            return out
        # the listing's own search, before observing (the reference of the shared one)
        self.listed = _listing(self.obs_type, self.k_slots)
        return self.observe()

    def shares_search(self) -> bool:
        """Whether the listing can be read off the observation's own search: highway-env's
        own `KinematicObservation.observe` (not an override), asked for no more rows than it
        lists."""
        from highway_env.envs.common.observation import KinematicObservation

        obs_type = self.obs_type
        return (type(obs_type).observe is KinematicObservation.observe
                and self.k_slots <= int(obs_type.vehicles_count))


def hook_listing(env: Any, k_slots: int) -> None:
    """Make the env's Kinematics observation record the objects of its rows (at least
    `k_slots`) whenever it observes; a no-op when its current observation type has the hook."""
    obs_type = _base(env).observation_type
    if not isinstance(obs_type.observe, _ListingObserve):
        obs_type.observe = _ListingObserve(obs_type, k_slots)


def listed_objects(env: Any, count: int) -> list[Any]:
    """The ego, then the objects of the Kinematics observation's rows (at least `count`
    entries when the road has them): as recorded at the last observation when
    `hook_listing` was set, else as the observation would list them now."""
    obs_type = _base(env).observation_type
    hook = obs_type.observe
    if isinstance(hook, _ListingObserve):
        hook.k_slots = max(hook.k_slots, count)
        if hook.listed is not None:
            return list(hook.listed)
    return _listing(obs_type, count)


def viewer_transform(env: Any) -> tuple[np.ndarray, float] | None:
    """`(origin [2] m, scaling px/m)` of the viewer's surface as left by the last render
    (`pixel = (xy - origin) * scaling`), or None before any render."""
    surface = getattr(getattr(_base(env), "viewer", None), "sim_surface", None)
    if surface is None:
        return None
    return np.asarray(surface.origin, dtype=np.float64), float(surface.scaling)
