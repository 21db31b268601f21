"""Plain numpy references the geometry tests compare the compiled queries with."""

from __future__ import annotations

import numpy as np


def clamped_segment_distance(
    points: np.ndarray, start: np.ndarray, u: np.ndarray, length: np.ndarray
) -> np.ndarray:
    """Clamped distance (m) from points `[..., 2]` to segments (start, unit tangent, length),
    broadcasting: `|p - (a + clip((p - a) . u, 0, length) u)|`."""
    r = points - start
    t = np.clip(np.sum(r * u, axis=-1), 0.0, length)
    return np.linalg.norm(r - t[..., None] * u, axis=-1)
