"""Where the ego is on the map: on a lane, past an open lane end (the map's edge), or off road.

A point is on a lane when it is within that lane's width of its centre line (this is what
`offroad_reward` and `offroad_terminal` look at), and past an open lane end when it is within
the width of the centre line extended past the end of a lane that has no successor.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from glk_env.geometry import kernels
from glk_env.geometry.lane_map import LaneMap
from glk_env.geometry.projection import lane_segment_pack

__all__ = ["RoadCheck"]


@njit(cache=True, nogil=True)
def _road_status(
    px: float, py: float, ax: np.ndarray, ay: np.ndarray, ux: np.ndarray, uy: np.ndarray,
    ln: np.ndarray, width: np.ndarray, open_end: np.ndarray,
) -> int:
    """0 on a lane (within its width of a centre line), 1 past an open lane end (within the
    width of the line extended past the end), else 2 (`RoadCheck`'s codes)."""
    past = False
    for g in range(ax.shape[0]):
        rx, ry, along, d2 = kernels.clamped_sq_distance(px, py, ax[g], ay[g], ux[g], uy[g],
                                                        ln[g])
        if np.sqrt(d2) <= width[g]:
            return 0
        past = past or (open_end[g] and along > ln[g] and abs(ux[g] * ry - uy[g] * rx) <= width[g])
    return 1 if past else 2


@njit(cache=True, nogil=True)
def _within(
    px: float, py: float, ax: np.ndarray, ay: np.ndarray, ux: np.ndarray, uy: np.ndarray,
    ln: np.ndarray, radius: float,
) -> np.ndarray:
    """`[S]` bool, segments closer than `radius` m (clamped distance)."""
    keep = np.empty(ax.shape[0], np.bool_)
    for g in range(ax.shape[0]):
        d2 = kernels.clamped_sq_distance(px, py, ax[g], ay[g], ux[g], uy[g], ln[g])[3]
        keep[g] = np.sqrt(d2) < radius
    return keep


class RoadCheck:
    """Where is a point: on a lane (within its width of a centre line), past an open lane end
    (a lane without successors, i.e. the edge of the map), or off the road. Local cache.

    Segments within `radius` m of the last refresh point are kept; the cache is refreshed when
    the point moved more than `radius / 2` from it, so every segment that can be within a lane
    width of the point (< radius / 2) is in the cache. Distances from the projection kernel.
    """

    ON_ROAD, PAST_MAP_END, OFF_ROAD = 0, 1, 2

    def __init__(self, lanes: LaneMap, radius: float = 80.0):
        self.radius = float(max(radius, 4.0 * float(lanes.widths.max(initial=0.0))))
        no_succ = np.array([len(s) == 0 for s in lanes.successors], dtype=bool)
        pk = lane_segment_pack(lanes)
        self._all = (pk.ax, pk.ay, pk.ux, pk.uy, pk.ln,
                     np.ascontiguousarray(lanes.widths[lanes.seg_lane], dtype=np.float64),
                     np.ascontiguousarray(lanes.seg_last & no_succ[lanes.seg_lane]))
        self._centre = np.full(2, np.inf)
        self._sub = tuple(x[:0] for x in self._all)

    def status(self, p: np.ndarray) -> int:
        """`ON_ROAD`, `PAST_MAP_END` or `OFF_ROAD` for the point `p [2]` m."""
        px, py = float(p[0]), float(p[1])
        if np.hypot(*(p - self._centre)) > 0.5 * self.radius:
            keep = _within(px, py, *self._all[:5], self.radius)
            self._sub = tuple(np.ascontiguousarray(x[keep]) for x in self._all)
            self._centre = p.copy()
        return int(_road_status(px, py, *self._sub))

    def on_road(self, p: np.ndarray) -> tuple[bool, bool]:
        """(on the road, past the map's end) of the point `p [2]` m. A vehicle that drove out
        through an open lane end has left the map, not the road: it is on the road."""
        status = self.status(p)
        past_map_end = status == self.PAST_MAP_END
        return status == self.ON_ROAD or past_map_end, past_map_end
