"""Argoverse 2 motion-forecasting scenario reader: parquet tracks + JSON map -> `Recording`.

A scenario is a parquet file (one row per (track, timestep), 10 Hz, city frame in metres) with
a `log_map_archive_*.json` beside it. No Argoverse package is needed.

- Agent ids: AV2 `track_id` strings are mapped to int64 by their index in the sorted list of
  ALL track ids of the scenario (`av2_track_ids(path)[k]` is the string of agent `k`), so an id
  does not depend on `object_types`. The ego vehicle (`"AV"`, object_type "vehicle") is an agent
  like any other.
- Frames: `timestep` (fps = 10). Positions and headings are taken from the file; velocities
  are estimated causally from the positions by default (`estimator`, see `state_estimation`;
  `"dataset"` takes the file's `velocity_x/y`).
- Sizes: AV2 has none; `AV2_AGENT_SIZES` gives per-object-type defaults (length, width) m:
  vehicle 4.5 x 2.0, bus 12.0 x 2.6, motorcyclist 2.0 x 0.8, cyclist and riderless_bicycle
  1.8 x 0.6, pedestrian 0.5 x 0.5; other types NaN.
- Lanes: the map's `lane_segments` of the kept `lane_types` (default VEHICLE and BUS) as a
  `LaneMap` (ids = the segment ids as strings), successors restricted to kept lanes. Widths are
  the mean distance between the left and right lane boundaries when both are given (else the
  default width).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

from glk_env.data.recording import Recording
from glk_env.data.state_estimation import (
    CAUSAL_ORDER,
    CENTRED_ORDER,
    DEFAULT_ESTIMATOR,
    causal_poly_velocity,
    check_estimator,
    savgol_velocity,
)
from glk_env.geometry.lane_map import LaneMap

__all__ = [
    "AV2_AGENT_SIZES",
    "AV2_FPS",
    "AV2_REQUIRED",
    "av2_track_ids",
    "find_av2_map",
    "read_av2",
    "read_av2_map",
]

AV2_FPS = 10.0
AV2_REQUIRED = (
    "track_id", "object_type", "timestep", "position_x", "position_y", "heading",
    "velocity_x", "velocity_y",
)
AV2_AGENT_SIZES: dict[str, tuple[float, float]] = {
    "vehicle": (4.5, 2.0),
    "bus": (12.0, 2.6),
    "motorcyclist": (2.0, 0.8),
    "cyclist": (1.8, 0.6),
    "riderless_bicycle": (1.8, 0.6),
    "pedestrian": (0.5, 0.5),
}


def find_av2_map(scenario_path: str | Path) -> Path:
    """The `log_map_archive_*.json` beside a scenario file.

    With several candidates, the one whose name ends with the scenario's id (the part after
    `scenario_`) is taken. Raises FileNotFoundError when there is none or no unique match.
    """
    scenario_path = Path(scenario_path)
    found = sorted(scenario_path.parent.glob("log_map_archive_*.json"))
    if len(found) == 1:
        return found[0]
    stem = scenario_path.stem.removeprefix("scenario_")
    match = [p for p in found if p.stem.endswith(stem)]
    if len(match) == 1:
        return match[0]
    what = "no" if not found else f"{len(found)} ambiguous"
    raise FileNotFoundError(
        f"{scenario_path}: {what} log_map_archive_*.json beside the scenario; pass map_path "
        "(read_av2) or lanes (load_recording: a glk-lanes/1 file or 'from_tracks'; glk-bench "
        "--lanes PATH or --lanes from_tracks)"
    )


def _polyline(path: Path, lane_id: str, key: str, pts: object) -> np.ndarray:
    if not isinstance(pts, list) or not pts:
        raise ValueError(f"{path}: lane segment {lane_id} has no {key!r} list")
    try:
        return np.array([[float(p["x"]), float(p["y"])] for p in pts], dtype=np.float64)
    except (TypeError, KeyError, ValueError):
        raise ValueError(
            f"{path}: lane segment {lane_id} {key!r} must be a list of {{x, y, z}} points"
        ) from None


def _point_polyline_distance(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """`[P]` distance of `points [P, 2]` to the polyline `line [K, 2]`."""
    if line.shape[0] == 1:
        return np.hypot(*(points - line[0]).T)
    a, b = line[:-1], line[1:]
    ab = b - a
    den = np.maximum(np.sum(ab * ab, axis=1), 1e-12)
    t = np.clip(np.einsum("pkc,kc->pk", points[:, None, :] - a[None], ab) / den, 0.0, 1.0)
    foot = a[None] + t[..., None] * ab[None]
    return np.min(np.linalg.norm(points[:, None, :] - foot, axis=2), axis=1)


def read_av2_map(
    map_path: str | Path, lane_types: tuple[str, ...] = ("VEHICLE", "BUS")
) -> LaneMap:
    """The lane segments of an AV2 map JSON as a `LaneMap` (metres, city frame).

    Args:
        map_path: a `log_map_archive_*.json`.
        lane_types: AV2 `lane_type` values to keep.

    Raises:
        FileNotFoundError: when the file does not exist.
        ValueError: naming the file (and lane segment) on invalid JSON, a missing
            `lane_segments` object or a segment without a usable `centerline`.
    """
    path = Path(map_path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: AV2 map file not found")
    try:
        doc = json.loads(path.read_text(encoding="utf-8-sig"))  # a BOM is accepted, as in CSVs
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from None
    segments = doc.get("lane_segments") if isinstance(doc, dict) else None
    if not isinstance(segments, dict):
        raise ValueError(f"{path}: no 'lane_segments' object (is this an AV2 map?)")
    kept = {
        str(k): v for k, v in segments.items()
        if isinstance(v, dict) and v.get("lane_type") in lane_types
    }
    ids = sorted(kept, key=lambda s: (len(s), s))
    lines, widths, succ = [], [], {}
    for lane_id in ids:
        seg = kept[lane_id]
        line = _polyline(path, lane_id, "centerline", seg.get("centerline"))
        lines.append(line)
        width = None
        left, right = seg.get("left_lane_boundary"), seg.get("right_lane_boundary")
        if isinstance(left, list) and left and isinstance(right, list) and right:
            lb = _polyline(path, lane_id, "left_lane_boundary", left)
            rb = _polyline(path, lane_id, "right_lane_boundary", right)
            w = float(np.mean(_point_polyline_distance(line, lb)
                              + _point_polyline_distance(line, rb)))
            width = w if np.isfinite(w) and w > 0.5 else None
        widths.append(width)
        nexts = seg.get("successors") or []
        succ[lane_id] = [str(s) for s in nexts if str(s) in kept]
    try:
        return LaneMap.from_polylines(lines, ids=ids, widths=widths, successors=succ)
    except ValueError as exc:  # the map's own checks (successor gaps, ...): name the file
        raise ValueError(f"{path}: {exc}") from None


_WINDOW_S = 0.7


def _velocity(
    estimator: str, cols: dict[str, np.ndarray], agent: np.ndarray, frame: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """`[R]` vx, vy m/s (rows in file order) by `estimator`."""
    if estimator == "dataset":
        return cols["velocity_x"], cols["velocity_y"]
    order = np.lexsort((frame, agent))
    a, f = agent[order], frame[order]
    new = np.ones(a.shape[0], dtype=bool)
    new[1:] = (a[1:] != a[:-1]) | (np.diff(f) != 1)  # AV2 is sampled at every timestep
    starts = np.flatnonzero(new)
    xy = np.stack([cols["position_x"], cols["position_y"]], axis=1)[order]
    dt, window = 1.0 / AV2_FPS, round(_WINDOW_S * AV2_FPS)
    if estimator == "centred":
        vel = savgol_velocity(xy, starts, dt, window, CENTRED_ORDER)
    else:
        vel = causal_poly_velocity(xy, starts, dt, window, CAUSAL_ORDER)
    out = np.empty_like(vel)
    out[order] = vel
    return out[:, 0], out[:, 1]


def av2_track_ids(scenario_path: str | Path) -> tuple[str, ...]:
    """The scenario's track id strings, sorted: agent id `k` of `read_av2` is entry `k`."""
    path = Path(scenario_path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: AV2 scenario file not found")
    col = pd.read_parquet(path, columns=["track_id"])["track_id"]
    return tuple(np.unique(col.astype(str).to_numpy()).tolist())


def _read_table(path: Path) -> pd.DataFrame:
    """The scenario's `AV2_REQUIRED` columns; ValueError naming the file on an unreadable
    parquet, a missing column, no rows, or a null track id / object type (with its row)."""
    try:
        names = pq.read_schema(path).names
    except Exception as exc:  # any pyarrow failure means "not a parquet file"
        raise ValueError(f"{path}: not a readable parquet file ({exc})") from None
    missing = [c for c in AV2_REQUIRED if c not in names]
    if missing:
        raise ValueError(f"{path}: missing required column(s) {missing}")
    df = pd.read_parquet(path, columns=list(AV2_REQUIRED))
    if len(df) == 0:
        raise ValueError(f"{path}: no rows")
    for name in ("track_id", "object_type"):
        null = df[name].isna().to_numpy()
        if null.any():
            i = int(np.flatnonzero(null)[0])
            raise ValueError(f"{path}: column {name!r} has a missing (null) value at row {i} "
                             f"({int(null.sum())} rows in all)")
    return df


def _numeric_columns(
    path: Path, df: pd.DataFrame, track: np.ndarray
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """`(frame [R] int64, {column: [R] float64})` of the numeric columns; ValueError naming the
    file, column, row, value (and track) on a missing/non-numeric value, or a timestep that is
    not an integer within the 64-bit range."""

    def num(name: str) -> np.ndarray:
        values = pd.to_numeric(df[name], errors="coerce").to_numpy(dtype=np.float64)
        bad = ~np.isfinite(values)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"{path}: column {name!r} has a missing/non-numeric value {df[name].iloc[i]!r} "
                f"at row {i} (track {track[i]})"
            )
        return values

    timestep = num("timestep")
    if np.any(timestep != np.rint(timestep)):
        raise ValueError(f"{path}: column 'timestep' must hold integers")
    if np.any(np.abs(timestep) >= 2.0**62):
        i = int(np.flatnonzero(np.abs(timestep) >= 2.0**62)[0])
        raise ValueError(f"{path}: column 'timestep' has {timestep[i]!r} at row {i}, beyond "
                         "the 64-bit integer range")
    cols = {c: num(c) for c in AV2_REQUIRED[3:]}
    return timestep.astype(np.int64), cols


def _kept_rows(path: Path, obj: np.ndarray, object_types: tuple[str, ...] | None) -> np.ndarray:
    """`[R]` bool, the rows of `object_types` (None: all); ValueError when there is none."""
    keep = np.ones(obj.shape[0], dtype=bool) if object_types is None else np.isin(
        obj, np.asarray(object_types, dtype=str))
    if not keep.any():
        raise ValueError(
            f"{path}: no agent of the kept object types {list(object_types or [])} (the "
            f"scenario has {sorted(set(obj.tolist()))}); nothing to evaluate"
        )
    return keep


def _check_unique_steps(
    path: Path, uniq: np.ndarray, agent: np.ndarray, frame: np.ndarray
) -> None:
    """ValueError naming the track and timestep of the first duplicated (track, timestep)."""
    f0 = int(frame.min())
    key = agent.astype(np.int64) * (1 << 32) + (frame - f0)
    if np.unique(key).shape[0] != key.shape[0]:
        srt = np.sort(key)
        k = int(srt[np.flatnonzero(np.diff(srt) == 0)[0]])
        raise ValueError(
            f"{path}: duplicated rows for track {uniq[k >> 32]!r} at timestep "
            f"{(k & 0xFFFFFFFF) + f0}"
        )


def read_av2(
    scenario_path: str | Path,
    map_path: str | Path | None = None,
    object_types: tuple[str, ...] | None = ("vehicle",),
    lane_types: tuple[str, ...] = ("VEHICLE", "BUS"),
    with_map: bool = True,
    estimator: str = DEFAULT_ESTIMATOR,
) -> Recording:
    """Read an AV2 scenario parquet (and its map) into a `Recording`.

    Args:
        scenario_path: `scenario_*.parquet`.
        map_path: the map JSON; default the `log_map_archive_*.json` beside the scenario.
        object_types: AV2 `object_type` values to keep (None keeps all).
        lane_types: AV2 `lane_type` values kept in the lane map.
        with_map: False skips the map (`Recording.lanes` is None).
        estimator: the velocity (`state_estimation`): "causal" (default; from the positions,
            a linear fit over the last 0.7 s), "centred" (centred Savitzky-Golay,
            looks ahead) or "dataset" (the file's `velocity_x/y`). The heading is the file's
            per-frame box heading in every case.

    Returns:
        A `Recording` at 10 fps: frame = timestep, agent = index into `av2_track_ids`,
        x, y `[R]` m, vx, vy `[R]` m/s, heading `[R]` rad, sizes from `AV2_AGENT_SIZES`,
        agent_type = AV2 object_type, lane_id -1.

    Raises:
        FileNotFoundError: when the scenario or map file is missing.
        ValueError: naming the file, on an unreadable parquet, missing columns (named),
            non-numeric or non-finite values, null track ids or object types, no agent of
            `object_types`, or duplicated (track, timestep) rows.
    """
    path = Path(scenario_path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: AV2 scenario file not found")
    check_estimator(estimator, where=f"{path}: ")
    df = _read_table(path)
    track = df["track_id"].astype(str).to_numpy()
    uniq, agent = np.unique(track, return_inverse=True)
    obj = df["object_type"].astype(str).to_numpy()
    frame, cols = _numeric_columns(path, df, track)
    keep = _kept_rows(path, obj, object_types)
    types, type_index = np.unique(obj, return_inverse=True)
    sizes = np.array([AV2_AGENT_SIZES.get(t, (np.nan, np.nan)) for t in types]).reshape(-1, 2)
    lanes = None
    if with_map:
        lanes = read_av2_map(map_path if map_path is not None else find_av2_map(path),
                             lane_types=lane_types)
    _check_unique_steps(path, uniq, agent, frame)
    vx, vy = _velocity(estimator, cols, agent, frame)
    return Recording.from_columns(
        path.name, AV2_FPS, frame[keep], agent[keep].astype(np.int64),
        cols["position_x"][keep], cols["position_y"][keep],
        vx[keep], vy[keep], cols["heading"][keep],
        sizes[type_index, 0][keep], sizes[type_index, 1][keep], obj[keep], None, lanes=lanes,
        provenance={"fps_source": "AV2: 10 Hz by definition", "estimator": estimator},
    )
