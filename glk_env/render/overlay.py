"""`PredictionOverlay`: a model's predicted paths, 1-sigma ellipses and a legend on a frame.

The legend says what is drawn: the model, the horizon of its paths, and the spacing of the
1-sigma position ellipses (left out for a model without covariance). Vehicles named in
`hidden` (crashed or removed ones) get no prediction drawn.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from glk_env.predictors.base import Prediction
from glk_env.render.draw import ELLIPSE_COLOR, PATH_COLOR, draw_prediction
from glk_env.render.legend import legend_font_px, legend_tile, paste_tile

__all__ = ["PredictionOverlay"]


class PredictionOverlay:
    """Draws one model's predictions with a legend; keeps the legend tile of the last frame
    size and contents (rendering text costs more than drawing the paths).

    Args:
        model: the model's name, as shown in the legend.
        ellipse_every: an ellipse at every n-th prediction time point (and the last).
        legend: draw the legend.
    """

    def __init__(self, model: str, ellipse_every: int = 5, legend: bool = True) -> None:
        if int(ellipse_every) != ellipse_every or ellipse_every < 1:
            raise ValueError(f"ellipse_every must be an integer >= 1, got {ellipse_every!r}")
        self.model = model
        self.ellipse_every = int(ellipse_every)
        self.legend = bool(legend)
        self._tile_key: tuple | None = None
        self._tile: np.ndarray | None = None

    def legend_entries(self, prediction: Prediction) -> list[tuple[tuple[int, int, int], str, str]]:
        """`(rgb, kind, text)` rows of the legend of `prediction` (see `legend_tile`)."""
        times = prediction.times
        horizon = float(times[-1]) if times.size else 0.0
        rows = [(PATH_COLOR, "line", f"{self.model} predicted path, 0-{horizon:g} s")]
        has_cov = bool(np.any(prediction.cov[..., :2, :2][prediction.valid] != 0.0))
        if has_cov and times.size:
            every = float(times[min(self.ellipse_every, times.size) - 1])
            rows.append((ELLIPSE_COLOR, "ring", f"1-sigma position, every {every:g} s"))
        return rows

    def draw(
        self,
        frame: np.ndarray,
        prediction: Prediction,
        to_pixel: Callable[[np.ndarray], np.ndarray],
        start: np.ndarray | None = None,
        hidden: np.ndarray | None = None,
    ) -> np.ndarray:
        """Draw on `frame` (`[H, W, 3]` uint8, in place) and return it.

        Args:
            prediction: N agents (world frame, m).
            to_pixel: affine world -> pixel map (see `glk_env.render.draw`).
            start: optional `[N, 2]` m current positions, prepended to each path.
            hidden: optional agent ids drawn without prediction (crashed, removed).
        """
        agents = None
        if hidden is not None and np.size(hidden):
            agents = ~np.isin(prediction.ids, np.asarray(hidden, dtype=np.int64))
        draw_prediction(frame, prediction, to_pixel, start=start,
                        ellipse_every=self.ellipse_every, agents=agents)
        if self.legend:
            entries = self.legend_entries(prediction)
            font = legend_font_px(frame.shape[0], frame.shape[1])
            key = (font, tuple(text for _, _, text in entries))
            if key != self._tile_key or self._tile is None:
                self._tile, self._tile_key = legend_tile(entries, font), key
            paste_tile(frame, self._tile)
        return frame
