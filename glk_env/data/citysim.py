"""CitySim CSV reader: drone-recorded vehicle tracks -> `Recording` (SI units).

CitySim files (one per site and recording, hundreds of MB) have one row per (frame, car) with
pixel and feet coordinates. The reader needs only `frameNum`, `carId`, `carCenterXft`,
`carCenterYft`; it uses, when present:

- `headXft, headYft, tailXft, tailYft`: vehicle length (head-tail distance) and the heading of a
  vehicle that has not moved yet;
- `boundingBox1Xft .. boundingBox4Yft`: vehicle width, the side of the box perpendicular to the
  head-tail axis (without head/tail: the shorter side is the width, the longer the length);
- `laneId`: the lane zone of the car centre, stored as `Recording.lane_id` (-1 where empty);
- `speed` (mph): the frame rate (see below) and, with `course` (degrees from the x axis towards
  the y axis), the `"dataset"` state estimator;
- a time column (`frame_rate.TIME_COLUMNS`, e.g. `timestamp`): the frame rate.

Header names are compared after stripping whitespace; two names equal after stripping
(`carCenterXft` and `carCenterXft `) are refused when the reader needs that column.

Units and frame: feet -> metres (x 0.3048); time = frameNum / fps. CitySim files state no frame
rate: with `fps=None` it is taken from a time column, else from the `speed` column against the
positions, else 30 is assumed with a warning (`frame_rate.resolve_fps`; a given fps the data
contradicts is warned about). The CitySim feet frame is used as is (no axis flip); headings are
`atan2(dy, dx)` in that frame.

State estimates (`state_estimation`): per track and per contiguous run of frames (a gap in
`frameNum` starts a new run), the velocity is estimated from the raw positions by `estimator`:
`"causal"` (default; a one-sided local linear fit over the last `smoothing_window_s`: nothing
after a row influences it), `"centred"` (the old centred Savitzky-Golay
filter, which looks ahead) or `"dataset"` (the file's `speed`/`course`). Positions themselves
are kept as recorded (they are the ground truth of the benchmarks).

Heading: the velocity direction where speed > `moving_speed` (0.5 m/s); otherwise the last
moving value of the track held forward; before a track first moves, the direction of the slow
velocity estimate. The head-tail direction, when those columns are present, replaces the
velocity's where the car is slow and in a run's first window (a velocity from a few noisy
frames points anywhere).

Sizes are per-track running medians of the per-frame values seen so far (the box is
re-detected every frame; a median over the whole track would look ahead).
"""

from __future__ import annotations

import re
import zlib
from pathlib import Path

import numpy as np
import pandas as pd

from glk_env.data.frame_rate import (
    TIME_COLUMNS,
    FrameRate,
    fps_from_speed,
    fps_from_time,
    resolve_fps,
)
from glk_env.data.recording import Recording
from glk_env.data.state_estimation import (
    CAUSAL_ORDER,
    CENTRED_ORDER,
    DEFAULT_ESTIMATOR,
    causal_heading,
    causal_median,
    causal_poly_velocity,
    check_estimator,
    savgol_velocity,
)
from glk_env.geometry.lane_map import LaneMap

__all__ = [
    "CITYSIM_FPS",
    "CITYSIM_REQUIRED",
    "FEET_TO_M",
    "read_citysim",
]

FEET_TO_M = 0.3048
CITYSIM_FPS = 30.0
CITYSIM_REQUIRED = ("frameNum", "carId", "carCenterXft", "carCenterYft")
_HEAD_TAIL = ("headXft", "headYft", "tailXft", "tailYft")
_BOX = tuple(f"boundingBox{i}{c}ft" for i in range(1, 5) for c in "XY")
_LANE = "laneId"
_SPEED, _COURSE = "speed", "course"
MPH_TO_MPS = 0.44704
_INT64_LIMIT = 2.0**63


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
            f"{path}: column {name!r} must hold integers, got {float(values[i])!r} at data row "
            f"{i + 1}"
        )
    big = np.abs(values) >= _INT64_LIMIT  # the int64 cast would wrap around
    if big.any():
        i = int(np.flatnonzero(big)[0])
        raise ValueError(
            f"{path}: column {name!r} has {float(values[i])!r} at data row {i + 1} (line {i + 2}), "
            "beyond the 64-bit integer range"
        )
    return values.astype(np.int64)


