"""A small legend (colour swatches and text) rendered to an RGB tile and pasted onto frames.

Text needs a font rasteriser, so the tile is drawn with matplotlib's Agg canvas (a core
dependency; no display, no global backend change) and cropped to its content. Frames are
`[H, W, 3]` uint8 as in `glk_env.render.draw`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["legend_font_px", "legend_tile", "paste_tile"]

_BG = (255, 255, 255)


def legend_font_px(height: int, width: int) -> int:
    """Font size, px, for a frame of `height x width` px: 1/15 of the shorter side, 9 to 18."""
    return int(np.clip(round(min(height, width) / 15.0), 9, 18))


def legend_tile(
    entries: Sequence[tuple[tuple[int, int, int], str, str]], font_px: int = 11
) -> np.ndarray:
    """`[h, w, 3]` uint8 tile: one row per entry, a swatch then the text, on white.

    Args:
        entries: `(rgb, kind, text)`; kind "line" (a short stroke, for paths) or "ring" (an
            open circle, for covariance ellipses).
        font_px: text height, px (>= 6).

    Raises:
        ValueError: on an unknown kind or a font below 6 px.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if font_px < 6:
        raise ValueError(f"font_px must be >= 6, got {font_px!r}")
    for _, kind, _ in entries:
        if kind not in ("line", "ring"):
            raise ValueError(f"legend entry kind must be 'line' or 'ring', got {kind!r}")
    row = 1.5 * font_px  # px per entry
    longest = max((len(text) for _, _, text in entries), default=1)
    width = int(font_px * (0.75 * longest + 4)) + 8  # generous; cropped below
    height = int(row * max(len(entries), 1) + 0.6 * font_px)
    dpi = 100.0
    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi, facecolor="white")
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.set_xlim(0.0, width)
    ax.set_ylim(height, 0.0)  # pixel rows downwards
    ax.set_axis_off()
    pt = font_px * 72.0 / dpi  # px -> points at this dpi
    for k, (rgb, kind, text) in enumerate(entries):
        y = 0.3 * font_px + row * (k + 0.5)
        color = np.asarray(rgb, dtype=float) / 255.0
        x0 = 0.4 * font_px
        if kind == "line":
            ax.plot([x0, x0 + 1.6 * font_px], [y, y], color=color, linewidth=0.25 * pt,
                    solid_capstyle="butt")
        else:
            ax.plot([x0 + 0.8 * font_px], [y], marker="o", markersize=0.8 * pt,
                    markerfacecolor="none", markeredgecolor=color, markeredgewidth=0.15 * pt)
        ax.text(x0 + 2.2 * font_px, y, text, fontsize=pt, va="center", ha="left",
                color="black")
    canvas.draw()
    tile = np.asarray(canvas.buffer_rgba())[..., :3].copy()
    used = np.flatnonzero(np.any(tile != np.asarray(_BG, dtype=np.uint8), axis=(0, 2)))
    right = int(used[-1]) + 1 + int(0.4 * font_px) if used.size else 1
    return tile[:, : min(right, tile.shape[1])]


def paste_tile(frame: np.ndarray, tile: np.ndarray, margin: int = 4, alpha: float = 0.85,
               corner: str = "bottom-left") -> None:
    """Blend `tile` onto a corner of `frame` in place (cut to the frame).

    `out = alpha * tile + (1 - alpha) * frame` over the tile's area, so the scene shows
    faintly through the legend. `corner`: "bottom-left" (default: highway-env draws its road
    in the upper part of the frame) or "top-left".
    """
    if corner not in ("bottom-left", "top-left"):
        raise ValueError(f"corner must be 'bottom-left' or 'top-left', got {corner!r}")
    h = min(tile.shape[0], frame.shape[0] - margin)
    w = min(tile.shape[1], frame.shape[1] - margin)
    if h <= 0 or w <= 0:
        return
    top = margin if corner == "top-left" else frame.shape[0] - margin - h
    region = frame[top : top + h, margin : margin + w].astype(np.float64)
    blended = alpha * tile[:h, :w].astype(np.float64) + (1.0 - alpha) * region
    frame[top : top + h, margin : margin + w] = np.rint(blended).astype(frame.dtype)
