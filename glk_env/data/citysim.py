"""CitySim CSV reader: drone-recorded vehicle tracks -> `Recording` (SI units).

CitySim files (one per site and recording, hundreds of MB) have one row per (frame, car) with
pixel and feet coordinates. The reader needs only `frameNum`, `carId`, `carCenterXft`,
`carCenterYft`; it uses, when present:

- `headXft, headYft, tailXft, tailYft`: vehicle length (head-tail distance) and the heading of a
  stopped vehicle;
- `boundingBox1Xft .. boundingBox4Yft`: vehicle width, the side of the box perpendicular to the
  head-tail axis (without head/tail: the shorter side is the width, the longer the length);
- `laneId`: the lane zone of the car centre, stored as `Recording.lane_id` (-1 where empty).

Everything else (pixels, lat/lon, `speed`, `heading`, `course`) is not read: the direction
columns are not trusted, velocities are re-estimated from positions.

Units and frame: feet -> metres (x 0.3048); time = frameNum / fps (30 fps by default). The
CitySim feet frame is used as is (no axis flip); headings are `atan2(dy, dx)` in that frame.

Velocities: per track and per contiguous run of frames (a gap in `frameNum` starts a new run),
a Savitzky-Golay differentiator (`scipy.signal.savgol_filter(deriv=1)`, window
`smoothing_window_s`, polynomial order `polyorder`) on the raw positions. The window is clipped
to the run's length (largest odd number <= the run length); runs too short for a polynomial fit
of that order use `np.gradient`, a single-frame run gets zero velocity. Positions themselves are
kept as recorded (they are the ground truth of the benchmarks).

Heading: the velocity direction where speed > `moving_speed` (0.5 m/s); otherwise the head-tail
direction when those columns are present, otherwise the last moving value of the track held
forward (the first moving value before the track first moves; 0 for a car that never moves).

Sizes are per-track medians of the per-frame values (the box is re-detected every frame, a car's
size does not change).
"""

from __future__ import annotations

import re
import zlib
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.signal import savgol_filter

from glk_env.data.recording import Recording
from glk_env.geometry.lane_map import LaneMap

__all__ = [
    "CITYSIM_FPS",
    "CITYSIM_REQUIRED",
    "FEET_TO_M",
    "read_citysim",
    "savgol_velocity",
]

FEET_TO_M = 0.3048
CITYSIM_FPS = 30.0
CITYSIM_REQUIRED = ("frameNum", "carId", "carCenterXft", "carCenterYft")
_HEAD_TAIL = ("headXft", "headYft", "tailXft", "tailYft")
_BOX = tuple(f"boundingBox{i}{c}ft" for i in range(1, 5) for c in "XY")
_LANE = "laneId"


# a truncated or fake .gz: gzip/zlib raise these, naming neither the file nor the cause
_BROKEN_FILE = (EOFError, OSError, zlib.error)


def _read_header(path: Path) -> list[str]:
    try:
        header = pd.read_csv(path, nrows=0)
    except pd.errors.EmptyDataError:
        raise ValueError(f"{path}: empty file (no header, no rows)") from None
    except (UnicodeDecodeError, pd.errors.ParserError) as exc:
        raise ValueError(f"{path}: not a readable CSV file ({exc})") from None
    except _BROKEN_FILE as exc:
        raise ValueError(f"{path}: cannot read the file ({type(exc).__name__}: {exc})") from None
    return [str(c) for c in header.columns]


def _read_columns(path: Path, usecols: list[str]) -> pd.DataFrame:
    try:
        return pd.read_csv(path, usecols=usecols, engine="pyarrow")
    except Exception as first:  # pyarrow refuses some legal files; the C engine explains
        text = str(first)
        extra = re.search(r"Expected (\d+) columns, got (\d+)", text)
        if extra and int(extra.group(2)) > int(extra.group(1)):
            # more fields than the header: the C engine would drop them quietly
            raise ValueError(f"{path}: a row has more fields than the header ({text})") from None
        try:
            return pd.read_csv(path, usecols=usecols, low_memory=False)
        except (pd.errors.ParserError, UnicodeDecodeError, ValueError) as exc:
            raise ValueError(f"{path}: cannot parse CSV ({exc})") from None
        except _BROKEN_FILE as exc:
            raise ValueError(
                f"{path}: cannot read the file ({type(exc).__name__}: {exc})"
            ) from None


