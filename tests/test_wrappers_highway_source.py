"""`unshuffle`: highway-env's shuffled Kinematics rows matched back to the listed objects,
without an env (objects are plain handles, the observation is built here)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from glk_env.sim.highway_env import KinematicsOptions
from glk_env.wrappers.highway_source import unshuffle

FEATURES = ["presence", "x", "y", "vx", "vy"]
RANGE = {"x": [-100.0, 100.0], "y": [-20.0, 20.0], "vx": [-40.0, 40.0], "vy": [-40.0, 40.0]}


def _options(count: int, absolute: bool = False) -> KinematicsOptions:
    return KinematicsOptions(features=FEATURES, vehicles_count=count, features_range=RANGE,
                             absolute=absolute, normalize=True, clip=True, order="shuffled",
                             see_behind=True)


def _rows(position: np.ndarray, velocity: np.ndarray, absolute: bool) -> np.ndarray:
    """`[n, 5]` float32 Kinematics rows of objects 1..n: (1, x, y, vx, vy), relative to
    object 0 unless `absolute`, each mapped from its range to [-1, 1] and clipped."""
    pos, vel = position[1:], velocity[1:]
    if not absolute:
        pos, vel = pos - position[0], vel - velocity[0]
    cols = [np.ones(len(pos))]
    for name, v in zip(("x", "y", "vx", "vy"), (*pos.T, *vel.T), strict=True):
        lo, hi = RANGE[name]
        cols.append(np.clip(-1.0 + (v - lo) * 2.0 / (hi - lo), -1.0, 1.0))
    return np.stack(cols, axis=1).astype(np.float32)


def test_rows_are_matched_back_and_an_empty_row_is_none() -> None:
    objs = ["ego", "a", "b"]
    position = np.array([[0.0, 0.0], [30.0, 4.0], [-25.0, -4.0]])
    velocity = np.array([[20.0, 0.0], [18.0, 0.0], [25.0, 1.0]])
    rows = _rows(position, velocity, absolute=False)  # a, b
    ego_row = np.array([[1.0, 0.5, 0.5, 0.5, 0.5]], dtype=np.float32)  # never matched
    empty = np.zeros((1, 5), dtype=np.float32)
    observation = np.concatenate([ego_row, rows[[1]], empty, rows[[0]]])  # b, empty, a
    out = unshuffle(objs, _options(4), observation, position, velocity)
    assert out == ["ego", "b", None, "a"]
    # a dict observation ({"observation": rows}) is read the same way
    assert unshuffle(objs, _options(4), {"observation": observation}, position,
                     velocity) == out


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 7), absolute=st.booleans())
def test_any_permutation_of_distinct_rows_is_undone(seed: int, n: int, absolute: bool) -> None:
    rng = np.random.default_rng(seed)
    # cars on a 4 m lane grid at least 5 m apart, inside the ranges (no clipping ties)
    x = rng.permutation(np.arange(-15, 16))[: n + 1] * 5.0
    position = np.stack([x, rng.integers(-2, 3, n + 1) * 4.0], axis=1)
    velocity = rng.uniform(-10.0, 10.0, (n + 1, 2))
    objs = [f"car{k}" for k in range(n + 1)]  # ego first
    perm = rng.permutation(n)
    rows = _rows(position, velocity, absolute)[perm]
    observation = np.concatenate([np.zeros((1, 5), np.float32), rows])
    extra = ["beyond the rows"]  # listed past vehicles_count: kept after the rows
    out = unshuffle(objs + extra, _options(n + 1, absolute), observation, position, velocity)
    assert out == ["car0", *[objs[1 + j] for j in perm], *extra]
