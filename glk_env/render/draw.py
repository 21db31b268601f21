"""Drawing predicted paths and 1-sigma covariance ellipses onto an RGB frame, with numpy only.

Pixels: `(px, py)` with `px` the column and `py` the row of a `[H, W, 3]` uint8 frame.
World -> pixel is any affine map (`to_pixel`); for highway-env it is `WorldSurface.pos2pix`:
`p = (xy - origin) * scaling` (rounded down), see `world_to_pixel`; the replay env exposes its
own `world_to_pixel(xy)`. Ellipses are mapped with the map's Jacobian J: `Sigma_px = J Sigma J^T`.
Lines and ellipses are drawn by dense sampling (about two samples per pixel);
samples outside the frame are dropped.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from glk_env.predictors.base import Prediction

__all__ = [
    "ELLIPSE_COLOR",
    "PATH_COLOR",
    "affine_jacobian",
    "draw_ellipses",
    "draw_polylines",
    "draw_prediction",
    "world_to_pixel",
]

PATH_COLOR = (255, 60, 200)
ELLIPSE_COLOR = (40, 160, 255)


def world_to_pixel(xy: np.ndarray, origin: np.ndarray, scaling: float) -> np.ndarray:
    """`[..., 2]` float pixel coordinates of world points `xy [..., 2]` m (px/m `scaling`)."""
    return (np.asarray(xy, dtype=np.float64) - np.asarray(origin, dtype=np.float64)) * scaling


def _plot(frame: np.ndarray, px: np.ndarray, color: tuple[int, int, int]) -> None:
    pts = np.floor(px.reshape(-1, 2)).astype(np.int64)
    h, w = frame.shape[:2]
    ok = (pts[:, 0] >= 0) & (pts[:, 0] < w) & (pts[:, 1] >= 0) & (pts[:, 1] < h)
    pts = pts[ok]
    frame[pts[:, 1], pts[:, 0]] = np.asarray(color, dtype=frame.dtype)


def draw_polylines(
    frame: np.ndarray, points: np.ndarray, color: tuple[int, int, int] = PATH_COLOR
) -> None:
    """Draw P polylines in place.

    Args:
        frame: `[H, W, 3]` uint8, modified in place.
        points: `[P, V, 2]` pixel coordinates (V >= 2 vertices each; NaN vertices skipped).
        color: RGB.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 3 or points.shape[1] < 2 or points.shape[0] == 0:
        return
    a, b = points[:, :-1], points[:, 1:]  # [P, V-1, 2]
    seg = np.hypot(*(b - a).transpose(2, 0, 1))
    finite = np.isfinite(seg)
    longest = float(np.max(seg[finite])) if np.any(finite) else 0.0
    n = int(min(max(2, np.ceil(2.0 * longest) + 1), 4096))
    u = np.linspace(0.0, 1.0, n)[:, None]  # [n, 1]
    samples = a[:, :, None, :] + u * (b - a)[:, :, None, :]  # [P, V-1, n, 2]
    samples = samples[finite]
    _plot(frame, samples, color)


def draw_ellipses(
    frame: np.ndarray,
    centers: np.ndarray,
    cov: np.ndarray,
    color: tuple[int, int, int] = ELLIPSE_COLOR,
    n_sigma: float = 1.0,
) -> None:
    """Draw E covariance ellipses `{c + n_sigma L u : |u| = 1}` in place, `L L^T = cov`.

    Args:
        frame: `[H, W, 3]` uint8, modified in place.
        centers: `[E, 2]` pixels.
        cov: `[E, 2, 2]` pixels^2, symmetric PSD (tiny negative eigenvalues clipped to 0).
        color: RGB.
        n_sigma: radius in standard deviations.
    """
    centers = np.asarray(centers, dtype=np.float64).reshape(-1, 2)
    cov = np.asarray(cov, dtype=np.float64).reshape(-1, 2, 2)
    if centers.shape[0] == 0:
        return
    lam, vec = np.linalg.eigh(0.5 * (cov + np.swapaxes(cov, 1, 2)))  # [E, 2], [E, 2, 2]
    radii = n_sigma * np.sqrt(np.maximum(lam, 0.0))  # [E, 2]
    biggest = float(np.max(radii)) if np.all(np.isfinite(radii)) else 0.0
    n = int(min(max(16, np.ceil(2.0 * 2.0 * np.pi * biggest)), 4096))
    ang = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    unit = np.stack([np.cos(ang), np.sin(ang)], axis=1)  # [n, 2]
    # point = c + V diag(r) u
    pts = centers[:, None, :] + np.einsum("eij,ej,nj->eni", vec, radii, unit)
    _plot(frame, pts[np.all(np.isfinite(pts), axis=(1, 2))], color)


