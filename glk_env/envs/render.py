"""Top-down rendering of the replay env with pygame on an off-screen surface.

The view is centred on the ego, `scale` pixels per metre, north (+y) up: the recording's
counter-clockwise frame appears as on a map (highway-env draws +y downwards instead).
`TopDownRenderer.world_to_pixel` maps world points (m) to pixel coordinates `(col, row)` of
the last rendered frame, so overlays (predictions, covariance ellipses) can be drawn on it.
"""

from __future__ import annotations

import os
import sys
import warnings
from typing import Any

import numpy as np

from glk_env.envs.collision import box_corners, fill_sizes
from glk_env.geometry.lane_map import LaneMap
from glk_env.scene import Scene

__all__ = ["TopDownRenderer", "has_display"]

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

_BACKGROUND = (100, 100, 100)
_ROAD = (150, 150, 150)
_CENTRE = (220, 220, 220)
_EGO = (50, 200, 0)
_OTHER = (100, 200, 255)
_REACTIVE = (255, 200, 80)
_CRASHED = (200, 0, 0)
_OUTLINE = (60, 60, 60)


def has_display() -> bool:
    """Whether a window can be opened (a desktop OS, or X11 / Wayland on Linux)."""
    if sys.platform in ("win32", "darwin"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


class TopDownRenderer:
    """Renders lanes and vehicles into `(height, width, 3)` uint8 frames.

    Args:
        width, height: pixels.
        scale: pixels per metre.
    """

    def __init__(self, width: int = 600, height: int = 600, scale: float = 5.0):
        import pygame

        self._pg = pygame
        self.width, self.height, self.scale = int(width), int(height), float(scale)
        self.centre = np.zeros(2)
        self._surface = pygame.Surface((self.width, self.height))
        self._window: Any = None

    def world_to_pixel(self, xy: np.ndarray) -> np.ndarray:
        """World points `[N, 2]` m -> pixel coordinates `[N, 2]` (col, row) of the last frame."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        col = (xy[:, 0] - self.centre[0]) * self.scale + 0.5 * self.width
        row = 0.5 * self.height - (xy[:, 1] - self.centre[1]) * self.scale
        return np.stack([col, row], axis=1)

    def render(self, scene: Scene, lanes: LaneMap | None, crashed: bool = False,
               reactive_ids: np.ndarray | None = None) -> np.ndarray:
        """Draw a scene (row 0 = ego, centred) and return `(height, width, 3)` uint8."""
        pg = self._pg
        surf = self._surface
        surf.fill(_BACKGROUND)
        self.centre = scene.position[0].copy() if scene.num_agents else np.zeros(2)
        if lanes is not None and lanes.num_lanes:
            px = self.world_to_pixel(lanes.vertices)
            for k in range(lanes.num_lanes):  # drawing calls are per lane; the maths is not
                pts = px[lanes.offsets[k]: lanes.offsets[k + 1]]
                if pts.shape[0] < 2:
                    continue
                w = max(1, int(lanes.widths[k] * self.scale))
                pg.draw.lines(surf, _ROAD, False, pts.tolist(), w)
            for k in range(lanes.num_lanes):
                pts = px[lanes.offsets[k]: lanes.offsets[k + 1]]
                if pts.shape[0] >= 2:
                    pg.draw.lines(surf, _CENTRE, False, pts.tolist(), 1)
        if scene.num_agents:
            corners = box_corners(scene.position, scene.heading, fill_sizes(scene.size))
            cpx = self.world_to_pixel(corners.reshape(-1, 2)).reshape(-1, 4, 2)
            reactive = (np.isin(scene.ids, reactive_ids) if reactive_ids is not None
                        else np.zeros(scene.num_agents, dtype=bool))
            half = 0.5 * np.hypot(self.width, self.height)
            near = np.hypot(*(scene.position - self.centre).T) * self.scale < half + 50
            near[0] = True
            for i in np.flatnonzero(near)[::-1]:  # ego last, on top
                if i == 0:
                    color = _CRASHED if crashed else _EGO
                else:
                    color = _REACTIVE if reactive[i] else _OTHER
                poly = cpx[i].tolist()
                pg.draw.polygon(surf, color, poly)
                pg.draw.polygon(surf, _OUTLINE, poly, 1)
                front = 0.5 * (cpx[i, 0] + cpx[i, 1])
                mid = cpx[i].mean(axis=0)
                pg.draw.line(surf, _OUTLINE, mid.tolist(), front.tolist(), 1)
        return np.transpose(pg.surfarray.array3d(surf), (1, 0, 2)).copy()

    def show(self, frame: np.ndarray, fps: float) -> None:
        """Show a frame in a pygame window (`render_mode='human'`).

        Without a display, pygame's off-screen video driver takes the window (as for
        highway-env's own envs, so checkers that try every render mode pass) and a warning
        says that nothing will be seen.
        """
        pg = self._pg
        if self._window is None:
            if not has_display():
                warnings.warn(
                    "render_mode='human' without a display (DISPLAY is not set): frames go to "
                    "an off-screen window; use render_mode='rgb_array' for frames or video",
                    stacklevel=3,
                )
                os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
            pg.display.init()
            self._window = pg.display.set_mode((self.width, self.height))
            pg.display.set_caption("glk_env CitySimReplay")
            self._clock = pg.time.Clock()
        pg.event.pump()
        pg.surfarray.blit_array(self._window, np.transpose(frame, (1, 0, 2)))
        pg.display.flip()
        self._clock.tick(fps)

    def close(self) -> None:
        if self._window is not None:
            self._pg.display.quit()
            self._window = None
