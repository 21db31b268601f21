"""`load_recording`: one entry point for every recording file the package reads.

- `.csv` / `.csv.gz`: a CitySim(-format) CSV (`read_citysim`), 30 fps unless `fps` is given.
- `.parquet`: an Argoverse 2 scenario (`read_av2`) with the `log_map_archive_*.json` beside it.

Lanes, in this order:

1. `lanes` given: a `LaneMap`, or the path of a `glk-lanes/1` file;
   `lanes="from_tracks"` forces centre lines derived from the tracks (`lanes_from_tracks`).
2. The recording's own map (AV2).
3. For a CSV, a `glk-lanes/1` file beside it with the same stem: `x.csv[.gz]` -> `x.lanes.json`
   (how the synthetic default ships).
4. Otherwise centre lines derived from the tracks (`lanes_from_tracks` with its defaults);
   `Recording.lanes` is None when no path has enough tracks.
"""

from __future__ import annotations

import warnings
from pathlib import Path

from glk_env.data.av2 import AV2_FPS, read_av2
from glk_env.data.citysim import CITYSIM_FPS, read_citysim
from glk_env.data.lanes_from_tracks import lanes_from_tracks
from glk_env.data.lanes_json import read_lanes
from glk_env.data.recording import Recording
from glk_env.geometry.lane_map import LaneMap

__all__ = ["FROM_TRACKS", "RECORDING_SUFFIXES", "lanes_sidecar", "load_recording",
           "recording_files", "with_lanes"]

FROM_TRACKS = "from_tracks"
RECORDING_SUFFIXES = (".csv", ".csv.gz", ".parquet")
"""File names `load_recording` reads (case-insensitive)."""


def _is_recording(path: Path) -> bool:
    return path.is_file() and path.name.lower().endswith(RECORDING_SUFFIXES)


def recording_files(path: str | Path) -> list[Path]:
    """The recording files a `--recording` argument stands for, without reading them.

    A file stands for itself. A directory stands for the recording files in it and in each
    folder directly below it, sorted by path: Argoverse 2 kept as one folder per scenario
    (`<dir>/<id>/scenario_<id>.parquet` beside `log_map_archive_<id>.json`), or a folder of
    CSVs such as `glk-synth --count N` writes.

    Raises:
        FileNotFoundError: when `path` does not exist.
        ValueError: when a directory holds no recording file (naming it).
    """
    path = Path(path)
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: recording file not found")
    found = [p for p in path.iterdir() if _is_recording(p)]
    for sub in path.iterdir():
        if sub.is_dir():
            found += [p for p in sub.iterdir() if _is_recording(p)]
    if not found:
        raise ValueError(f"{path}: no recording file ({', '.join(RECORDING_SUFFIXES)}) in the "
                         "folder or the folders directly below it")
    return sorted(found)


def lanes_sidecar(path: str | Path) -> Path:
    """The `glk-lanes/1` file that goes with a CSV: `x.csv` or `x.csv.gz` -> `x.lanes.json`."""
    path = Path(path)
    name = path.name
    for suffix in (".csv.gz", ".csv"):
        if name.lower().endswith(suffix):
            name = name[: -len(suffix)]
            break
    return path.with_name(name + ".lanes.json")


def with_lanes(recording: Recording, lanes: LaneMap | None) -> Recording:
    """The same rows with another lane map (a new `Recording`)."""
    r = recording
    return Recording.from_columns(
        r.name, r.fps, r.frame, r.agent, r.x, r.y, r.vx, r.vy, r.heading, r.length, r.width,
        r.agent_type, r.lane_id, lanes=lanes,
    )


def load_recording(
    path: str | Path,
    fps: float | None = None,
    lanes: LaneMap | str | Path | None = None,
    agent_types: tuple[str, ...] | None = None,
) -> Recording:
    """Read a recording file and attach its lanes (see the module docstring for the rules).

    Args:
        path: `.csv`, `.csv.gz` (CitySim format) or `.parquet` (AV2 scenario).
        fps: frames per second of a CSV (default 30); for AV2 only None or 10 is accepted.
        lanes: a `LaneMap`, a `glk-lanes/1` path, `"from_tracks"`, or None (automatic).
        agent_types: keep only these agent types; None keeps the reader's default (all
            CitySim vehicles; AV2 "vehicle").

    Raises:
        FileNotFoundError: when the recording (or a named lanes file) does not exist.
        ValueError: on an unknown file type (naming the path and the accepted suffixes), an
            fps given for AV2 other than 10, or any reader error.
    """
    path = Path(path)
    low = path.name.lower()
    given: LaneMap | None = None
    derive = isinstance(lanes, str) and lanes == FROM_TRACKS
    if isinstance(lanes, LaneMap):
        given = lanes
    elif lanes is not None and not derive:
        given = read_lanes(lanes)

    if low.endswith(".csv") or low.endswith(".csv.gz"):
        if given is None and not derive:
            sidecar = lanes_sidecar(path)
            if sidecar.is_file():
                given = read_lanes(sidecar)
        rec = read_citysim(
            path, fps=CITYSIM_FPS if fps is None else fps, agent_types=agent_types, lanes=given
        )
    elif low.endswith(".parquet"):
        if fps is not None and fps != AV2_FPS:
            raise ValueError(f"{path}: AV2 scenarios are {AV2_FPS:g} Hz, got fps={fps!r}")
        rec = read_av2(
            path,
            object_types=("vehicle",) if agent_types is None else agent_types,
            with_map=given is None and not derive,
        )
        if given is not None:
            rec = with_lanes(rec, given)
    else:
        raise ValueError(
            f"{path}: unknown recording type; expected .csv, .csv.gz or .parquet"
        )

    if rec.lanes is None and given is None:
        derived = lanes_from_tracks(rec)
        rec = with_lanes(rec, derived if derived.num_lanes else None)
    if rec.lanes is not None and rec.lanes.num_segments == 0:
        warnings.warn(
            f"{path}: its lane map has no lane with two or more vertices; every lane model "
            "falls back to CV on it",
            stacklevel=2,
        )
    return rec
