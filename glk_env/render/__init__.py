"""Drawing predictions (paths, covariance ellipses) onto RGB frames."""

from glk_env.render.draw import (
    affine_jacobian,
    draw_ellipses,
    draw_polylines,
    draw_prediction,
    world_to_pixel,
)

__all__ = [
    "affine_jacobian",
    "draw_ellipses",
    "draw_polylines",
    "draw_prediction",
    "world_to_pixel",
]
