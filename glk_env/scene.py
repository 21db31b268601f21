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
        """Build a scene with defaults: ids 0..N-1, heading from velocity, unknown size."""
        position = np.asarray(position, dtype=np.float64).reshape(-1, 2)
        velocity = np.asarray(velocity, dtype=np.float64).reshape(-1, 2)
        n = position.shape[0]
        if ids is None:
            ids = np.arange(n, dtype=np.int64)
        if heading is None:
            heading = np.arctan2(velocity[:, 1], velocity[:, 0])
        if size is None:
            size = np.full((n, 2), np.nan)
        if valid is None:
            valid = np.ones(n, dtype=bool)
        scene = Scene(
            ids=np.asarray(ids, dtype=np.int64).reshape(n),
            position=position,
            velocity=velocity,
            heading=np.asarray(heading, dtype=np.float64).reshape(n),
            size=np.asarray(size, dtype=np.float64).reshape(n, 2),
            valid=np.asarray(valid, dtype=bool).reshape(n),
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
        if self.history is not None and self.history.heading.shape[0] != n:
            raise ValueError(
                f"Scene.history has {self.history.heading.shape[0]} agents, the scene has {n}"
            )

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