def _numeric(path: Path, df: pd.DataFrame, name: str, required: bool) -> np.ndarray:
    """Column `name` as float64; ValueError naming the column, data row and value when a cell
    is not a number (or empty in a required column). Rows are numbered from 1 (the line after
    the header is row 1)."""
    col = df[name]
    if pd.api.types.is_bool_dtype(col.dtype) or not pd.api.types.is_numeric_dtype(col.dtype):
        # True/False cells (a bool column, or bools among numbers) are not numbers
        is_bool = col.map(lambda v: isinstance(v, (bool, np.bool_))).to_numpy(dtype=bool)
        as_num = pd.to_numeric(col.mask(is_bool), errors="coerce")
        bad = (as_num.isna().to_numpy() & col.notna().to_numpy()) | is_bool
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            cell = col.iloc[i]
            cell = cell.item() if isinstance(cell, np.generic) else cell  # True, not np.True_
            raise ValueError(
                f"{path}: column {name!r} has a non-numeric value {cell!r} at data row "
                f"{i + 1} (line {i + 2})"
            )
        col = as_num
    values = col.to_numpy(dtype=np.float64, na_value=np.nan)
    if required:
        bad = ~np.isfinite(values)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"{path}: column {name!r} has a missing or non-finite value "
                f"{float(values[i])!r} at data row {i + 1} (line {i + 2})"
            )
    return values


def _integral(path: Path, name: str, values: np.ndarray) -> np.ndarray:
    bad = values != np.rint(values)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"{path}: column {name!r} must hold integers, got {values[i]!r} at data row {i + 1}"
        )
    return values.astype(np.int64)


def _run_starts(agent: np.ndarray, frame: np.ndarray) -> tuple[np.ndarray, int]:
    """Start rows of contiguous runs (rows sorted by agent, frame) and the nominal frame step
    (the most common positive frame difference inside tracks; 1 when there is none)."""
    same = agent[1:] == agent[:-1]
    step_all = np.diff(frame)[same]
    if step_all.size:
        values, counts = np.unique(step_all, return_counts=True)
        step = int(values[np.argmax(counts)])
    else:
        step = 1
    new = np.ones(agent.shape[0], dtype=bool)
    new[1:] = ~same | (np.diff(frame) != step)
    return np.flatnonzero(new), step


def savgol_velocity(
    xy: np.ndarray,
    run_starts: np.ndarray,
    dt: float,
    window: int,
    polyorder: int,
) -> np.ndarray:
    """Velocity of packed tracks by Savitzky-Golay differentiation, run by run.

    Args:
        xy: `[R, 2]` m, positions of all runs, each run contiguous and evenly sampled.
        run_starts: `[K]` int, first row of each run (sorted, starting with 0).
        dt: s, sampling interval inside runs.
        window: samples, the Savitzky-Golay window (made odd; clipped to each run's length).
        polyorder: the fitted polynomial's order.

    Returns:
        `[R, 2]` m/s. Runs shorter than `polyorder + 2` samples use `np.gradient`; runs of one
        sample get zero velocity.
    """
    r = xy.shape[0]
    out = np.zeros((r, 2))
    if r == 0:
        return out
    bounds = np.append(run_starts, r)
    lengths = np.diff(bounds)
    window = max(1, int(window)) | 1
    for start, n in zip(bounds[:-1], lengths, strict=True):
        if n < 2:
            continue
        seg = xy[start : start + n]
        w = min(window, n if n % 2 else n - 1)
        if w > polyorder and w >= 3:
            out[start : start + n] = savgol_filter(
                seg, w, polyorder, deriv=1, delta=dt, axis=0, mode="interp"
            )
        else:
            out[start : start + n] = np.gradient(seg, dt, axis=0)
    return out


