"""The snapshot every predictor reads: agents and lanes at one instant, SI units.

A `Scene` is built by adapters (`glk_env.wrappers.highway.scene_from_env`,
`Recording.scene_at`) and consumed by predictors; no predictor imports highway-env or pandas.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from glk_env.geometry.lane_map import LaneMap

__all__ = ["AgentHistory", "Scene", "wrap_angle"]


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Wrap angles (rad) to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def _points(name: str, value: object, n: int | None = None) -> np.ndarray:
    """`[N, 2]` float64 from `[N, 2]` or one `[2]`; ValueError naming `name` otherwise."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape == (2,):
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != 2 or (n is not None and arr.shape[0] != n):
        want = "[N, 2]" if n is None else f"[{n}, 2] (as position)"
        raise ValueError(f"Scene.create: {name} must be {want}, got shape {arr.shape}")
    return arr


def _vector(name: str, value: object, n: int, dtype: type) -> np.ndarray:
    arr: np.ndarray = np.asarray(value, dtype=dtype)
    if arr.shape != (n,):
        raise ValueError(f"Scene.create: {name} must be [N] = [{n}], got shape {arr.shape}")
    return arr


def _integer_ids(value: object, n: int) -> np.ndarray:
    """`[N]` int64 ids; integral floats are accepted, other values name the first bad one."""
    arr = np.asarray(value)
    if arr.shape != (n,):
        raise ValueError(f"Scene.create: ids must be [N] = [{n}], got shape {arr.shape}")
    if arr.dtype.kind in "iu":
        return arr.astype(np.int64)
    if arr.dtype.kind == "f":
        bad = ~np.isfinite(arr) | (arr != np.round(arr))
        if not bad.any():
            return arr.astype(np.int64)
        k = int(np.flatnonzero(bad)[0])
        raise ValueError(f"Scene.create: ids[{k}] = {float(arr[k])!r} is not an integer")
    raise ValueError(f"Scene.create: ids must be integers, got dtype {arr.dtype}")


def _booleans(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    """bool array of `shape` from bools or 0/1 integers (not strings or other numbers)."""
    arr = np.asarray(value)
    if arr.shape != shape:
        raise ValueError(f"Scene.create: {name} must have shape {list(shape)}, got {arr.shape}")
    if arr.dtype == np.bool_:
        return arr
    if arr.dtype.kind in "iu" and np.all((arr == 0) | (arr == 1)):
        return arr.astype(bool)
    raise ValueError(f"Scene.create: {name} must be booleans (or 0/1), got dtype {arr.dtype}")


@dataclass(frozen=True)
class AgentHistory:
    """A short past of every agent, oldest first; the last step is the scene's own instant.

    Attributes:
        position: `[N, H, 2]` m.
        velocity: `[N, H, 2]` m/s.
        heading: `[N, H]` rad.
        valid: `[N, H]` bool, False where the agent was not observed.
        dt: time between history steps, s.
    """

    position: np.ndarray
    velocity: np.ndarray
    heading: np.ndarray
    valid: np.ndarray
    dt: float

    @property
    def num_steps(self) -> int:
        return int(self.heading.shape[1])

    def validate(self, num_agents: int | None = None) -> None:
        """Raise ValueError naming the field on inconsistent shapes, a `dt` that is not a
        finite number > 0, or non-finite values where `valid` is True."""
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"AgentHistory.dt must be a finite number > 0 s, got {self.dt!r}")
        if self.valid.ndim != 2:
            raise ValueError(f"AgentHistory.valid must be [N, H], got shape {self.valid.shape}")
        n, h = self.valid.shape
        if num_agents is not None and n != num_agents:
            raise ValueError(f"Scene.history has {n} agents, the scene has {num_agents}")
        if self.valid.dtype != np.bool_:
            raise ValueError(f"AgentHistory.valid must be bool, got {self.valid.dtype}")
        for name, shape in (("position", (n, h, 2)), ("velocity", (n, h, 2)),
                            ("heading", (n, h))):
            values = getattr(self, name)
            if values.shape != shape:
                raise ValueError(
                    f"AgentHistory.{name} has shape {values.shape}, expected {shape}"
                )
            seen = values[self.valid]
            if not np.all(np.isfinite(seen)):
                agent, step = np.argwhere(
                    self.valid & ~np.isfinite(values.reshape(n, h, -1)).all(axis=2)
                )[0]
                raise ValueError(
                    f"AgentHistory.{name} is not finite for agent row {agent} at history "
                    f"step {step}, which is marked valid"
                )


