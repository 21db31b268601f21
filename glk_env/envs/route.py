"""The ego's logged route: its recorded track as a polyline, and where along it the ego is.

The replay env measures the ego's progress (`progress_reward`) and its forward speed
(`high_speed_reward`: speed times the cosine of the angle to the route's heading) against the
track the ego drove in the log, whatever action type moves it now.
"""

from __future__ import annotations

import numpy as np

from glk_env.data.recording import Recording
from glk_env.geometry import kernels

__all__ = ["LoggedRoute", "project_on_route", "route_pack"]


def route_pack(poly: np.ndarray, cum: np.ndarray) -> tuple[np.ndarray, ...]:
    """The ego's logged route `poly [K, 2]` (cumulative length `cum [K]` m) packed for the
    projection kernels: `(ax, ay, ux, uy, ln, s0)`, `[K - 1]` each (zero-length segments
    get a zero tangent, so their distance is the distance to their start)."""
    d = np.diff(poly, axis=0)
    ln = np.hypot(d[:, 0], d[:, 1])
    u = np.where(ln[:, None] > 0, d / np.where(ln > 0, ln, 1.0)[:, None], 0.0)
    flat = [poly[:-1, 0], poly[:-1, 1], u[:, 0], u[:, 1], ln, cum[:-1]]
    return tuple(np.ascontiguousarray(a, dtype=np.float64) for a in flat)


def project_on_route(
    poly: np.ndarray, pack: tuple[np.ndarray, ...], p: np.ndarray, near: int, heading: float
) -> tuple[float, float, int]:
    """Project point `p [2]` on the route `poly [K, 2]` (`pack = route_pack(poly, cum)`).

    Searches segments `near - 10 .. near + 59` first (the route is followed forwards) and the
    whole line when the window's best is farther than 10 m (`kernels.project_point`, exact
    ties to the lower index; the arc length is clamped to the chosen segment: no
    extrapolation past the route's ends). Returns (arc length m, segment heading rad,
    segment index); `heading` is kept on zero-length segments.
    """
    k = poly.shape[0] - 1
    if k < 1:
        return 0.0, heading, 0
    ax, ay, ux, uy, ln, s0 = pack
    px, py = float(p[0]), float(p[1])
    lo, hi = max(near - 10, 0), min(near + 60, k) - 1  # the window's first / last segment
    s, _, f, dist = kernels.project_point(px, py, ax, ay, ux, uy, ln, s0, 0, k - 1, lo + 1,
                                          hi - lo, kernels.LOWER_INDEX_TIES)
    if not dist <= 10.0:
        s, _, f, dist = kernels.project_point(px, py, ax, ay, ux, uy, ln, s0, 0, k - 1, 0, -1,
                                              kernels.LOWER_INDEX_TIES)
    s = min(max(s, s0[f]), s0[f] + ln[f])
    if ln[f] > 0:
        heading = float(np.arctan2(poly[f + 1, 1] - poly[f, 1], poly[f + 1, 0] - poly[f, 0]))
    return float(s), heading, int(f)


class LoggedRoute:
    """A logged track `points [K, 2]` m and the ego's place on it.

    Attributes:
        s: arc length m of the ego's last projection; `heading`: rad, the route's heading
            there; `segment`: the segment index (the next search starts near it).
    """

    def __init__(self, points: np.ndarray, near: int, position: np.ndarray, heading: float):
        self.points = points
        seg = np.hypot(*np.diff(points, axis=0).T) if points.shape[0] > 1 else np.zeros(0)
        self.cum = np.concatenate([[0.0], np.cumsum(seg)])  # [K] m
        self.pack = route_pack(points, self.cum)
        self.s, self.heading, self.segment = project_on_route(points, self.pack, position, near,
                                                              heading)

    @classmethod
    def of_track(cls, recording: Recording, agent: int, row: int,
                 position: np.ndarray, heading: float) -> LoggedRoute:
        """`agent`'s whole logged track, the ego at `position [2]` m near its row `row`."""
        sl = recording.track_slice(agent)
        points = np.stack([recording.x[sl], recording.y[sl]], axis=1)
        return cls(points, row - sl.start, position, heading)

    def advance(self, position: np.ndarray) -> float:
        """Project the ego's new `position [2]` m; returns the arc length gained, m."""
        s_prev = self.s
        self.s, self.heading, self.segment = project_on_route(
            self.points, self.pack, position, self.segment, self.heading)
        return self.s - s_prev
