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
