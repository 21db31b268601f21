"""The frame rate of a recording file that does not state it: what the data itself says.

A CitySim(-format) CSV numbers frames but records no frame rate. Two things in a file can tell:

- a time column (`TIME_COLUMNS`: `timestamp`, `time`, `time_s` in seconds, `timestamp_ms`,
  `time_ms` in milliseconds): fps = frame step / median time step;
- the `speed` column (mph) against the positions: a car moving at speed v covers
  v / fps per frame, so over a stretch of `SPAN_ROWS` rows of a track (frame numbers f_i, f_j,
  mean speed of the stretch faster than `MIN_SPEED_MPS`)

      fps = median( v_mean (f_j - f_i) / |p_j - p_i| ),

  trusted only when the stretches agree (interquartile range within `MAX_SPREAD` of the
  median); a speed column in other units or unrelated to the positions then says nothing.

`resolve_fps` chooses: the fps given by the user when there is one (with a warning when the
data disagrees by more than `TOLERANCE`), else the time column, else the speed column, else
`fallback` (30 for CitySim) with a warning. An estimate further than `TOLERANCE` from every
common rate is not used (a speed column in km/h, or a constant, says nothing). An estimate
within `TOLERANCE` (10 %) of a common rate (`COMMON_RATES`) is snapped to it, so noise in the
speed column does not move the numbers
(on the shipped synthetic recording, 30 fps, the speed column gives 28.8: the simulator's
speed is not exactly the distance its recorded positions cover per frame).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

__all__ = [
    "COMMON_RATES",
    "MAX_SPREAD",
    "MIN_SPEED_MPS",
    "SPAN_ROWS",
    "TIME_COLUMNS",
    "TOLERANCE",
    "FrameRate",
    "fps_from_speed",
    "fps_from_time",
    "resolve_fps",
]

TIME_COLUMNS: dict[str, float] = {
    "timestamp": 1.0, "time": 1.0, "time_s": 1.0, "timestamp_ms": 1e-3, "time_ms": 1e-3,
}
"""Time column names (lower case) -> seconds per unit."""
COMMON_RATES = (5.0, 10.0, 12.5, 15.0, 20.0, 24.0, 25.0, 30.0, 50.0, 60.0, 100.0, 120.0)
"""Rates an estimate is snapped to (29.97 is not: a speed column cannot tell it from 30)."""
TOLERANCE = 0.1
MIN_SPEED_MPS = 2.0
SPAN_ROWS = 10
MAX_SPREAD = 0.25
_MIN_PAIRS = 20


@dataclass(frozen=True)
class FrameRate:
    """The chosen frame rate and where it came from.

    Attributes:
        fps: frames per second used.
        source: "given", "time column 'NAME'", "speed column" or "assumed".
        from_data: what the data says (NaN when it says nothing).
        data_source: which column `from_data` came from ("" when none).
        raw: the estimate before snapping to `COMMON_RATES` (NaN when none).
    """

    fps: float
    source: str
    from_data: float
    data_source: str
    raw: float = float("nan")


def _snap(fps: float) -> float:
    near = min(COMMON_RATES, key=lambda c: abs(c - fps))
    return near if abs(near - fps) <= TOLERANCE * near else fps


def _pairs(agent: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """Index i of consecutive rows (i, i+1) of the same track (rows sorted by agent, frame)."""
    return np.flatnonzero((agent[1:] == agent[:-1]) & (frame[1:] > frame[:-1]))


def fps_from_time(agent: np.ndarray, frame: np.ndarray, time_s: np.ndarray) -> float:
    """fps = frame step / time step, the median over consecutive rows of tracks (NaN if none).

    Args: `[R]` arrays sorted by (agent, frame); `time_s` in seconds.
    """
    i = _pairs(agent, frame)
    dt = time_s[i + 1] - time_s[i]
    ok = np.isfinite(dt) & (dt > 0)
    if ok.sum() < 1:
        return float("nan")
    return float(np.median((frame[i + 1] - frame[i])[ok] / dt[ok]))


def fps_from_speed(
    agent: np.ndarray,
    frame: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    speed: np.ndarray,
    span_rows: int = SPAN_ROWS,
) -> float:
    """fps = mean speed * frame step / chord, the median over moving stretches of tracks.

    Each stretch is rows (i, i + span_rows) of one track (a chord over several frames, so
    position noise hardly matters); stretches slower than `MIN_SPEED_MPS` are left out.

    Args: `[R]` arrays sorted by (agent, frame); x, y in m, speed in m/s.

    Returns:
        fps, or NaN when fewer than 20 stretches move or the stretches disagree (interquartile
        range above `MAX_SPREAD` of the median: the speed column does not measure the
        positions' speed, e.g. wrong units or a constant).
    """
    k = span_rows
    if agent.shape[0] <= k:
        return float("nan")
    i = np.flatnonzero(agent[k:] == agent[:-k])
    j = i + k
    csum = np.concatenate([[0.0], np.cumsum(np.nan_to_num(speed))])
    v = (csum[j + 1] - csum[i]) / (k + 1)  # mean speed over rows i..j
    dist = np.hypot(x[j] - x[i], y[j] - y[i])
    ok = np.isfinite(speed[i]) & np.isfinite(speed[j]) & (v > MIN_SPEED_MPS) & (dist > 0)
    if ok.sum() < _MIN_PAIRS:
        return float("nan")
    ratio = v[ok] * (frame[j] - frame[i])[ok] / dist[ok]
    q25, med, q75 = np.percentile(ratio, [25, 50, 75])
    if not (med > 0 and (q75 - q25) <= MAX_SPREAD * med):
        return float("nan")
    return float(med)


def resolve_fps(
    name: str,
    given: float | None,
    from_time: tuple[str, float] | None,
    from_speed: float,
    fallback: float,
) -> FrameRate:
    """The fps to use (see the module docstring); warns when the data and the choice disagree.

    Args:
        name: the file, for the messages.
        given: the user's fps, or None.
        from_time: (column name, fps it gives) or None.
        from_speed: fps the speed column gives (NaN: none).
        fallback: fps assumed when nothing else says (CitySim: 30).
    """
    if from_time is not None and np.isfinite(from_time[1]) and from_time[1] > 0:
        raw, data_source = from_time[1], f"time column {from_time[0]!r}"
    elif np.isfinite(from_speed) and from_speed > 0:
        raw, data_source = from_speed, "speed column"
    else:
        raw, data_source = float("nan"), ""
    data = _snap(raw) if np.isfinite(raw) else raw
    if np.isfinite(data) and data not in COMMON_RATES:
        # no camera runs at 133 fps: the column is in other units or not what it seems
        warnings.warn(
            f"{name}: the file's {data_source} suggests {raw:.4g} fps, no common frame rate; "
            "not used",
            stacklevel=3,
        )
        raw, data, data_source = float("nan"), float("nan"), ""
    if given is not None:
        if np.isfinite(data) and abs(data - given) > TOLERANCE * given:
            warnings.warn(
                f"{name}: fps={given:g} was given, but the file's {data_source} says "
                f"{data:.3g} fps; check --fps (numbers at a wrong frame rate are wrong)",
                stacklevel=3,
            )
        return FrameRate(float(given), "given", data, data_source, raw)
    if np.isfinite(data):
        return FrameRate(data, data_source, data, data_source, raw)
    warnings.warn(
        f"{name}: the file states no frame rate (no time column, no usable speed column); "
        f"assuming {fallback:g} fps. Pass --fps if that is wrong",
        stacklevel=3,
    )
    return FrameRate(fallback, "assumed", data, data_source, raw)
