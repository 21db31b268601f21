"""Multi-modal LS-CV and GLK-CV (paper, Extensions "Multi-modal Predictions").

One mode per usable associated lane and route through its forks, at most `max_modes`
(default 6, up to `max_routes_per_lane` = 3 routes per lane). Mode probabilities

    p(route) ~ exp(-score / 2) / n_routes(lane) * L_cues(route),
    score = (d / 1 m)^2 + (dtheta / 0.25 rad)^2

(`glk_env.geometry.association`; `L_cues` the cues' likelihood of the route,
`glk_env.predictors.route_cues`), the `max_modes` most probable kept, most probable first,
and normalised over them. `route_model="equal"` drops `L_cues` and keeps the lane-then-
straightness order (before issue 15). Agents without a usable lane get one CV mode
(lane = -1, p = 1); M is the largest number of modes any agent has; padded modes are
invalid zeros.
"""

from __future__ import annotations

from glk_env.predictors.base import Predictor, register
from glk_env.predictors.glk import LaneFollowingPredictor, glk_defaults
from glk_env.predictors.lane_snap import DEFAULT_SIGMA_LS2_SNAP

__all__ = ["DEFAULT_MAX_MODES", "MultiModalLaneFollowing"]

DEFAULT_MAX_MODES = 6


class MultiModalLaneFollowing(LaneFollowingPredictor):
    """`ls-cv-mm` (`blend="ls"`) and `glk-cv-mm` (`blend="glk"`)."""

    def __init__(self, **params: object) -> None:
        params.setdefault("max_modes", DEFAULT_MAX_MODES)
        if params.get("blend") == "ls":
            params.setdefault("sigma_ls2", DEFAULT_SIGMA_LS2_SNAP)
        super().__init__(**params)  # type: ignore[arg-type]


@register("ls-cv-mm")
def _make_ls_mm(**params: object) -> Predictor:
    if "blend" in params:
        raise TypeError("ls-cv-mm fixes blend='ls'")
    return MultiModalLaneFollowing(blend="ls", **params)


@register("glk-cv-mm")
def _make_glk_mm(**params: object) -> Predictor:
    if "blend" in params:
        raise TypeError("glk-cv-mm fixes blend='glk'")
    return MultiModalLaneFollowing(blend="glk", **glk_defaults(params, fitted_lane=False))
