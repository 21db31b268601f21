"""The replay env's compiled lookups against their numpy references: `Recording.rows_at`,
`row_of` and `rows_in_frame` (tracks with gaps, unknown ids, frames outside the log) and
`replay_history` (logged and simulated rows, ring holes, steps before the reset), exactly;
the Kinematics observation (`backend="numba"` against `"numpy"`: every option, ties in
distance, vehicles out of range or behind) to 1e-9."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import glk_env  # noqa: F401  (registers the env)
from glk_env.data.recording import Recording
from glk_env.envs import REPLAY_ENV_ID
from glk_env.envs.observation import FEATURES, KinematicsObservation
from glk_env.envs.traffic import replay_history
from glk_env.geometry.lane_map import LaneMap
from glk_env.history import HistoryBuffer, pack_states
from glk_env.scene import Scene


@st.composite
def _recordings(draw) -> Recording:
    """Up to 6 agents with sparse ids, each on a random subset of frames (gaps) from a random
    first frame (negative too)."""
    n_agents = draw(st.integers(1, 6))
    ids = draw(st.lists(st.integers(-50, 10**6), min_size=n_agents, max_size=n_agents,
                        unique=True))
    f0 = draw(st.integers(-20, 20))
    frames, agents = [], []
    for a in ids:
        fs = draw(st.lists(st.integers(0, 40), min_size=1, max_size=30, unique=True))
        if draw(st.booleans()):  # a track without gaps
            fs = list(range(min(fs), max(fs) + 1))
        frames += [f0 + f for f in fs]
        agents += [a] * len(fs)
    r = len(frames)
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    return Recording.from_columns("hypo", 10.0, np.array(frames), np.array(agents),
                                  *rng.normal(0, 50, (4, r)), heading=rng.uniform(-3, 3, r))


@settings(max_examples=80, deadline=None)
@given(_recordings(), st.data())
def test_rows_at_equals_the_packed_key_search(rec: Recording, data) -> None:
    known = rec.agent_ids.tolist()
    ids = np.array(data.draw(st.lists(st.sampled_from(known) | st.integers(-60, 60),
                                      min_size=1, max_size=8)))
    lo, hi = int(rec.frame.min()), int(rec.frame.max())
    frames = np.array(data.draw(st.lists(st.integers(lo - 3, hi + 3), min_size=1, max_size=9)))
    rows, found = rec.rows_at(ids[:, None], frames[None, :])
    ref_rows, ref_found = rec.rows_at(ids[:, None], frames[None, :], backend="numpy")
    assert rows.shape == found.shape == (ids.size, frames.size)
    np.testing.assert_array_equal(found, ref_found)
    np.testing.assert_array_equal(rows[found], ref_rows[found])
    assert np.all((rows >= 0) & (rows < rec.num_rows))
    for i, a in enumerate(ids.tolist()):
        for j, f in enumerate(frames.tolist()):
            assert rec.row_of(a, f) == (int(rows[i, j]) if found[i, j] else -1)
            if found[i, j]:
                assert rec.agent[rows[i, j]] == a and rec.frame[rows[i, j]] == f
    for f in range(lo - 1, hi + 2):
        np.testing.assert_array_equal(rec.rows_in_frame(f), np.flatnonzero(rec.frame == f))


def test_rows_at_rejects_an_unknown_backend() -> None:
    rec = Recording.from_columns("one", 10.0, [0], [1], [0.0], [0.0], [1.0], [0.0])
    with pytest.raises(ValueError, match="backend"):
        rec.rows_at(np.array([1]), np.array([0]), backend="fortran")


def _ring_of(rec: Recording, num_steps: int, step: int, data) -> HistoryBuffer:
    """A ring with random states for random agents at random steps up to `step` (some
    steps skipped, so some slots hold older steps)."""
    ring = HistoryBuffer(num_steps, rec.agent_ids.size, 0.1)
    for s in range(max(0, step - 2 * num_steps), step + 1):
        if data.draw(st.integers(0, 4)) == 0:
            continue  # a skipped step: its slot keeps what it held
        rows = np.flatnonzero(data.draw(st.lists(st.booleans(), min_size=rec.agent_ids.size,
                                                 max_size=rec.agent_ids.size)))
        rng = np.random.default_rng(s)
        ring.push(s, rows, pack_states(rng.normal(size=(rows.size, 2)),
                                       rng.normal(size=(rows.size, 2)), rng.normal(size=rows.size)))
    return ring


@settings(max_examples=150, deadline=None)
@given(_recordings(), st.data())
def test_replay_history_equals_the_numpy_reference(rec: Recording, data) -> None:
    known = rec.agent_ids.tolist()
    ids = data.draw(st.lists(st.sampled_from(known), min_size=1, max_size=len(known),
                             unique=True))
    unknown = data.draw(st.booleans())  # a vehicle the log does not hold (never simulated)
    n = len(ids) + unknown
    scene_ids = np.array(ids + ([max(known) + 1] if unknown else []), dtype=np.int64)
    rng = np.random.default_rng(len(ids))
    scene = Scene.create(rng.normal(size=(n, 2)), rng.normal(size=(n, 2)), ids=scene_ids,
                         heading=rng.normal(size=n))
    simulated = np.array(data.draw(st.lists(st.booleans(), min_size=n, max_size=n)))
    simulated[len(ids):] = False
    num_steps, step = data.draw(st.integers(1, 6)), data.draw(st.integers(0, 8))
    ring = _ring_of(rec, num_steps, step, data)
    per_step = data.draw(st.integers(1, 3))
    f_now = data.draw(st.integers(int(rec.frame.min()), int(rec.frame.max()) + 2))
    frames = f_now - per_step * np.arange(num_steps - 1, -1, -1)
    agents = np.array([rec.agent_index(i) for i in scene_ids.tolist()]) \
        if data.draw(st.booleans()) else None
    got = replay_history(rec, scene, ring, simulated, step, frames, agents=agents)
    ref = replay_history(rec, scene, ring, simulated, step, frames, backend="numpy")
    assert got.history is not None and ref.history is not None
    for name in ("position", "velocity", "heading", "valid"):
        a, b = getattr(got.history, name), getattr(ref.history, name)
        assert a.shape == b.shape and a.dtype == b.dtype, name
        np.testing.assert_array_equal(a, b, err_msg=name)
    assert got.history.dt == ref.history.dt
    got.validate()


def _gappy_recording() -> Recording:
    """Five cars along +x at 10 fps; car 2 is missing for frames 20-34 (a track gap)."""
    t = np.arange(120)
    frames, agents, x, y = [], [], [], []
    for k in range(5):
        keep = t if k != 2 else t[(t < 20) | (t >= 35)]
        frames.append(keep)
        agents.append(np.full(keep.size, k))
        x.append(15.0 * k + 1.0 * keep)
        y.append(np.full(keep.size, 3.5 * (k % 2)))
    f, a, xs, ys = (np.concatenate(c) for c in (frames, agents, x, y))
    return Recording.from_columns("gappy", 10.0, f, a, xs, ys, np.full(f.size, 10.0),
                                  np.zeros(f.size), length=np.full(f.size, 4.5),
                                  width=np.full(f.size, 1.8))


@pytest.mark.parametrize("config", [
    {"action": "LogReplay"},
    {"action": "ContinuousAction"},
    {"action": "LogReplay", "reactive": "idm"},
    {"action": "ContinuousAction", "reactive": "idm", "policy_frequency": 5},
])
def test_env_history_equals_the_numpy_reference(config: dict) -> None:
    env = gym.make(REPLAY_ENV_ID, config={
        "recording": _gappy_recording(), "ego": 0, "start": "first", "history_s": 1.0,
        "duration": 1e6, "offroad_terminal": False, "collision_terminal": False, **config})
    u = env.unwrapped
    env.reset(seed=3)
    env.action_space.seed(3)
    for _ in range(40):
        scene = u.glk_scene()
        back = np.arange(u._ring.num_steps - 1, -1, -1)
        frames = u._f0 + (u.steps - back) * u._frames_per_step
        ref = replay_history(u.recording, u._current, u._ring, u._simulated(), u.steps, frames,
                             backend="numpy")
        for name in ("position", "velocity", "heading", "valid"):
            np.testing.assert_array_equal(getattr(scene.history, name),
                                          getattr(ref.history, name), err_msg=name)
        if env.step(env.action_space.sample())[3]:
            break
    assert u.steps > 10


@st.composite
def _kinematics_scenes(draw) -> Scene:
    """Up to 12 agents around the ego, some beyond the perception distance or behind it, some
    at equal distances (sort ties), any headings."""
    n = draw(st.integers(1, 12))
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    pos = rng.uniform(-260.0, 260.0, (n, 2))
    if n > 2 and draw(st.booleans()):  # two agents at one distance from the ego
        pos[2] = 2.0 * pos[0] - pos[1]
    return Scene.create(pos, rng.normal(0.0, 10.0, (n, 2)),
                        heading=rng.uniform(-4.0, 4.0, n), ids=rng.permutation(10 * n)[:n])


@settings(max_examples=150, deadline=None)
@given(_kinematics_scenes(), st.data())
def test_kinematics_observation_equals_the_numpy_reference(scene: Scene, data) -> None:
    config = {
        "vehicles_count": data.draw(st.integers(1, 8)),
        "features": data.draw(st.lists(st.sampled_from(FEATURES), min_size=1, max_size=8)),
        "absolute": data.draw(st.booleans()),
        "normalize": data.draw(st.booleans()),
        "order": data.draw(st.sampled_from(["sorted", "shuffled"])),
        "see_behind": data.draw(st.booleans()),
        "clip": data.draw(st.booleans()),
    }
    lanes = LaneMap.from_polylines([[[-300.0, 0.0], [300.0, 0.0]], [[0.0, -300.0], [0.0, 300.0]]])
    seed, side = data.draw(st.integers(0, 100)), data.draw(st.integers(1, 4))
    out = []
    for backend in ("numba", "numpy"):
        rng = np.random.default_rng(seed)  # the same shuffles
        ob = KinematicsObservation(config, lambda rng=rng: rng, backend=backend)
        ob.reset(side_lanes=side)
        rows = ob.select(scene, count=config["vehicles_count"] + 3)
        out.append((ob.observe(scene, lanes), ob.observed_ids.copy(), rows))
    (obs, ids, rows), (ref, ref_ids, ref_rows) = out
    np.testing.assert_array_equal(rows, ref_rows)
    np.testing.assert_array_equal(ids, ref_ids)
    assert obs.dtype == ref.dtype == np.float32 and obs.shape == ref.shape
    np.testing.assert_allclose(obs, ref, rtol=0.0, atol=1e-9)


def test_kinematics_observation_rejects_an_unknown_backend() -> None:
    with pytest.raises(ValueError, match="backend"):
        KinematicsObservation({}, np.random.default_rng, backend="fortran")
