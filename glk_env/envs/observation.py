"""Kinematics observation for the replay env, with highway-env's `KinematicObservation` semantics.

Rows: the ego first, then up to `vehicles_count - 1` other vehicles, padded with zero rows.
A vehicle is a candidate when it is closer than `PERCEPTION_DISTANCE` (200 m, highway-env's
`5 * Vehicle.MAX_SPEED`) and, unless `see_behind`, its longitudinal offset along the ego's
heading is more than `-2 * 5 m` (highway-env's `-2 * vehicle.LENGTH`).

Order: "sorted" sorts candidates by Euclidean distance to the ego. highway-env sorts by the
absolute longitudinal distance along the ego's lane, which is the same on its straight
highways; on recorded intersections a lane-longitudinal sort would rank a car on a crossing road
100 m to the side as "near", so the replay env uses the distance. "shuffled" keeps the
candidates in agent-id order (highway-env: road order) and shuffles rows 1: with the env's
`np_random`, padding rows included, as highway-env does.

Features (per row): presence, x, y, vx, vy (m, m/s, world frame), heading (rad), cos_h, sin_h,
cos_d, sin_d (always 0: recorded agents carry no destination), long_off, lat_off, ang_off (the
vehicle's Frenet coordinates s, d (m) and heading error (rad) on its nearest lane of the
LaneMap, 0 without lanes). Unless `absolute`, x, y, vx, vy of rows 1: are differences to the
ego (not rotated), as highway-env's `to_dict(origin)`.

Frame (`frame`, not a highway-env key): "world" (default, highway-env's semantics above) or
"ego": the same rows seen from the ego (`to_ego_frame`): x, y, vx, vy of rows 1: are the world
differences rotated into the ego's heading frame (x along the ego's heading, y to its left),
the ego row's x, y are 0 and its vx, vy its velocity along / across its heading; heading is
relative to the ego's (wrapped to [-pi, pi), the ego row 0) and cos_h, sin_h follow it. A
scene turned about the ego by any angle gives the same observation, so a policy sees the same
situation alike whichever way the ego approaches it. Needs `absolute: False`.

Normalisation (`normalize`): every feature named in `features_range` is mapped linearly from
`[lo, hi]` to `[-1, 1]` and clipped to `[-1, 1]` when `clip`. Without a `features_range` the
defaults are highway-env's: x `+-5 MAX_SPEED` = 200 m, y `+-4 m * number of lanes side by side
with the ego's lane`, vx and vy `+-2 MAX_SPEED` = 80 m/s; they are filled at each reset (the
normalisation arrays are derived from `features_range` once per reset).

Observation space: `Box(-inf, inf, (vehicles_count, len(features)), float32)`, as highway-env.

Compiled (`backend="numba"`, the default; ~8x the numpy path on a 60-car scene): the row
selection (`select_rows`), the rows' features in `FEATURES` order (`kinematics_base`) and the
normalisation (`normalised`) each run one numba kernel; their numpy references
(`backend="numpy"`) are the spec and `tests/test_replay_fast_paths.py` holds them equal. An
option that changes the features (a frame, a new column) is a step on the `[R,
len(FEATURES)]` base rows between `kinematics_base` and `normalised` in `observe`, in numpy
or as a kernel beside its reference.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from gymnasium import spaces
from numba import njit

from glk_env.geometry.lane_map import LaneMap
from glk_env.geometry.map_index import MapIndex
from glk_env.geometry.projection import project_onto_map
from glk_env.predictors.params import BACKENDS, check_choice
from glk_env.scene import Scene, wrap_angle

__all__ = [
    "DEFAULT_OBSERVATION",
    "FEATURES",
    "FRAMES",
    "MAX_SPEED",
    "PERCEPTION_DISTANCE",
    "KinematicsObservation",
    "kinematics_base",
    "lmap",
    "normalised",
    "select_rows",
    "to_ego_frame",
]

MAX_SPEED = 40.0  # m/s, highway-env's Vehicle.MAX_SPEED
PERCEPTION_DISTANCE = 5.0 * MAX_SPEED  # m
_BEHIND_LIMIT = -2.0 * 5.0  # m, highway-env's -2 * Vehicle.LENGTH
_LANE_WIDTH_FOR_RANGE = 4.0  # m, highway-env's AbstractLane.DEFAULT_WIDTH

FEATURES: tuple[str, ...] = (
    "presence", "x", "y", "vx", "vy", "heading", "cos_h", "sin_h", "cos_d", "sin_d",
    "long_off", "lat_off", "ang_off",
)
_LANE_FEATURES = ("long_off", "lat_off", "ang_off")

DEFAULT_OBSERVATION: dict[str, Any] = {
    "type": "Kinematics",
    "vehicles_count": 5,
    "features": ["presence", "x", "y", "vx", "vy"],
    "features_range": None,
    "absolute": False,
    "normalize": True,
    "order": "sorted",
    "see_behind": False,
    "clip": True,
    "observe_intentions": False,  # accepted for highway-env configs; cos_d/sin_d are 0
    "include_obstacles": True,  # accepted for highway-env configs; recordings have none
    "frame": "world",  # "world" (highway-env) or "ego" (module docstring)
}
FRAMES = ("world", "ego")


def to_ego_frame(base: np.ndarray) -> None:
    """Turn relative Kinematics rows `[R, len(FEATURES)]` (columns in `FEATURES` order; row 0
    the ego with its world x, y, vx, vy, rows 1: world differences to it) into the ego's
    heading frame, in place (module docstring, "Frame")."""
    h0 = base[0, 5]
    c, s = np.cos(h0), np.sin(h0)
    base[0, 1:3] = 0.0
    for col in (1, 3):  # (x, y) and (vx, vy): rotate by -h0
        u, v = base[:, col].copy(), base[:, col + 1].copy()
        base[:, col] = c * u + s * v
        base[:, col + 1] = -s * u + c * v
    base[:, 5] = wrap_angle(base[:, 5] - h0)
    base[:, 6] = np.cos(base[:, 5])
    base[:, 7] = np.sin(base[:, 5])


def lmap(v: np.ndarray, x: tuple[float, float], y: tuple[float, float]) -> np.ndarray:
    """Linear map of `v` from interval `x` to interval `y` (highway-env's `utils.lmap`)."""
    return y[0] + (np.asarray(v) - x[0]) * (y[1] - y[0]) / (x[1] - x[0])


def select_rows(
    position: np.ndarray, heading: np.ndarray, see_behind: bool, by_distance: bool,
    count: int, backend: str = "numba",
) -> np.ndarray:
    """`[R]` int64 rows of the observed vehicles, ego (row 0) first, at most `count` rows:
    the others closer than `PERCEPTION_DISTANCE` m (and, unless `see_behind`, not more than
    `-_BEHIND_LIMIT` m behind along the ego's heading), nearest first when `by_distance`
    (stable), else in row order. `position [N, 2]` m, `heading [N]` rad, N >= 1.
    `backend`: "numba" (`_select_kernel`) or "numpy" (the reference below)."""
    if check_choice("backend", backend, BACKENDS) == "numba":
        return _select_kernel(position, heading, see_behind, by_distance, count)
    d = position[1:] - position[0]
    dist = np.hypot(d[:, 0], d[:, 1])
    ok = dist < PERCEPTION_DISTANCE
    if not see_behind:
        h = heading[0]
        lon = d[:, 0] * np.cos(h) + d[:, 1] * np.sin(h)
        ok &= lon > _BEHIND_LIMIT
    idx = np.flatnonzero(ok)
    if by_distance:
        idx = idx[np.argsort(dist[idx], kind="stable")]
    idx = idx[: max(count - 1, 0)] + 1
    return np.concatenate([[0], idx]).astype(np.int64)


@njit(cache=True, nogil=True)
def _select_kernel(position: np.ndarray, heading: np.ndarray, see_behind: bool,
                   by_distance: bool, count: int) -> np.ndarray:
    """`select_rows` in one pass (same distances, same tests, a stable sort)."""
    n = position.shape[0]
    c, s = math.cos(heading[0]), math.sin(heading[0])
    idx = np.empty(n - 1, np.int64)
    dist = np.empty(n - 1)
    m = 0
    for i in range(1, n):
        dx, dy = position[i, 0] - position[0, 0], position[i, 1] - position[0, 1]
        d = math.hypot(dx, dy)
        ok = d < PERCEPTION_DISTANCE
        if not see_behind:
            ok = ok and dx * c + dy * s > _BEHIND_LIMIT
        if ok:
            idx[m], dist[m] = i, d
            m += 1
    if by_distance:
        idx[:m] = idx[:m][np.argsort(dist[:m], kind="mergesort")]
    k = min(m, max(count - 1, 0))
    out = np.empty(k + 1, np.int64)
    out[0] = 0
    out[1:] = idx[:k]
    return out


def kinematics_base(
    position: np.ndarray, velocity: np.ndarray, heading: np.ndarray, rows: np.ndarray,
    absolute: bool, backend: str = "numba",
) -> np.ndarray:
    """`[R, len(FEATURES)]` float64 features of the scene rows `rows [R]` (row 0 the ego) in
    `FEATURES` order: presence 1, x, y, vx, vy (m, m/s; of rows 1: the differences to the
    ego unless `absolute`), heading, cos_h, sin_h (rad); cos_d, sin_d and the lane columns 0.
    `backend`: "numba" (`_base_kernel`) or "numpy" (the reference below)."""
    if check_choice("backend", backend, BACKENDS) == "numba":
        return _base_kernel(position, velocity, heading, rows, absolute)
    head = heading[rows]
    base = np.zeros((rows.shape[0], len(FEATURES)))
    base[:, 0] = 1.0
    base[:, 1:3] = position[rows]
    base[:, 3:5] = velocity[rows]
    if not absolute:
        base[1:, 1:5] -= base[0, 1:5]
    base[:, 5] = head
    base[:, 6] = np.cos(head)
    base[:, 7] = np.sin(head)
    return base


@njit(cache=True, nogil=True)
def _base_kernel(position: np.ndarray, velocity: np.ndarray, heading: np.ndarray,
                 rows: np.ndarray, absolute: bool) -> np.ndarray:
    """`kinematics_base`, row by row."""
    r = rows.shape[0]
    base = np.zeros((r, 13))  # len(FEATURES)
    for k in range(r):
        i = rows[k]
        h = heading[i]
        base[k, 0] = 1.0
        base[k, 1], base[k, 2] = position[i, 0], position[i, 1]
        base[k, 3], base[k, 4] = velocity[i, 0], velocity[i, 1]
        base[k, 5], base[k, 6], base[k, 7] = h, math.cos(h), math.sin(h)
    if not absolute:
        for k in range(1, r):
            for j in range(1, 5):
                base[k, j] -= base[0, j]
    return base


def normalised(
    base: np.ndarray, cols: np.ndarray, scale: np.ndarray, offset: np.ndarray,
    lo: np.ndarray, hi: np.ndarray, out: np.ndarray, backend: str = "numba",
) -> None:
    """`out[:R] = clip(base[:, cols] * scale + offset, lo, hi)` (`base [R, len(FEATURES)]`,
    per output feature `cols, scale, offset, lo, hi [F]`, `out [>= R, F]` float64).
    `backend`: "numba" (`_normalise_kernel`) or "numpy"."""
    if check_choice("backend", backend, BACKENDS) == "numba":
        _normalise_kernel(base, cols, scale, offset, lo, hi, out)
        return
    out[: base.shape[0]] = np.clip(base[:, cols] * scale + offset, lo, hi)


@njit(cache=True, nogil=True)
def _normalise_kernel(base: np.ndarray, cols: np.ndarray, scale: np.ndarray,
                      offset: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                      out: np.ndarray) -> None:
    """`normalised`, element by element (np.clip's NaN passes through both tests)."""
    for k in range(base.shape[0]):
        for j in range(cols.shape[0]):
            v = base[k, cols[j]] * scale[j] + offset[j]
            if v < lo[j]:
                v = lo[j]
            if v > hi[j]:
                v = hi[j]
            out[k, j] = v


class KinematicsObservation:
    """highway-env's Kinematics observation over a `Scene` whose row 0 is the ego.

    Attributes mirror `highway_env.envs.common.observation.KinematicObservation`:
    `features`, `vehicles_count`, `features_range`, `absolute`, `normalize`, `order`, `clip`,
    `see_behind`; and `frame` ("world" or "ego", module docstring). After `observe`,
    `observed_ids` is `[vehicles_count]` int64, the agent id of each row (-1 for padding rows).

    Args:
        config: the env's `observation` config (validated by `validate_config`).
        np_random: a callable returning the env's current `np.random.Generator` (for "shuffled").
        backend: "numba" (the compiled steps, default) or "numpy" (their references).
    """

    def __init__(self, config: Mapping[str, Any], np_random: Callable[[], np.random.Generator],
                 backend: str = "numba"):
        self.backend = check_choice("backend", backend, BACKENDS)
        cfg = self.validate_config(config)
        self.config = cfg
        self.features: list[str] = list(cfg["features"])
        self.vehicles_count: int = int(cfg["vehicles_count"])
        self._user_range = cfg["features_range"]
        self.features_range: dict[str, list[float]] | None = (
            {k: [float(v[0]), float(v[1])] for k, v in cfg["features_range"].items()}
            if cfg["features_range"] else None
        )
        self.absolute: bool = bool(cfg["absolute"])
        self.normalize: bool = bool(cfg["normalize"])
        self.order: str = cfg["order"]
        self.clip: bool = bool(cfg["clip"])
        self.see_behind: bool = bool(cfg["see_behind"])
        self.observe_intentions: bool = bool(cfg["observe_intentions"])
        self.include_obstacles: bool = bool(cfg["include_obstacles"])
        self.frame: str = str(cfg["frame"])
        self._np_random = np_random
        self._need_lanes = any(f in _LANE_FEATURES for f in self.features)
        self.observed_ids = np.full(self.vehicles_count, -1, dtype=np.int64)
        self._cols = np.array([FEATURES.index(f) for f in self.features], dtype=np.int64)
        self._norm: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._index: MapIndex | None = None  # of the last map observed on

    @staticmethod
    def validate_config(config: Mapping[str, Any]) -> dict[str, Any]:
        """Merge `config` over `DEFAULT_OBSERVATION`; ValueError naming any bad key or value."""
        if not isinstance(config, Mapping):
            raise ValueError(f"config['observation'] must be a dict, got {type(config).__name__}")
        unknown = sorted(set(config) - set(DEFAULT_OBSERVATION))
        if unknown:
            raise ValueError(
                f"unknown config['observation'] keys {unknown}; valid keys: "
                f"{sorted(DEFAULT_OBSERVATION)}"
            )
        cfg = {**DEFAULT_OBSERVATION, **config}
        if cfg["type"] not in ("Kinematics", "KinematicObservation"):
            raise ValueError(
                f"config['observation']['type'] = {cfg['type']!r} is not supported; "
                "the replay env provides 'Kinematics'"
            )
        vc = cfg["vehicles_count"]
        if not isinstance(vc, (int, np.integer)) or isinstance(vc, bool) or vc < 1:
            raise ValueError(
                f"config['observation']['vehicles_count'] must be an int >= 1, got {vc!r}"
            )
        feats = list(cfg["features"])
        bad = [f for f in feats if f not in FEATURES]
        if bad or not feats:
            raise ValueError(
                f"config['observation']['features'] has unknown features {bad}; "
                f"supported: {list(FEATURES)}"
            )
        if cfg["order"] not in ("sorted", "shuffled"):
            raise ValueError(
                f"config['observation']['order'] must be 'sorted' or 'shuffled', "
                f"got {cfg['order']!r}"
            )
        if cfg["frame"] not in FRAMES:
            raise ValueError(
                f"config['observation']['frame'] must be one of {list(FRAMES)}, "
                f"got {cfg['frame']!r}"
            )
        if cfg["frame"] == "ego" and cfg["absolute"]:
            raise ValueError(
                "config['observation']: frame 'ego' is relative to the ego; "
                "it needs absolute: False"
            )
        fr = cfg["features_range"]
        if fr:
            for key, rng in dict(fr).items():
                if (
                    key not in FEATURES
                    or len(rng) != 2
                    or not np.all(np.isfinite(np.asarray(rng, dtype=np.float64)))
                    or float(rng[1]) <= float(rng[0])
                ):
                    raise ValueError(
                        f"config['observation']['features_range'][{key!r}] = {rng!r} must be "
                        "[lo, hi] with lo < hi for a known feature"
                    )
        return cfg

    def space(self) -> spaces.Box:
        return spaces.Box(
            low=-np.inf, high=np.inf, shape=(self.vehicles_count, len(self.features)),
            dtype=np.float32,
        )

    def reset(self, side_lanes: int) -> None:
        """Refill the default `features_range` (per reset, as highway-env re-creates it)."""
        self._norm = None
        if self._user_range:
            return
        n = max(int(side_lanes), 1)
        self.features_range = {
            "x": [-5.0 * MAX_SPEED, 5.0 * MAX_SPEED],
            "y": [-_LANE_WIDTH_FOR_RANGE * n, _LANE_WIDTH_FOR_RANGE * n],
            "vx": [-2.0 * MAX_SPEED, 2.0 * MAX_SPEED],
            "vy": [-2.0 * MAX_SPEED, 2.0 * MAX_SPEED],
        }

    def select(self, scene: Scene, count: int | None = None) -> np.ndarray:
        """`[R]` row indices into `scene` of the observed vehicles, ego (row 0) first: at
        most `count` (default `vehicles_count`) rows."""
        return select_rows(scene.position, scene.heading, self.see_behind,
                           self.order == "sorted",
                           self.vehicles_count if count is None else count, self.backend)

    def listed_ids(self, scene: Scene, count: int | None = None) -> np.ndarray:
        """`[vehicles_count]` int64 agent ids of the last observation's rows (ego first, -1
        pad); with `count` > vehicles_count, `[count]`: those rows, then the next vehicles of
        `scene` (the scene observed last) the observation would have listed with more rows
        (as highway-env's `close_objects_to` with a larger count), -1 padded."""
        ids = self.observed_ids.copy()
        if count is None or count <= ids.size:
            return ids if count is None else ids[:count]
        out = np.full(count, -1, dtype=np.int64)
        out[: ids.size] = ids
        if ids.size and np.all(ids >= 0) and scene.num_agents:
            more = scene.ids[self.select(scene, count)]
            more = more[~np.isin(more, ids)][: count - ids.size]
            out[ids.size : ids.size + more.size] = more
        return out

    def _norm_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per-feature scale, offset, lo, hi so that normalising is `clip(v * scale + offset)`."""
        f = len(self.features)
        scale, offset = np.ones(f), np.zeros(f)
        lo, hi = np.full(f, -np.inf), np.full(f, np.inf)
        if self.normalize and self.features_range:
            for j, name in enumerate(self.features):
                if name in self.features_range:
                    a, b = self.features_range[name]
                    # lmap(v, [a, b], [-1, 1]) = -1 + (v - a) * 2 / (b - a)
                    scale[j] = 2.0 / (b - a)
                    offset[j] = -1.0 - a * scale[j]
                    if self.clip:
                        lo[j], hi[j] = -1.0, 1.0
        return scale, offset, lo, hi

    def observe(self, scene: Scene, lanes: LaneMap | None) -> np.ndarray:
        """The observation `[vehicles_count, len(features)]` float32 of a scene (row 0 = ego)."""
        v_count, f_count = self.vehicles_count, len(self.features)
        obs = np.zeros((v_count, f_count), dtype=np.float64)
        ids = np.full(v_count, -1, dtype=np.int64)
        if scene.num_agents == 0:
            self.observed_ids = ids
            return obs.astype(np.float32)
        rows = self.select(scene)
        r = rows.shape[0]
        base = kinematics_base(scene.position, scene.velocity, scene.heading, rows,
                               self.absolute, self.backend)  # columns in FEATURES order
        if self.frame == "ego":
            to_ego_frame(base)
        if self._need_lanes and lanes is not None and lanes.num_segments > 0:
            self._index = MapIndex.reuse(self._index, lanes)
            proj = project_onto_map(lanes, scene.position[rows], index=self._index)
            base[:, 10] = np.where(proj.valid, proj.s, 0.0)
            base[:, 11] = np.where(proj.valid, proj.d, 0.0)
            head = scene.heading[rows]  # the world heading, whatever a frame made of base
            base[:, 12] = np.where(proj.valid, wrap_angle(head - proj.heading), 0.0)
        if self._norm is None:
            self._norm = self._norm_arrays()
        normalised(base, self._cols, *self._norm, obs, self.backend)
        ids[:r] = scene.ids[rows]
        if self.order == "shuffled" and v_count > 1:
            perm = self._np_random().permutation(v_count - 1) + 1
            obs[1:] = obs[perm]
            ids[1:] = ids[perm]
        self.observed_ids = ids
        return obs.astype(np.float32)