def _header_map(path: Path, raw_header: list[str], needed: tuple[str, ...]) -> dict[str, str]:
    """Stripped name -> raw name; ValueError naming the raw names when two of them strip to a
    name in `needed` (which of them is meant cannot be told)."""
    by_stripped: dict[str, list[str]] = {}
    for c in raw_header:
        by_stripped.setdefault(c.strip(), []).append(c)
    for name, raws in by_stripped.items():
        if len(raws) > 1 and name in needed:
            raise ValueError(
                f"{path}: ambiguous header: columns {raws} are all {name!r} after stripping "
                "whitespace; rename or drop all but one"
            )
    return {k: v[0] for k, v in by_stripped.items()}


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


def _time_column(header: list[str]) -> str | None:
    return next((c for c in header if c.lower() in TIME_COLUMNS), None)


def _wanted(header: list[str]) -> list[str]:
    """The columns to read, the required ones first."""
    wanted = list(CITYSIM_REQUIRED)
    wanted += list(_HEAD_TAIL) if all(c in header for c in _HEAD_TAIL) else []
    wanted += list(_BOX) if all(c in header for c in _BOX) else []
    wanted += [c for c in (_LANE, _SPEED, _COURSE) if c in header]
    time_col = _time_column(header)
    return wanted + ([time_col] if time_col else [])


def _read_sorted(path: Path) -> dict[str, np.ndarray]:
    """Every used column as float64 (feet columns in metres, speed in m/s), rows sorted by
    (carId, frameNum); "frameNum"/"carId" as int64. ValueError naming the file on any problem."""
    raw_header = _read_header(path)
    every = (*CITYSIM_REQUIRED, *_HEAD_TAIL, *_BOX, _LANE, _SPEED, _COURSE, *TIME_COLUMNS)
    by_stripped = _header_map(path, raw_header, every)
    header = list(by_stripped)
    missing = [c for c in CITYSIM_REQUIRED if c not in header]
    if missing:
        raise ValueError(
            f"{path}: missing required column(s) {missing}; CitySim files need "
            f"{list(CITYSIM_REQUIRED)}"
        )
    wanted = _wanted(header)
    df = _read_columns(path, [by_stripped[c] for c in wanted])
    df.columns = [str(c).strip() for c in df.columns]
    if len(df) == 0:
        raise ValueError(f"{path}: no data rows (header only)")
    cols: dict[str, np.ndarray] = {
        "frameNum": _integral(path, "frameNum", _numeric(path, df, "frameNum", True)),
        "carId": _integral(path, "carId", _numeric(path, df, "carId", True)),
    }
    for c in wanted[2:]:
        values = _numeric(path, df, c, c in CITYSIM_REQUIRED)
        cols[c] = values * (FEET_TO_M if c.endswith("ft") else
                            MPH_TO_MPS if c == _SPEED else 1.0)
    del df
    order = np.lexsort((cols["frameNum"], cols["carId"]))
    cols = {k: v[order] for k, v in cols.items()}
    frame, car = cols["frameNum"], cols["carId"]
    dup = (np.diff(frame) == 0) & (np.diff(car) == 0)
    if dup.any():
        i = int(np.flatnonzero(dup)[0])
        rows = sorted(int(order[j]) + 1 for j in (i, i + 1))
        raise ValueError(
            f"{path}: duplicated rows for (frameNum={frame[i]}, carId={car[i]}) at data rows "
            f"{rows}"
        )
    return cols


