"""glk_env.render: the legend tile, pasting it, hiding agents, the overlay's legend rows."""

from __future__ import annotations

import numpy as np
import pytest

from glk_env.predictors.base import Prediction
from glk_env.render import (
    ELLIPSE_COLOR,
    PATH_COLOR,
    PredictionOverlay,
    draw_prediction,
    legend_font_px,
    legend_tile,
    paste_tile,
)


def _prediction(cov_scale: float = 1.0) -> Prediction:
    """Two agents driving +x at 10 m/s from (0, 0) and (0, 10), T = 30 at dt = 0.1 s."""
    times = 0.1 * np.arange(1, 31)
    mean = np.zeros((2, 1, 30, 4))
    mean[:, 0, :, 0] = 10.0 * times
    mean[1, 0, :, 1] = 10.0
    mean[:, 0, :, 2] = 10.0
    cov = np.zeros((2, 1, 30, 4, 4))
    cov[..., 0, 0] = cov[..., 1, 1] = cov_scale * times
    return Prediction(mean=mean, cov=cov, prob=np.ones((2, 1)), valid=np.ones((2, 1), bool),
                      times=times, ids=np.array([7, 9]), lane=np.full((2, 1), -1), model="t")


def _to_pixel(xy: np.ndarray) -> np.ndarray:
    return np.asarray(xy, dtype=np.float64) * 4.0 + np.array([10.0, 20.0])  # 4 px/m


def test_legend_tile_has_its_swatches_and_text() -> None:
    tile = legend_tile([(PATH_COLOR, "line", "glk-cv predicted path, 0-3 s"),
                        (ELLIPSE_COLOR, "ring", "1-sigma position, every 0.5 s")], font_px=12)
    assert tile.dtype == np.uint8 and tile.ndim == 3 and tile.shape[2] == 3
    assert 2 * 12 <= tile.shape[0] <= 4 * 12  # two rows of 1.5 font heights
    assert np.any(np.all(tile == PATH_COLOR, axis=-1))  # the stroke's core is the exact colour
    dark = np.all(tile < 80, axis=-1)  # black text
    assert dark.sum() > 100
    # cropped to its content: the rightmost column of text ends near the tile's edge
    assert np.flatnonzero(dark.any(axis=0))[-1] > tile.shape[1] - 12
    with pytest.raises(ValueError, match="kind"):
        legend_tile([(PATH_COLOR, "box", "x")])
    with pytest.raises(ValueError, match="font_px"):
        legend_tile([(PATH_COLOR, "line", "x")], font_px=3)


@pytest.mark.parametrize("corner", ["bottom-left", "top-left"])
def test_paste_tile_blends_the_corner_only(corner: str) -> None:
    frame = np.full((40, 60, 3), 100, dtype=np.uint8)
    tile = np.full((10, 20, 3), 200, dtype=np.uint8)
    paste_tile(frame, tile, margin=2, alpha=0.75, corner=corner)
    rows = slice(2, 12) if corner == "top-left" else slice(28, 38)
    expected = round(0.75 * 200 + 0.25 * 100)  # 175
    assert np.all(frame[rows, 2:22] == expected)
    untouched = np.ones(frame.shape[:2], bool)
    untouched[rows, 2:22] = False
    assert np.all(frame[untouched] == 100)
    big = np.zeros((100, 100, 3), dtype=np.uint8)  # larger than the frame: cut, no error
    paste_tile(frame, big, margin=2)
    with pytest.raises(ValueError, match="corner"):
        paste_tile(frame, tile, corner="middle")


def test_legend_font_follows_the_frame() -> None:
    assert legend_font_px(150, 600) == 10
    assert legend_font_px(30, 30) == 9 and legend_font_px(2000, 2000) == 18


def test_hidden_agents_get_no_path() -> None:
    pred = _prediction()
    both = np.zeros((100, 160, 3), dtype=np.uint8)
    draw_prediction(both, pred, _to_pixel)
    one = np.zeros_like(both)
    draw_prediction(one, pred, _to_pixel, agents=np.array([True, False]))
    row_a, row_b = 20, 60  # y = 0 m and y = 10 m at 4 px/m + 20
    assert np.any(np.all(both[row_b] == PATH_COLOR, axis=-1))
    assert not np.any(one[row_b - 8 : row_b + 9])  # neither its path nor its ellipses
    np.testing.assert_array_equal(one[: row_a + 9], both[: row_a + 9])
    with pytest.raises(ValueError, match="one entry per agent"):
        draw_prediction(one, pred, _to_pixel, agents=np.array([True]))


def test_overlay_legend_rows_and_hidden_ids() -> None:
    overlay = PredictionOverlay("glk-cv")
    rows = overlay.legend_entries(_prediction())
    assert [text for _, _, text in rows] == ["glk-cv predicted path, 0-3 s",
                                             "1-sigma position, every 0.5 s"]
    # a model without covariance: no ellipse row
    assert [k for _, k, _ in PredictionOverlay("cv").legend_entries(_prediction(0.0))] == ["line"]
    frame = np.zeros((100, 160, 3), dtype=np.uint8)
    overlay.draw(frame, _prediction(), _to_pixel, hidden=np.array([9]))
    assert not np.any(np.all(frame[52:69] == PATH_COLOR, axis=-1))  # agent 9 (y = 10 m)
    assert np.any(np.all(frame[20] == PATH_COLOR, axis=-1))  # agent 7
    assert np.any(np.all(frame[-30:, :40] > 150, axis=-1))  # the light legend, bottom left
    with pytest.raises(ValueError, match="ellipse_every"):
        PredictionOverlay("cv", ellipse_every=0)
