"""The `glk-lanes/1` lane file: lane centre lines as JSON, read into / written from a `LaneMap`.

Format::

    {"format": "glk-lanes/1",
     "units": "m",
     "lanes": [{"id": "a1", "centerline": [[x, y], ...], "successors": ["a2"], "width": 3.5},
               ...]}

- `id` (string, or an integer that is read as its string) and `centerline` (a list of at least
  one `[x, y]` pair of finite numbers, in driving direction) are required per lane.
- `successors` (list of lane ids of this file) and `width` (> 0) are optional; a lane without
  width gets `DEFAULT_LANE_WIDTH`. A successor must start within 10 m of the lane's last
  vertex (`LaneMap.from_polylines`' `max_successor_gap_m`), and a lane may be its own successor
  only when it is closed (last vertex within 1 m of the first).
- Any other key, per lane (e.g. `"zone"`) or at the top level (e.g. `"source"`), is ignored by
  the reader and may be written with `write_lanes(..., extra=..., lane_extra=...)`.
- `units` is optional and defaults to `"m"`; `"ft"` is accepted too and converted to metres
  (x 0.3048, centre lines and widths) so that CitySim-derived files may stay in feet. Any other
  unit is refused.

Every malformed file raises `ValueError` naming the file and, where it applies, the lane
(index and id).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from glk_env.geometry.lane_map import LaneMap

__all__ = ["LANES_FORMAT", "read_lanes", "write_lanes"]

LANES_FORMAT = "glk-lanes/1"
_UNITS = {"m": 1.0, "ft": 0.3048}


def _is_number(value: Any) -> bool:
    return (
        isinstance(value, (int, float))
        and not isinstance(value, bool)
        and math.isfinite(float(value))
    )


def _document(path: Path) -> tuple[list[Any], float]:
    """`(lanes list, metres per unit)` of the file's top level; ValueError naming the file on
    invalid JSON, a wrong `format`, unknown `units` or `lanes` not a list."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8-sig"))  # a BOM is accepted, as in CSVs
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: top level must be a JSON object, got {type(doc).__name__}")
    fmt = doc.get("format")
    if fmt != LANES_FORMAT:
        raise ValueError(f"{path}: 'format' must be {LANES_FORMAT!r}, got {fmt!r}")
    units = doc.get("units", "m")
    if units not in _UNITS:
        raise ValueError(f"{path}: 'units' must be one of {sorted(_UNITS)}, got {units!r}")
    lanes = doc.get("lanes")
    if not isinstance(lanes, list):
        raise ValueError(f"{path}: 'lanes' must be a list, got {type(lanes).__name__}")
    return lanes, _UNITS[units]


def _lane(path: Path, k: int, lane: Any) -> tuple[str, list[Any], Any, list[Any]]:
    """`(id, centerline, width or None, successors)` of lane `k`, checked; ValueError naming
    the file and the lane (index, id)."""
    where = f"{path}: lane {k}"
    if not isinstance(lane, dict):
        raise ValueError(f"{where} must be an object, got {type(lane).__name__}")
    lane_id = lane.get("id")
    if isinstance(lane_id, bool) or not isinstance(lane_id, (str, int)) or lane_id == "":
        raise ValueError(f"{where} has no valid 'id' (got {lane_id!r})")
    lane_id = str(lane_id)
    where = f"{path}: lane {k} (id {lane_id!r})"
    if "centerline" not in lane:
        raise ValueError(f"{where} has no 'centerline'")
    line = lane["centerline"]
    if (
        not isinstance(line, list)
        or len(line) == 0
        or not all(
            isinstance(p, list) and len(p) == 2 and all(_is_number(c) for c in p)
            for p in line
        )
    ):
        raise ValueError(
            f"{where}: 'centerline' must be a non-empty list of [x, y] finite numbers"
        )
    width = lane.get("width")
    if width is not None and not (_is_number(width) and float(width) > 0):
        raise ValueError(f"{where}: 'width' must be a number > 0, got {width!r}")
    nexts = lane.get("successors", [])
    if not isinstance(nexts, list) or not all(
        isinstance(s, (str, int)) and not isinstance(s, bool) for s in nexts
    ):
        raise ValueError(f"{where}: 'successors' must be a list of lane ids, got {nexts!r}")
    return lane_id, line, width, nexts