def _frame_rate(path: Path, cols: dict[str, np.ndarray], fps: float | None) -> FrameRate:
    car, frame = cols["carId"], cols["frameNum"]
    time_col = next((c for c in cols if c.lower() in TIME_COLUMNS), None)
    from_time = None
    if time_col is not None:
        seconds = cols[time_col] * TIME_COLUMNS[time_col.lower()]
        from_time = (time_col, fps_from_time(car, frame, seconds))
    from_speed = float("nan")
    if _SPEED in cols:
        from_speed = fps_from_speed(car, frame, cols["carCenterXft"], cols["carCenterYft"],
                                    cols[_SPEED])
    return resolve_fps(str(path), fps, from_time, from_speed, CITYSIM_FPS)


def _velocity(
    path: Path, cols: dict[str, np.ndarray], estimator: str, dt: float, window: int,
    polyorder: int, starts: np.ndarray,
) -> np.ndarray:
    """`[R, 2]` m/s by `estimator` (see `state_estimation`)."""
    if estimator == "dataset":
        check_estimator(estimator, _SPEED in cols and _COURSE in cols, f"{path}: ")
        speed = np.nan_to_num(cols[_SPEED])
        course = np.radians(np.nan_to_num(cols[_COURSE]))
        return np.stack([speed * np.cos(course), speed * np.sin(course)], axis=1)
    xy = np.stack([cols["carCenterXft"], cols["carCenterYft"]], axis=1)
    if estimator == "centred":
        return savgol_velocity(xy, starts, dt, window | 1, polyorder)
    return causal_poly_velocity(xy, starts, dt, window, polyorder)


