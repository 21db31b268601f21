"""Which agent follows which route: `LanePlan`, and the per-scene association memo.

The wrapper and the replay env predict one scene with several lane-following models per
step; the association and plans of the last scene are memoised (`_SceneMemo`) and shared by
every model with the same plan parameters. Results are identical without the memo
(`share_plan=False` on the predictors).
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from glk_env.geometry.association import Association, associate
from glk_env.geometry.routes import RouteBatch
from glk_env.predictors.cv import scene_state
from glk_env.scene import Scene

__all__ = ["LanePlan", "scene_association"]


@dataclass(frozen=True)
class LanePlan:
    """Which (agent, mode) rows follow which route; R rows, agent-major, best mode first.

    Attributes:
        agent: `[R]` agent index in the scene.  mode: `[R]` mode index of the row.
        prob: `[R]` mode probability (sums to 1 over an agent's rows).
        lane: `[R]` first lane of the route.  hint: `[R]` route segment of the agent now.
        d0: `[R]` m initial lateral offset.  dh0: `[R]` rad initial heading difference.
        route_index: `[R]` row of `routes` (routes are shared between agents).
        routes: the distinct routes.
        num_modes: M, the largest mode count of any agent (>= 1).
    Agents of the scene without a row (no usable lane) are CV fallbacks.
    """

    agent: np.ndarray
    mode: np.ndarray
    prob: np.ndarray
    lane: np.ndarray
    hint: np.ndarray
    d0: np.ndarray
    dh0: np.ndarray
    route_index: np.ndarray
    routes: RouteBatch | None
    num_modes: int

    @staticmethod
    def empty() -> LanePlan:
        z = np.zeros(0, np.int64)
        f = np.zeros(0)
        return LanePlan(z, z.copy(), f, z.copy(), z.copy(), f.copy(), f.copy(), z.copy(), None, 1)

    def route_batch(self) -> RouteBatch:
        """`routes`, which only the empty plan (no rows) lacks."""
        if self.routes is None:
            raise ValueError(f"LanePlan with {self.agent.shape[0]} rows has no routes")
        return self.routes


class _SceneMemo:
    """Association and plans of the most recent scene, shared by every lane-following
    predictor that sees it (the wrapper predicts one scene with several models per step).

    An entry is used only for the very same `Scene` object (a weak reference, so ids are
    never confused) whose inputs are unchanged (positions, headings, validity compared with
    copies taken when the entry was made) and the same `LaneMap` object; keys hold every
    parameter the result depends on. Cached arrays are read-only.
    """

    def __init__(self) -> None:
        self.ref: weakref.ref[Scene] | None = None
        self.lanes: object = None
        self.inputs: tuple[np.ndarray, ...] = ()
        self.assoc: dict[tuple[object, ...], Association] = {}
        self.plans: dict[tuple[object, ...], LanePlan] = {}
        self.rollouts: dict[tuple[object, ...], tuple[np.ndarray, np.ndarray]] = {}
        self.serial = 0  # scenes seen

    def _inputs(self, scene: Scene) -> tuple[np.ndarray, ...]:
        return (scene.position, scene.velocity, scene.heading, scene.valid)

    def bind(self, scene: Scene) -> _SceneMemo:
        """The memo for `scene`, emptied first when it holds another scene."""
        same = self.ref is not None and self.ref() is scene and self.lanes is scene.lanes
        if same:
            for old, new in zip(self.inputs, self._inputs(scene), strict=True):
                if old.shape != new.shape or not np.array_equal(
                    old, new, equal_nan=old.dtype.kind == "f"
                ):
                    same = False
                    break
        if not same:
            self.ref = weakref.ref(scene)
            self.lanes = scene.lanes
            self.inputs = tuple(np.array(a, copy=True) for a in self._inputs(scene))
            self.assoc = {}
            self.plans = {}
            self.rollouts = {}
            self.serial += 1
        return self


_MEMO = _SceneMemo()


def _freeze(*arrays: np.ndarray) -> None:
    for a in arrays:
        a.flags.writeable = False


def scene_association(
    scene: Scene,
    max_lateral: float | None,
    max_heading: float,
    max_candidates: int,
    share: bool = True,
) -> Association:
    """`associate` of the scene's agents (`[N, C]` fields; invalid agents at the origin with
    heading 0, as `scene_state`), memoised for the last scene when `share` (`_SceneMemo`).

    Needs `scene.lanes` (ValueError without); thresholds as `associate` (m, rad).
    """
    lanes = scene.lanes
    if lanes is None:
        raise ValueError("scene_association: the scene has no lane map (scene.lanes is None)")

    def compute() -> Association:
        return associate(
            lanes,
            scene_state(scene)[:, 0:2],
            np.where(scene.valid, np.nan_to_num(scene.heading), 0.0),
            max_lateral=max_lateral,
            max_heading=max_heading,
            max_candidates=max_candidates,
        )

    if not share:
        return compute()
    memo = _MEMO.bind(scene)
    key = (max_lateral, max_heading, max_candidates)
    hit = memo.assoc.get(key)
    if hit is None:
        hit = compute()
        _freeze(*(getattr(hit, f) for f in hit.__dataclass_fields__))
        memo.assoc[key] = hit
    return hit