def affine_jacobian(to_pixel: Callable[[np.ndarray], np.ndarray], at: np.ndarray) -> np.ndarray:
    """`[2, 2]` px/m, the Jacobian of an affine world -> pixel map (from three points)."""
    at = np.asarray(at, dtype=np.float64).reshape(2)
    probe = at[None, :] + np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    p = np.asarray(to_pixel(probe), dtype=np.float64)
    return np.stack([p[1] - p[0], p[2] - p[0]], axis=1)


def draw_prediction(
    frame: np.ndarray,
    prediction: Prediction,
    to_pixel: Callable[[np.ndarray], np.ndarray],
    start: np.ndarray | None = None,
    path_color: tuple[int, int, int] = PATH_COLOR,
    ellipse_color: tuple[int, int, int] = ELLIPSE_COLOR,
    ellipse_every: int = 5,
    agents: np.ndarray | None = None,
) -> np.ndarray:
    """Draw every valid mode's path and 1-sigma position ellipses in place; returns `frame`.

    Args:
        frame: `[H, W, 3]` uint8.
        prediction: N agents, M modes, T instants (world frame, m).
        to_pixel: affine world -> pixel map, `[P, 2]` m -> `[P, 2]` px (e.g.
            `lambda xy: world_to_pixel(xy, origin, scaling)` for highway-env's viewer).
        start: optional `[N, 2]` m current positions, prepended to each path.
        ellipse_every: draw an ellipse at every n-th time point (and the last).
        agents: optional `[N]` bool, the agents to draw (default all).
    """
    n, m, t = prediction.mean.shape[:3]
    if n == 0 or t == 0:
        return frame
    sel = prediction.valid  # [N, M]
    if agents is not None:
        agents = np.asarray(agents, dtype=bool).reshape(-1)
        if agents.shape[0] != n:
            raise ValueError(f"agents must have one entry per agent ({n}), got {agents.shape[0]}")
        sel = sel & agents[:, None]
    xy = prediction.mean[..., :2]  # [N, M, T, 2]
    if start is not None:
        s = np.broadcast_to(np.asarray(start, dtype=np.float64)[:, None, None, :], (n, m, 1, 2))
        xy = np.concatenate([s, xy], axis=2)
    paths = xy.reshape(n * m, -1, 2)[sel.reshape(-1)]
    if paths.shape[0] == 0:
        return frame
    v = paths.shape[1]
    draw_polylines(frame, np.asarray(to_pixel(paths.reshape(-1, 2))).reshape(-1, v, 2),
                   path_color)
    k = np.unique(np.r_[np.arange(ellipse_every - 1, t, max(1, ellipse_every)), t - 1])
    centers_w = prediction.mean[:, :, k, :2][sel].reshape(-1, 2)
    cov_w = prediction.cov[:, :, k, :2, :2][sel].reshape(-1, 2, 2)
    centers = np.asarray(to_pixel(centers_w), dtype=np.float64).reshape(-1, 2)
    jac = affine_jacobian(to_pixel, centers_w[0])
    cov = jac @ cov_w @ jac.T  # Sigma_px = J Sigma J^T
    draw_ellipses(frame, centers, cov, ellipse_color)
    return frame
