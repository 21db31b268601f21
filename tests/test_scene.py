"""`Scene.create` and `AgentHistory` at the boundary: clear errors, legal degenerate input."""

from __future__ import annotations

import re

import numpy as np
import pytest

from glk_env.geometry import LaneMap
from glk_env.predictors import make
from glk_env.scene import AgentHistory, Scene

TWO = {"position": [[0.0, 0.0], [1.0, 1.0]], "velocity": [[1.0, 0.0], [1.0, 0.0]]}


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        ({"position": [[0, 0, 0], [1, 1, 1]], "velocity": [[1, 0, 0], [1, 0, 0]]},
         ValueError, "position must be [N, 2], got shape (2, 3)"),
        ({**TWO, "velocity": [[1.0, 0.0]]}, ValueError,
         "velocity must be [2, 2] (as position), got shape (1, 2)"),
        ({**TWO, "ids": [0]}, ValueError, "ids must be [N] = [2], got shape (1,)"),
        ({**TWO, "ids": [1.0, 2.7]}, ValueError, "ids[1] = 2.7 is not an integer"),
        ({**TWO, "ids": ["a", "b"]}, ValueError, "ids must be integers"),
        ({**TWO, "heading": [0.0]}, ValueError, "heading must be [N] = [2]"),
        ({**TWO, "valid": ["False", "True"]}, ValueError, "valid must be booleans (or 0/1)"),
        ({**TWO, "valid": [2, 1]}, ValueError, "valid must be booleans"),
        ({**TWO, "size": [[4.0, 2.0], [-1.0, 2.0]]}, ValueError, "size[1] = [-1.0, 2.0]"),
        ({**TWO, "size": [[4.0, np.inf], [4.0, 2.0]]}, ValueError, "size[0]"),
        ({**TWO, "size": [[4.0, 2.0]]}, ValueError, "size must be [N, 2] = [2, 2] or [2]"),
        ({**TWO, "time": float("nan")}, ValueError, "time must be finite"),
        ({**TWO, "lanes": [[0, 0], [1, 0]]}, TypeError, "lanes must be a LaneMap or None"),
        ({**TWO, "history": "past"}, TypeError, "history must be an AgentHistory"),
        ({**TWO, "ids": [3, 3]}, ValueError, "Scene.ids contains duplicates"),
    ],
)
def test_create_names_the_bad_argument(kwargs, error, message):
    with pytest.raises(error, match=re.escape(message)):
        Scene.create(**kwargs)


def test_create_accepts_the_lenient_forms():
    one = Scene.create([3.0, 4.0], [1.0, 0.0], size=[4.5, 1.8], ids=[7.0], valid=[1])
    assert one.position.shape == (1, 2) and one.size.tolist() == [[4.5, 1.8]]
    assert one.ids.dtype == np.int64 and one.ids.tolist() == [7]
    assert one.valid.dtype == np.bool_ and one.valid.tolist() == [True]
    # NaN states are fine for invalid (padded) agents
    padded = Scene.create([[0, 0], [np.nan, np.nan]], [[1, 0], [np.nan, np.nan]],
                          valid=[True, False])
    assert padded.num_agents == 2


def _history(n: int = 1, h: int = 2, **over: object) -> AgentHistory:
    fields: dict[str, object] = {
        "position": np.zeros((n, h, 2)), "velocity": np.ones((n, h, 2)),
        "heading": np.zeros((n, h)), "valid": np.ones((n, h), bool), "dt": 0.1,
    }
    fields.update(over)
    return AgentHistory(**fields)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("history", "message"),
    [
        (_history(dt=0.0), "AgentHistory.dt must be a finite number > 0 s, got 0.0"),
        (_history(dt=-0.1), "got -0.1"),
        (_history(dt=float("nan")), "got nan"),
        (_history(valid=np.ones((1, 3), bool)), "AgentHistory.position has shape (1, 2, 2), "
                                                "expected (1, 3, 2)"),
        (_history(valid=np.ones(2, bool)), "AgentHistory.valid must be [N, H]"),
        (_history(valid=np.ones((1, 2))), "AgentHistory.valid must be bool"),
        (_history(n=2), "Scene.history has 2 agents, the scene has 1"),
        (_history(heading=np.array([[0.0, np.inf]])),
         "AgentHistory.heading is not finite for agent row 0 at history step 1"),
    ],
)
def test_history_is_checked_at_the_boundary(history, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        Scene.create([[0.0, 0.0]], [[10.0, 0.0]], history=history)


def test_history_may_hold_anything_where_it_is_not_valid():
    past = _history(heading=np.array([[np.nan, 0.0]]), valid=np.array([[False, True]]))
    scene = Scene.create([[0.0, 0.0]], [[10.0, 0.0]], history=past)
    pred = make("cv-turn").predict(scene, 1.0, 0.1)
    assert np.isfinite(pred.mean).all()


def test_lanes_of_the_right_type_pass():
    lm = LaneMap.from_polylines([[[0.0, 0.0], [10.0, 0.0]]])
    assert Scene.create(**TWO, lanes=lm).lanes is lm