def _check_ids(path: Path, ids: list[str], succ_raw: list[list[str]]) -> None:
    """ValueError naming the lane of a duplicated id or of a successor naming no lane."""
    seen: dict[str, int] = {}
    for k, lane_id in enumerate(ids):
        if lane_id in seen:
            raise ValueError(
                f"{path}: lane {k} (id {lane_id!r}) duplicates the id of lane {seen[lane_id]}"
            )
        seen[lane_id] = k
    for k, nexts in enumerate(succ_raw):
        for s in nexts:
            if s not in seen:
                raise ValueError(
                    f"{path}: lane {k} (id {ids[k]!r}) has unknown successor {s!r}"
                )


def read_lanes(path: str | Path) -> LaneMap:
    """Read a `glk-lanes/1` file into a `LaneMap` (metres).

    Args:
        path: the JSON file.

    Returns:
        The lane map, lanes in file order, successors resolved to lane indices.

    Raises:
        FileNotFoundError: when `path` does not exist.
        ValueError: naming the file (and lane index/id) on invalid JSON, a wrong or missing
            `format`, unknown `units`, `lanes` not a list, a lane without `id` or `centerline`,
            a centre line that is not `[[x, y], ...]` of finite numbers, a bad width, duplicated
            ids or successors naming no lane of the file.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: lanes file not found")
    lanes, scale = _document(path)
    ids: list[str] = []
    lines: list[np.ndarray] = []
    widths: list[float | None] = []
    succ_raw: list[list[str]] = []
    for k, lane in enumerate(lanes):
        lane_id, line, width, nexts = _lane(path, k, lane)
        ids.append(lane_id)
        lines.append(np.asarray(line, dtype=np.float64) * scale)
        widths.append(None if width is None else float(width) * scale)
        succ_raw.append([str(s) for s in nexts])
    _check_ids(path, ids, succ_raw)
    try:
        return LaneMap.from_polylines(lines, ids=ids, widths=widths, successors=succ_raw)
    except ValueError as exc:  # the map's own checks (successor gaps, ...): name the file
        raise ValueError(f"{path}: {exc}") from None


def write_lanes(
    lane_map: LaneMap,
    path: str | Path,
    extra: Mapping[str, Any] | None = None,
    lane_extra: Mapping[str, Mapping[str, Any]] | None = None,
) -> Path:
    """Write a `LaneMap` as a `glk-lanes/1` file (metres), readable by `read_lanes`.

    Args:
        lane_map: the lanes; each lane is written with id, centre line `[K, 2]` m (as stored,
            i.e. without repeated vertices), width m and successor ids.
        path: the output file (parent folders must exist).
        extra: additional top-level keys (e.g. `{"source": "synthetic"}`); they may not
            override `format`, `units` or `lanes`.
        lane_extra: per lane id, additional keys for that lane (e.g. `{"a1": {"zone": 3}}`);
            they may not override `id`, `centerline`, `successors` or `width`.

    Returns:
        The path written.

    Raises:
        ValueError: on reserved keys in `extra` / `lane_extra` or a `lane_extra` id that is not
            a lane of the map.
    """
    path = Path(path)
    reserved_top = {"format", "units", "lanes"}
    reserved_lane = {"id", "centerline", "successors", "width"}
    extra = dict(extra or {})
    clash = reserved_top & set(extra)
    if clash:
        raise ValueError(f"write_lanes({path}): extra may not set reserved keys {sorted(clash)}")
    lane_extra = dict(lane_extra or {})
    unknown = set(map(str, lane_extra)) - set(lane_map.ids)
    if unknown:
        raise ValueError(f"write_lanes({path}): lane_extra names unknown lanes {sorted(unknown)}")
    lanes = []
    for k, lane_id in enumerate(lane_map.ids):
        more = dict(lane_extra.get(lane_id, {}))
        clash = reserved_lane & set(more)
        if clash:
            raise ValueError(
                f"write_lanes({path}): lane_extra[{lane_id!r}] sets reserved keys {sorted(clash)}"
            )
        lanes.append(
            {
                "id": lane_id,
                "centerline": lane_map.centerline(k).tolist(),
                "successors": [lane_map.ids[j] for j in lane_map.successors[k]],
                "width": float(lane_map.widths[k]),
                **more,
            }
        )
    doc = {"format": LANES_FORMAT, "units": "m", **extra, "lanes": lanes}
    path.write_text(json.dumps(doc, indent=1), encoding="utf-8")
    return path
