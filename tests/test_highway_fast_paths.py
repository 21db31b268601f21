"""The highway-env fast paths equal their readable references, bit for bit.

- `VehicleReader.scene_vehicles` / `.states` against `scene_vehicles` / `vehicle_states`;
- the listing read off the Kinematics observation's own `close_objects_to` call (one search
  of the road a step) against `_listing`, the listing's own search;
- the adapter's scenes (which use the reader) against scenes built from the references.
"""

from __future__ import annotations

import gymnasium as gym
import highway_env  # noqa: F401  (registers the envs)
import numpy as np
import pytest

from glk_env.sim import highway_env as hw
from glk_env.sim.highway_env import observation as hobs
from glk_env.wrappers import HighwaySceneAdapter

ENVS = ("highway-fast-v0", "intersection-v0", "roundabout-v0", "merge-v0")


def _stepped(env_id: str, steps: int, seed: int = 0, **config):
    env = gym.make(env_id, config=config or None)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(int(rng.integers(env.action_space.n)))
        if terminated or truncated:
            break
    return env


@pytest.mark.parametrize("env_id", ENVS)
def test_vehicle_reader_equals_the_references(env_id: str) -> None:
    reader = hw.VehicleReader()
    env = gym.make(env_id)
    env.reset(seed=1)
    rng = np.random.default_rng(1)
    for _ in range(6):
        vehicles, n_controlled = reader.scene_vehicles(env)
        want_vehicles, want_n = hw.scene_vehicles(env)
        assert n_controlled == want_n
        assert [id(v) for v in vehicles] == [id(v) for v in want_vehicles]
        state, size = reader.states(vehicles)
        want_state, want_size = hw.vehicle_states(want_vehicles)
        assert state.tobytes() == want_state.tobytes()
        assert size.tobytes() == want_size.tobytes()
        _, _, terminated, truncated, _ = env.step(int(rng.integers(env.action_space.n)))
        if terminated or truncated:
            break


def test_vehicle_reader_off_road_ego_and_empty() -> None:
    reader = hw.VehicleReader()
    env = _stepped("highway-fast-v0", 1)
    base = env.unwrapped
    ego = base.vehicle
    base.road.vehicles.remove(ego)  # the ego off the road: the reference's path
    vehicles, n_controlled = reader.scene_vehicles(env)
    want, want_n = hw.scene_vehicles(env)
    assert n_controlled == want_n == 0
    assert [id(v) for v in vehicles] == [id(v) for v in want]
    state, size = reader.states([])
    assert state.shape == (0, 5) and size.shape == (0, 2)


def test_vehicle_reader_other_kinematics_use_their_velocity() -> None:
    """A vehicle class with its own `velocity` property: read through it, as the reference."""
    env = _stepped("highway-fast-v0", 2)
    vehicles, _ = hw.scene_vehicles(env)
    cls = type(vehicles[1])
    slipping = type("Slipping", (cls,), {"velocity": property(lambda self: np.array([1.0, 2.0]))})
    vehicles[1].__class__ = slipping
    state, size = hw.VehicleReader().states(vehicles)
    want_state, want_size = hw.vehicle_states(vehicles)
    assert state.tobytes() == want_state.tobytes() and size.tobytes() == want_size.tobytes()
    assert state[1, 2:4].tolist() == [1.0, 2.0]


@pytest.mark.parametrize(("env_id", "config"), [
    ("highway-fast-v0", {}),
    ("intersection-v0", {}),
    ("highway-fast-v0", {"observation": {"type": "Kinematics", "order": "shuffled"}}),
    ("highway-fast-v0", {"observation": {"type": "Kinematics", "see_behind": False,
                                         "vehicles_count": 7}}),
    ("highway-fast-v0", {"observation": {"type": "Kinematics", "vehicles_count": 1}}),
])
def test_shared_listing_equals_its_own_search(env_id: str, config: dict) -> None:
    env = _stepped(env_id, 2, **config)
    obs_type = env.unwrapped.observation_type
    hobs.hook_listing(env, min(3, int(obs_type.vehicles_count)))
    hook = obs_type.observe
    assert hook.shares_search()
    searches = []
    road = env.unwrapped.road
    original = type(road).close_objects_to

    def counting(self, *args, **kwargs):
        searches.append(1)
        return original(self, *args, **kwargs)

    for step in range(4):
        want = hobs._listing(obs_type, hook.k_slots)  # the road as it is now
        type(road).close_objects_to = counting
        try:
            searches.clear()
            hook()
        finally:
            type(road).close_objects_to = original
        assert [id(o) for o in hook.listed] == [id(o) for o in want], step
        assert len(searches) <= 1  # the observation's own search only
        assert "close_objects_to" not in vars(road)
        env.step(1)


def test_more_slots_than_rows_list_on_their_own() -> None:
    env = _stepped("highway-fast-v0", 1)
    obs_type = env.unwrapped.observation_type
    hobs.hook_listing(env, 8)  # 8 slots > the observation's 5 rows
    hook = obs_type.observe
    assert not hook.shares_search()
    want = hobs._listing(obs_type, 8)
    hook()
    assert [id(o) for o in hook.listed] == [id(o) for o in want]
    assert len(hook.listed) == 8