def _sizes(
    cols: dict[str, np.ndarray], track_start: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(length, width `[R]` m as running medians, head-tail axis `[R, 2]` or None)."""
    r = track_start.shape[0]
    length, width, axis = np.full(r, np.nan), np.full(r, np.nan), None
    if _HEAD_TAIL[0] in cols:
        axis = np.stack([cols["headXft"] - cols["tailXft"], cols["headYft"] - cols["tailYft"]],
                        axis=1)
        length = np.hypot(axis[:, 0], axis[:, 1])
    if _BOX[0] in cols:
        c = np.stack(
            [np.stack([cols[f"boundingBox{i}Xft"], cols[f"boundingBox{i}Yft"]], axis=1)
             for i in range(1, 5)],
            axis=1,
        )  # [R, 4, 2] corners in order around the box
        side_a, side_b = c[:, 1] - c[:, 0], c[:, 2] - c[:, 1]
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
    return causal_median(length, track_start), causal_median(width, track_start), axis


def _check_options(
    path: Path, fps: float | None, smoothing_window_s: float, estimator: str,
    polyorder: int | None,
) -> int:
    """The reader's options checked (ValueError naming the file and the option); returns the
    polynomial order (None: the estimator's own)."""
    if fps is not None and not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"{path}: fps must be > 0, got {fps!r}")
    if not (np.isfinite(smoothing_window_s) and smoothing_window_s > 0):
        raise ValueError(f"{path}: smoothing_window_s must be > 0, got {smoothing_window_s!r}")
    check_estimator(estimator, where=f"{path}: ")
    if polyorder is None:
        polyorder = CENTRED_ORDER if estimator == "centred" else CAUSAL_ORDER
    if polyorder < 1:
        raise ValueError(f"{path}: polyorder must be >= 1 (a derivative is taken), got {polyorder}")
    return polyorder


def _heading(
    cols: dict[str, np.ndarray], vx: np.ndarray, vy: np.ndarray, estimator: str,
    moving_speed: float, track_start: np.ndarray, starts: np.ndarray, window: int,
    axis: np.ndarray | None,
) -> np.ndarray:
    """`[R]` rad: the file's course ("dataset"), else the velocity's direction while moving
    faster than `moving_speed` m/s, held (`causal_heading`) or taken from the car's own
    head-tail axis (`axis [R, 2]`, this frame) when slow or before a full velocity window."""
    r = vx.shape[0]
    moving = np.hypot(vx, vy) > moving_speed
    fallback = np.arctan2(vy, vx)
    axis_ok = np.zeros(r, dtype=bool)
    if axis is not None:  # a slow car's own head-tail axis, measured in this very frame
        axis_ok = np.isfinite(axis).all(axis=1) & (np.hypot(axis[:, 0], axis[:, 1]) > 0)
        fallback = np.where(axis_ok, np.arctan2(axis[:, 1], axis[:, 0]), fallback)
    if estimator == "dataset":
        return np.radians(np.nan_to_num(cols[_COURSE]))
    heading = causal_heading(np.arctan2(vy, vx), moving, track_start, fallback)
    # the head-tail axis also where the velocity rests on less than a full window yet
    lengths = np.diff(np.append(starts, r))
    unsettled = np.arange(r) - np.repeat(starts, lengths) < window - 1
    return np.where((~moving | unsettled) & axis_ok, fallback, heading)


def read_citysim(
    path: str | Path,
    fps: float | None = None,
    smoothing_window_s: float = 0.7,
    polyorder: int | None = None,
    agent_types: tuple[str, ...] | None = None,
    moving_speed: float = 0.5,
    lanes: LaneMap | None = None,
    estimator: str = DEFAULT_ESTIMATOR,
) -> Recording:
    """Read a CitySim CSV (or .csv.gz) file into a `Recording` in metres and seconds.

    Args:
        path: the CSV file.
        fps: frames per second of `frameNum`; None: from the file's time or speed column,
            else 30 (CitySim's) with a warning. A given fps the data contradicts is warned about.
        smoothing_window_s: s, window of the velocity estimate (21 frames at 30 fps).
        polyorder: order of the local polynomial fitted to the positions; None: 1 for
            "causal" (`state_estimation.CAUSAL_ORDER`), 2 for "centred" (as before).
        agent_types: keep only these types; CitySim tracks are all `"vehicle"`, so this either
            keeps everything (None or containing "vehicle") or nothing.
        moving_speed: m/s, below this the heading is not taken from the velocity.
        lanes: lane map to attach to the recording (None: none).
        estimator: "causal" (default), "centred" or "dataset" (`state_estimation`).

    Returns:
        A `Recording` named after the file: x, y `[R]` m, vx, vy `[R]` m/s, heading `[R]` rad,
        length, width `[R]` m (NaN without head/tail and box columns), lane_id `[R]` (-1 where
        unknown), agent_type "vehicle"; `provenance` holds "fps_source", "fps_from_data",
        "estimator".

    Raises:
        FileNotFoundError: when the file does not exist.
        ValueError: naming the file, on an empty or header-only file, a missing required column,
            ambiguous headers, a non-numeric value (column, row, value), non-integer or
            out-of-range frame/car ids, duplicated (frameNum, carId) rows, or "dataset" without
            `speed` and `course` columns.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: CitySim file not found")
    polyorder = _check_options(path, fps, smoothing_window_s, estimator, polyorder)
    cols = _read_sorted(path)
    rate = _frame_rate(path, cols, fps)
    frame, car = cols["frameNum"], cols["carId"]
    starts, step = _run_starts(car, frame)
    dt = step / rate.fps
    window = max(3, round(smoothing_window_s / dt))
    vel = _velocity(path, cols, estimator, dt, window, polyorder, starts)
    vx, vy = vel[:, 0], vel[:, 1]

    track_start = np.ones(car.shape[0], dtype=bool)
    track_start[1:] = car[1:] != car[:-1]
    length, width, axis = _sizes(cols, track_start)
    heading = _heading(cols, vx, vy, estimator, moving_speed, track_start, starts, window, axis)
    lane_id = None
    if _LANE in cols:
        lane_raw = cols[_LANE]
        lane_id = _integral(path, _LANE, np.where(np.isfinite(lane_raw), lane_raw, -1.0))

    provenance = {"fps_source": rate.source, "fps_from_data": rate.from_data,
                  "fps_data_source": rate.data_source, "fps_raw_estimate": rate.raw,
                  "estimator": estimator}
    rec = Recording.from_columns(
        path.name, rate.fps, frame, car, cols["carCenterXft"], cols["carCenterYft"], vx, vy,
        heading, length, width, np.full(car.shape[0], "vehicle"), lane_id, lanes=lanes,
        provenance=provenance,
    )
    if agent_types is not None and "vehicle" not in agent_types:
        return rec.select_types(tuple(agent_types))
    return rec