def _per_track_median(values: np.ndarray, agent: np.ndarray) -> np.ndarray:
    return pd.Series(values).groupby(agent).transform("median").to_numpy(dtype=np.float64)


def _held_heading(
    moving_heading: np.ndarray, moving: np.ndarray, track_start: np.ndarray
) -> np.ndarray:
    """Forward-fill `moving_heading` over rows where `moving` is False, per track; rows before a
    track's first moving row take that first moving value; tracks never moving get 0."""
    r = moving.shape[0]
    idx = np.where(moving, np.arange(r), -1)
    # per-track forward fill of the last moving row index: reset at each track start
    track_id = np.cumsum(track_start) - 1
    offset = np.flatnonzero(track_start)
    ffill = np.maximum.accumulate(np.where(idx >= 0, idx, -1))
    ffill = np.where(ffill >= offset[track_id], ffill, -1)
    # backward fill (next moving row) for the rows before the first moving row
    rev = np.where(moving, np.arange(r), r)[::-1]
    bfill = np.minimum.accumulate(rev)[::-1]
    ends = np.append(offset[1:], r)
    bfill = np.where(bfill < ends[track_id], bfill, -1)
    src = np.where(ffill >= 0, ffill, bfill)
    return np.where(src >= 0, moving_heading[np.clip(src, 0, max(r - 1, 0))], 0.0)


