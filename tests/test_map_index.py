"""`MapIndex`: one per map object, and every query gives the same answer with or without it."""

from __future__ import annotations

import numpy as np
import pytest

import glk_env.geometry.map_index as map_index_mod
from glk_env.geometry import (
    LaneMap,
    MapIndex,
    associate,
    build_route_templates,
    project_onto_lanes,
    project_onto_map,
)
from glk_env.geometry.projection import nearest_segments


def ring_map(k: int = 3, radius: float = 30.0) -> LaneMap:
    th = np.linspace(0.0, 2 * np.pi, 61)
    return LaneMap.from_polylines(
        [np.c_[(radius + 4 * j) * np.cos(th), (radius + 4 * j) * np.sin(th)] for j in range(k)],
        successors=[[j] for j in range(k)],
    )


def test_index_belongs_to_one_map_object():
    lm = ring_map()
    index = MapIndex.build(lm)
    assert index.lane_map is lm
    assert MapIndex.reuse(index, lm) is index
    twin = ring_map()  # equal, but another object: another index
    other = MapIndex.reuse(index, twin)
    assert other is not index and other.lane_map is twin
    assert MapIndex.of(lm, None).lane_map is lm
    with pytest.raises(ValueError, match="another lane map"):
        MapIndex.of(twin, index)
    with pytest.raises(TypeError, match="LaneMap"):
        MapIndex.build("lanes.json")  # type: ignore[arg-type]
    assert "3 lanes" in repr(index)


def test_gates_are_kept_per_lateral_limit_and_bounded(monkeypatch):
    lm = ring_map()
    index = MapIndex.build(lm)
    assert index.gate(None) is index.gate(None)
    assert index.gate(1.0) is index.gate(1)
    assert index.gate(1.0) is not index.gate(2.0)
    monkeypatch.setattr(map_index_mod, "_GATES", 3)
    for limit in np.linspace(0.5, 3.0, 10):
        index.gate(float(limit))
        assert len(index._gates) <= 3


def test_queries_with_and_without_an_index_agree():
    lm = ring_map(4)
    index = MapIndex.build(lm)
    rng = np.random.default_rng(0)
    ang = rng.uniform(0, 2 * np.pi, 50)
    r = 30.0 + 4.0 * rng.integers(0, 4, 50) + rng.normal(0, 1.0, 50)
    pts = np.c_[r * np.cos(ang), r * np.sin(ang)]
    heading = ang + np.pi / 2 + rng.normal(0, 0.2, 50)
    for _ in range(2):  # a second round on the now filled index
        a, b = associate(lm, pts, heading, index=index), associate(lm, pts, heading)
        for f in a.__dataclass_fields__:
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
        for got, want in ((project_onto_map(lm, pts, index=index), project_onto_map(lm, pts)),
                          (project_onto_lanes(lm, pts, a.lane[:, 0], index=index),
                           project_onto_lanes(lm, pts, a.lane[:, 0]))):
            for f in got.__dataclass_fields__:
                np.testing.assert_array_equal(getattr(got, f), getattr(want, f), err_msg=f)
        np.testing.assert_array_equal(nearest_segments(lm, pts, index=index)[0],
                                      nearest_segments(lm, pts)[0])
        lanes = rng.integers(0, 4, 20)
        need = rng.uniform(0, 400, 20)
        kept = build_route_templates(lm, lanes, need, 2, store=index.routes)
        fresh = build_route_templates(lm, lanes, need, 2)
        np.testing.assert_array_equal(kept[1], fresh[1])
        np.testing.assert_array_equal(kept[2], fresh[2])
        for g, w in zip(kept[3], fresh[3], strict=True):
            assert kept[0].lanes[g].tolist() == fresh[0].lanes[w].tolist()
            nv = int(fresh[0].num_vertices[w])
            np.testing.assert_array_equal(kept[0].vertices[g, :nv], fresh[0].vertices[w, :nv])
