"""`KeptAssociation`: one scene's lane association, kept by the model that made it.

An IDM model associates every scene twice: in `observe` (the filter needs each agent's
leader on its lane) and in `predict` (the `LanePlan`). Callers observe a scene and then
predict that very scene, so the model keeps the association `observe` made and the plan
reuses it (`InteractivePredictor.observed`).

Reuse is exact, not approximate: an association is a pure function of the lane map object,
the agents' positions, headings and validity flags and the association parameters
(`max_lateral`, `max_heading`, `max_candidates`); `matches` compares all of them (the
arrays by value, so a scene whose arrays were changed in place after `observe` is
associated afresh). A prediction therefore stays a function of (parameters, scene, map
index, filter state) only.
"""

from __future__ import annotations

from dataclasses import dataclass

from glk_env.geometry.association import Association
from glk_env.geometry.lane_map import LaneMap
from glk_env.scene import Scene

__all__ = ["KeptAssociation"]


def _content(scene: Scene) -> tuple[bytes, bytes, bytes]:
    # what `lane_plan.scene_association` reads of the scene, by value
    return scene.position.tobytes(), scene.heading.tobytes(), scene.valid.tobytes()


@dataclass(frozen=True, eq=False)
class KeptAssociation:
    """`association` of a scene with lane map `lanes`, made with `key` =
    `(max_lateral m or None, max_heading rad, max_candidates)`."""

    lanes: LaneMap
    content: tuple[bytes, bytes, bytes]
    key: tuple[float | None, float, int]
    association: Association

    @staticmethod
    def of(scene: Scene, key: tuple[float | None, float, int],
           association: Association) -> KeptAssociation:
        if scene.lanes is None:
            raise ValueError("KeptAssociation: the scene has no lane map")
        return KeptAssociation(scene.lanes, _content(scene), key, association)

    def matches(self, scene: Scene, key: tuple[float | None, float, int]) -> bool:
        """True when `association` is what associating `scene` with `key` gives."""
        return (scene.lanes is self.lanes and key == self.key
                and _content(scene) == self.content)