def read_citysim(
    path: str | Path,
    fps: float = CITYSIM_FPS,
    smoothing_window_s: float = 0.7,
    polyorder: int = 2,
    agent_types: tuple[str, ...] | None = None,
    moving_speed: float = 0.5,
    lanes: LaneMap | None = None,
) -> Recording:
    """Read a CitySim CSV (or .csv.gz) file into a `Recording` in metres and seconds.

    Args:
        path: the CSV file.
        fps: frames per second of `frameNum` (CitySim: 30).
        smoothing_window_s: s, Savitzky-Golay window for the velocity (21 frames at 30 fps).
        polyorder: Savitzky-Golay polynomial order.
        agent_types: keep only these types; CitySim tracks are all `"vehicle"`, so this either
            keeps everything (None or containing "vehicle") or nothing.
        moving_speed: m/s, below this the heading is not taken from the velocity.
        lanes: lane map to attach to the recording (None: none).

    Returns:
        A `Recording` named after the file: x, y `[R]` m, vx, vy `[R]` m/s, heading `[R]` rad,
        length, width `[R]` m (NaN without head/tail and box columns), lane_id `[R]` (-1 where
        unknown), agent_type "vehicle".

    Raises:
        FileNotFoundError: when the file does not exist.
        ValueError: naming the file, on an empty or header-only file, a missing required column,
            a non-numeric value (column, row, value), non-integer frame/car ids, or duplicated
            (frameNum, carId) rows.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: CitySim file not found")
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"{path}: fps must be > 0, got {fps!r}")
    if not (np.isfinite(smoothing_window_s) and smoothing_window_s > 0):
        raise ValueError(f"{path}: smoothing_window_s must be > 0, got {smoothing_window_s!r}")
    if polyorder < 1:
        raise ValueError(f"{path}: polyorder must be >= 1 (a derivative is taken), got {polyorder}")
    raw_header = _read_header(path)
    by_stripped = {c.strip(): c for c in raw_header}
    header = list(by_stripped)
    missing = [c for c in CITYSIM_REQUIRED if c not in header]
    if missing:
        raise ValueError(
            f"{path}: missing required column(s) {missing}; CitySim files need "
            f"{list(CITYSIM_REQUIRED)}"
        )
    has_ht = all(c in header for c in _HEAD_TAIL)
    has_box = all(c in header for c in _BOX)
    has_lane = _LANE in header
    wanted = list(CITYSIM_REQUIRED)
    wanted += list(_HEAD_TAIL) if has_ht else []
    wanted += list(_BOX) if has_box else []
    wanted += [_LANE] if has_lane else []
    df = _read_columns(path, [by_stripped[c] for c in wanted])
    df.columns = [str(c).strip() for c in df.columns]
    if len(df) == 0:
        raise ValueError(f"{path}: no data rows (header only)")

    frame = _integral(path, "frameNum", _numeric(path, df, "frameNum", True))
    car = _integral(path, "carId", _numeric(path, df, "carId", True))
    x = _numeric(path, df, "carCenterXft", True) * FEET_TO_M
    y = _numeric(path, df, "carCenterYft", True) * FEET_TO_M
    extra = {c: _numeric(path, df, c, False) * FEET_TO_M for c in wanted[4:] if c != _LANE}
    lane_raw = _numeric(path, df, _LANE, False) if has_lane else None
    del df

    order = np.lexsort((frame, car))
    frame, car, x, y = frame[order], car[order], x[order], y[order]
    extra = {k: v[order] for k, v in extra.items()}
    dup = (np.diff(frame) == 0) & (np.diff(car) == 0)
    if dup.any():
        i = int(np.flatnonzero(dup)[0])
        rows = sorted(int(order[j]) + 1 for j in (i, i + 1))
        raise ValueError(
            f"{path}: duplicated rows for (frameNum={frame[i]}, carId={car[i]}) at data rows "
            f"{rows}"
        )

    starts, step = _run_starts(car, frame)
    dt = step / fps
    window = max(3, round(smoothing_window_s / dt))
    xy = np.stack([x, y], axis=1)
    vel = savgol_velocity(xy, starts, dt, window, polyorder)
    vx, vy = vel[:, 0], vel[:, 1]

    track_start = np.ones(car.shape[0], dtype=bool)
    track_start[1:] = car[1:] != car[:-1]
    speed = np.hypot(vx, vy)
    moving = speed > moving_speed
    heading = _held_heading(np.arctan2(vy, vx), moving, track_start)

    length = np.full(car.shape[0], np.nan)
    width = np.full(car.shape[0], np.nan)
    axis = None
    if has_ht:
        hx = extra["headXft"] - extra["tailXft"]
        hy = extra["headYft"] - extra["tailYft"]
        length = np.hypot(hx, hy)
        ok = ~moving & np.isfinite(length) & (length > 0)
        heading = np.where(ok, np.arctan2(hy, hx), heading)
        axis = np.stack([hx, hy], axis=1)
    if has_box:
        c = np.stack(
            [np.stack([extra[f"boundingBox{i}Xft"], extra[f"boundingBox{i}Yft"]], axis=1)
             for i in range(1, 5)],
            axis=1,
        )  # [R, 4, 2] corners in order around the box
        side_a = c[:, 1] - c[:, 0]
        side_b = c[:, 2] - c[:, 1]
        len_a = np.hypot(side_a[:, 0], side_a[:, 1])
        len_b = np.hypot(side_b[:, 0], side_b[:, 1])
        if axis is not None:
            # width = the side more perpendicular to the head-tail axis
            with np.errstate(invalid="ignore", divide="ignore"):
                cos_a = np.abs(np.sum(side_a * axis, axis=1)) / (len_a * length)
                cos_b = np.abs(np.sum(side_b * axis, axis=1)) / (len_b * length)
            use_a = np.where(np.isfinite(cos_a) & np.isfinite(cos_b), cos_a <= cos_b,
                             len_a <= len_b)
            width = np.where(use_a, len_a, len_b)
        else:
            width = np.minimum(len_a, len_b)
            length = np.maximum(len_a, len_b)
    length = _per_track_median(length, car)
    width = _per_track_median(width, car)

    lane_id = None
    if lane_raw is not None:
        lane_raw = lane_raw[order]
        finite = np.isfinite(lane_raw)
        lane_id = np.where(finite, lane_raw, -1.0)
        lane_id = _integral(path, _LANE, lane_id)

    rec = Recording.from_columns(
        path.name, fps, frame, car, x, y, vx, vy, heading, length, width,
        np.full(car.shape[0], "vehicle"), lane_id, lanes=lanes,
    )
    if agent_types is not None and "vehicle" not in agent_types:
        return rec.select_types(tuple(agent_types))
    return rec