@dataclass(frozen=True)
class Scene:
    """Agents and lanes at one instant.

    Attributes:
        ids: `[N]` int64, stable agent ids.
        position: `[N, 2]` m.
        velocity: `[N, 2]` m/s.
        heading: `[N]` rad, counter-clockwise from +x. For moving agents this normally
            equals the velocity direction; it is what a stopped agent still has.
        size: `[N, 2]` (length, width) m; NaN where unknown.
        valid: `[N]` bool, False for padded slots.
        time: s, the instant of the scene.
        lanes: the lane map, or None when there are no lanes.
        history: optional short past (for `cv-turn` and the IDM filter).
    """

    ids: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    heading: np.ndarray
    size: np.ndarray
    valid: np.ndarray
    time: float = 0.0
    lanes: LaneMap | None = None
    history: AgentHistory | None = None

    @staticmethod
    def create(
        position: np.ndarray,
        velocity: np.ndarray,
        *,
        ids: np.ndarray | None = None,
        heading: np.ndarray | None = None,
        size: np.ndarray | None = None,
        valid: np.ndarray | None = None,
        time: float = 0.0,
        lanes: LaneMap | None = None,
        history: AgentHistory | None = None,
    ) -> Scene:
        """Build a scene with defaults: ids 0..N-1, heading from velocity, unknown size.

        `position` and `velocity` are `[N, 2]` (a single `[2]` is one agent); `size` is
        `[N, 2]` or one `[2]` for all. Raises ValueError / TypeError naming the argument on
        a wrong shape or type, non-integer ids, a non-boolean `valid`, a negative or
        infinite size, a non-finite time, and (via `validate`) non-finite states of valid
        agents, duplicate ids and an inconsistent history.
        """
        position = _points("position", position)
        n = position.shape[0]
        velocity = _points("velocity", velocity, n)
        if ids is None:
            ids = np.arange(n, dtype=np.int64)
        if heading is None:
            heading = np.arctan2(velocity[:, 1], velocity[:, 0])
        if size is None:
            size = np.full((n, 2), np.nan)
        size = np.asarray(size, dtype=np.float64)
        if size.shape == (2,):
            size = np.tile(size, (n, 1))
        if size.shape != (n, 2):
            raise ValueError(f"Scene.create: size must be [N, 2] = [{n}, 2] or [2], "
                             f"got shape {size.shape}")
        if np.any(size < 0) or np.any(np.isinf(size)):
            bad = np.flatnonzero(((size < 0) | np.isinf(size)).any(axis=1))[0]
            raise ValueError(f"Scene.create: size[{bad}] = {size[bad].tolist()} must be >= 0 "
                             "and finite (NaN for unknown)")
        if not np.isfinite(float(time)):
            raise ValueError(f"Scene.create: time must be finite, got {time!r}")
        if lanes is not None and not isinstance(lanes, LaneMap):
            raise TypeError(f"Scene.create: lanes must be a LaneMap or None, got "
                            f"{type(lanes).__name__}")
        if history is not None and not isinstance(history, AgentHistory):
            raise TypeError(f"Scene.create: history must be an AgentHistory or None, got "
                            f"{type(history).__name__}")
        scene = Scene(
            ids=_integer_ids(ids, n),
            position=position,
            velocity=velocity,
            heading=_vector("heading", heading, n, np.float64),
            size=size,
            valid=_booleans("valid", valid, (n,)) if valid is not None else np.ones(n, bool),
            time=float(time),
            lanes=lanes,
            history=history,
        )
        scene.validate()
        return scene

    @staticmethod
    def empty(lanes: LaneMap | None = None, time: float = 0.0) -> Scene:
        return Scene.create(np.zeros((0, 2)), np.zeros((0, 2)), lanes=lanes, time=time)

    def validate(self) -> None:
        """Raise ValueError naming the field when shapes disagree or values are not finite."""
        n = self.ids.shape[0]
        expected = {
            "position": (n, 2),
            "velocity": (n, 2),
            "heading": (n,),
            "size": (n, 2),
            "valid": (n,),
        }
        for name, shape in expected.items():
            got = getattr(self, name).shape
            if got != shape:
                raise ValueError(f"Scene.{name} has shape {got}, expected {shape}")
        for name in ("position", "velocity", "heading"):
            values = getattr(self, name)[self.valid]
            if not np.all(np.isfinite(values)):
                finite = np.isfinite(getattr(self, name)).reshape(n, -1).all(axis=1)
                bad = np.flatnonzero(~finite & self.valid)
                raise ValueError(
                    f"Scene.{name} is not finite for agent ids {self.ids[bad][:5].tolist()}"
                )
        if len(np.unique(self.ids)) != n:
            raise ValueError("Scene.ids contains duplicates")
        if self.history is not None:
            self.history.validate(n)

    @property
    def num_agents(self) -> int:
        return int(self.ids.shape[0])

    @property
    def speed(self) -> np.ndarray:
        """`[N]` m/s."""
        return np.hypot(self.velocity[:, 0], self.velocity[:, 1])

    @property
    def state(self) -> np.ndarray:
        """`[N, 4]` (x, y, vx, vy), the paper's state X."""
        return np.concatenate([self.position, self.velocity], axis=1)

    def select(self, mask_or_index: np.ndarray) -> Scene:
        """A scene with a subset of the agents (boolean mask or integer index)."""
        idx = np.asarray(mask_or_index)
        hist = self.history
        if hist is not None:
            hist = AgentHistory(
                position=hist.position[idx],
                velocity=hist.velocity[idx],
                heading=hist.heading[idx],
                valid=hist.valid[idx],
                dt=hist.dt,
            )
        return dataclasses.replace(
            self,
            ids=self.ids[idx],
            position=self.position[idx],
            velocity=self.velocity[idx],
            heading=self.heading[idx],
            size=self.size[idx],
            valid=self.valid[idx],
            history=hist,
        )