@pytest.mark.parametrize("env_id", ["highway-fast-v0", "intersection-v0"])
def test_adapter_scenes_equal_scenes_from_the_references(env_id: str) -> None:
    env = gym.make(env_id)
    env.reset(seed=2)
    adapter = HighwaySceneAdapter(env)
    rng = np.random.default_rng(2)
    for _ in range(8):
        scene = adapter.scene()
        vehicles, _ = hw.scene_vehicles(env)
        state, size = hw.vehicle_states(vehicles)
        assert scene.ids.tolist() == [adapter.id_of(v) for v in vehicles]
        assert scene.position.tobytes() == state[:, 0:2].copy().tobytes()
        assert scene.velocity.tobytes() == state[:, 2:4].copy().tobytes()
        assert scene.heading.tobytes() == state[:, 4].copy().tobytes()
        assert scene.size.tobytes() == size.tobytes()
        _, _, terminated, truncated, _ = env.step(int(rng.integers(env.action_space.n)))
        if terminated or truncated:
            break


def _observed_reference(source, count: int, observation=None):
    """`HighwaySource.glk_observed` as it was written before its fast path (the readable
    reference): the ids and static objects of the listed rows, one object at a time."""
    from glk_env.wrappers.highway_source import unshuffle
    from glk_env.wrappers.source import ObservedRows

    base = source._base
    ego = hw.ego_of(base)
    none = ObservedRows(np.full(count, -1, dtype=np.int64), origin=np.zeros(2))
    vehicles = hw.road_vehicle_ids(base) if ego is not None else set()
    if not vehicles:
        return none
    origin = hw.positions([ego])[0]
    options = hw.kinematics_options(base) if source._kinematic else None
    if options is None:
        return ObservedRows(source._nearest(ego, origin, count), origin=origin)
    objs = hw.listed_objects(base, count)
    vc = int(options.vehicles_count)
    if options.order == "shuffled" and vc > 2 and observation is not None:
        position, velocity = hw.object_motion(objs[:vc])
        objs = unshuffle(objs, options, observation, position, velocity)
    objs = objs[:count]
    objects = hw.road_object_ids(base)
    ids = np.full(count, -1, dtype=np.int64)
    static_xy = None
    for k, o in enumerate(objs):
        if o is not None and id(o) in vehicles:
            ids[k] = source.adapter.id_of(o)
        elif o is not None and id(o) in objects:
            if static_xy is None:
                static_xy = np.full((count, 2), np.nan)
            static_xy[k] = hw.positions([o])[0]
    return ObservedRows(ids, origin=origin, static_xy=static_xy)


@pytest.mark.parametrize(("env_id", "config", "count"), [
    ("highway-fast-v0", {}, 5),
    ("highway-fast-v0", {}, 8),
    ("intersection-v0", {}, 5),
    ("highway-fast-v0", {"observation": {"type": "Kinematics", "order": "shuffled"}}, 5),
    ("highway-fast-v0", {"observation": {"type": "TimeToCollision"}}, 4),
])
def test_observed_rows_equal_the_reference(env_id: str, config: dict, count: int) -> None:
    from glk_env.wrappers.highway import HighwaySource

    env = gym.make(env_id, config=config or None)
    obs, _ = env.reset(seed=3)
    source = HighwaySource(env)
    rng = np.random.default_rng(3)
    for _ in range(6):
        source.glk_scene()
        got = source.glk_observed(count, obs)
        want = _observed_reference(source, count, obs)
        assert got.ids.dtype == want.ids.dtype and got.ids.tolist() == want.ids.tolist()
        assert got.origin.tobytes() == want.origin.tobytes()
        assert (got.static_xy is None) == (want.static_xy is None)
        if want.static_xy is not None:
            np.testing.assert_array_equal(got.static_xy, want.static_xy)
        obs, _, terminated, truncated, _ = env.step(int(rng.integers(env.action_space.n)))
        if terminated or truncated:
            break


def test_observed_static_objects_equal_the_reference() -> None:
    """An obstacle listed among the rows (include_obstacles): its position, no id."""
    from highway_env.vehicle.objects import Obstacle

    from glk_env.wrappers.highway import HighwaySource

    env = gym.make("highway-fast-v0")
    obs, _ = env.reset(seed=4)
    base = env.unwrapped
    ego = base.vehicle
    base.road.objects.append(Obstacle(base.road, ego.position + np.array([12.0, 0.0])))
    source = HighwaySource(env)
    source.glk_scene()
    got = source.glk_observed(5, obs)
    want = _observed_reference(source, 5, obs)
    assert want.static_xy is not None and np.isfinite(want.static_xy[:, 0]).any()
    assert got.ids.tolist() == want.ids.tolist()
    np.testing.assert_array_equal(got.static_xy, want.static_xy)
