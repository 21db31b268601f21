"""Drawing predictions (paths, covariance ellipses) and their legend onto RGB frames."""

from glk_env.render.draw import (
    ELLIPSE_COLOR,
    PATH_COLOR,
    affine_jacobian,
    draw_ellipses,
    draw_polylines,
    draw_prediction,
    world_to_pixel,
)
from glk_env.render.legend import legend_font_px, legend_tile, paste_tile
from glk_env.render.overlay import PredictionOverlay

__all__ = [
    "ELLIPSE_COLOR",
    "PATH_COLOR",
    "PredictionOverlay",
    "affine_jacobian",
    "draw_ellipses",
    "draw_polylines",
    "draw_prediction",
    "legend_font_px",
    "legend_tile",
    "paste_tile",
    "world_to_pixel",
]
