"""`load_recording`: one entry point for every recording file the package reads.

- `.csv` / `.csv.gz`: a CitySim(-format) CSV (`read_citysim`); its fps from the file (time or
  speed column) unless `fps` is given, else 30 with a warning.
- `.parquet`: an Argoverse 2 scenario (`read_av2`) with the `log_map_archive_*.json` beside it.

Lanes, in this order:

1. `lanes` given: a `LaneMap`, or the path of a `glk-lanes/1` file;
   `lanes="from_tracks"` forces centre lines derived from the tracks (`lanes_from_tracks`).
2. The recording's own map (AV2).
3. For a CSV, a `glk-lanes/1` file beside it with the same stem: `x.csv[.gz]` -> `x.lanes.json`
   (how the synthetic default ships).
4. Otherwise centre lines derived from the tracks (`lanes_from_tracks` with its defaults):
   of another recording (`lanes_from`), of the first part of this one (`lanes_split`, scoring
   the rest), or, by default and with a warning, of the very tracks being scored (which
   flatters every lane model). `Recording.lanes` is None when no path has enough tracks.

`Recording.provenance` records "lanes_source" (and the reader's "fps_source", "estimator").
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

from glk_env.data.av2 import AV2_FPS, read_av2
from glk_env.data.citysim import read_citysim
from glk_env.data.lanes_from_tracks import lanes_from_tracks
from glk_env.data.lanes_json import read_lanes
from glk_env.data.recording import Recording
from glk_env.data.state_estimation import DEFAULT_ESTIMATOR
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
        r.agent_type, r.lane_id, lanes=lanes, provenance=r.provenance,
    )


def _provenance(rec: Recording, **extra: Any) -> Recording:
    r = rec
    return Recording.from_columns(
        r.name, r.fps, r.frame, r.agent, r.x, r.y, r.vx, r.vy, r.heading, r.length, r.width,
        r.agent_type, r.lane_id, lanes=r.lanes, provenance={**r.provenance, **extra},
    )


def _check_split(path: Path, lanes_split: float | None) -> None:
    if lanes_split is not None and not (
        isinstance(lanes_split, (int, float)) and 0.0 < lanes_split < 1.0
    ):
        raise ValueError(f"{path}: lanes_split must be a fraction in (0, 1), got {lanes_split!r}")


def _derived(rec: Recording, lanes_from: str | Path | None, lanes_split: float | None,
             estimator: str) -> tuple[LaneMap | None, dict[str, Any]]:
    """Lanes derived from tracks: of another file, of the first part, or of the scored ones."""
    if lanes_from is not None:
        with warnings.catch_warnings():  # its tracks are not the scored ones: no warning
            warnings.filterwarnings("ignore", message=".*very tracks being scored")
            other = load_recording(lanes_from, lanes=FROM_TRACKS, estimator=estimator)
        return other.lanes, {"lanes_source": f"derived from the tracks of {Path(lanes_from).name}",
                             "lanes_from": str(lanes_from)}
    if lanes_split is not None:
        split_s = rec.start_time + lanes_split * rec.duration
        derived = lanes_from_tracks(rec.select_time(rec.start_time, split_s))
        return derived if derived.num_lanes else None, {
            "lanes_source": f"derived from the tracks before {split_s:.2f} s (time split "
                            f"{lanes_split:g}); scored after",
            "lanes_split": float(lanes_split), "lanes_split_s": float(split_s)}
    derived = lanes_from_tracks(rec)
    return derived if derived.num_lanes else None, {
        "lanes_source": "derived from the scored tracks", "lanes_from_scored_tracks": True}


def _given_lanes(
    path: Path, lanes: LaneMap | str | Path | None, lanes_from: str | Path | None,
    lanes_split: float | None,
) -> tuple[LaneMap | None, bool, dict[str, Any]]:
    """`(given map or None, derive from tracks?, provenance)` from the lane options, checked
    (ValueError naming the file: more than one of them, or a bad split)."""
    _check_split(path, lanes_split)
    if sum(x is not None for x in (lanes, lanes_from, lanes_split)) > 1:
        raise ValueError(f"{path}: give at most one of lanes, lanes_from and lanes_split")
    derive = (isinstance(lanes, str) and lanes == FROM_TRACKS) or lanes_from is not None or (
        lanes_split is not None)
    if isinstance(lanes, LaneMap):
        return lanes, derive, {"lanes_source": "given (a LaneMap)"}
    if lanes is not None and not derive:
        return read_lanes(lanes), derive, {"lanes_source": f"given: {Path(lanes).name}"}
    return None, derive, {}


def _read_file(
    path: Path, fps: float | None, agent_types: tuple[str, ...] | None, estimator: str,
    given: LaneMap | None, derive: bool, source: dict[str, Any],
) -> tuple[Recording, dict[str, Any]]:
    """`(recording, provenance)`: the reader of the file's type, with the given lanes, else a
    CSV's sidecar lanes file or the scenario's own AV2 map (when not deriving them)."""
    low = path.name.lower()
    if low.endswith(".csv") or low.endswith(".csv.gz"):
        if given is None and not derive:
            sidecar = lanes_sidecar(path)
            if sidecar.is_file():
                given, source = read_lanes(sidecar), {"lanes_source": f"lanes file {sidecar.name}"}
        rec = read_citysim(path, fps=fps, agent_types=agent_types, lanes=given,
                           estimator=estimator)
        return rec, source
    if low.endswith(".parquet"):
        if fps is not None and fps != AV2_FPS:
            raise ValueError(f"{path}: AV2 scenarios are {AV2_FPS:g} Hz, got fps={fps!r}")
        rec = read_av2(
            path,
            object_types=("vehicle",) if agent_types is None else agent_types,
            with_map=given is None and not derive,
            estimator=estimator,
        )
        if given is not None:
            return with_lanes(rec, given), source
        if rec.lanes is not None:
            return rec, {"lanes_source": "the scenario's AV2 map"}
        return rec, source
    raise ValueError(f"{path}: unknown recording type; expected .csv, .csv.gz or .parquet")


def load_recording(
    path: str | Path,
    fps: float | None = None,
    lanes: LaneMap | str | Path | None = None,
    agent_types: tuple[str, ...] | None = None,
    *,
    estimator: str = DEFAULT_ESTIMATOR,
    lanes_from: str | Path | None = None,
    lanes_split: float | None = None,
) -> Recording:
    """Read a recording file and attach its lanes (see the module docstring for the rules).

    Args:
        path: `.csv`, `.csv.gz` (CitySim format) or `.parquet` (AV2 scenario).
        fps: frames per second of a CSV (default: what the file says, else 30 with a
            warning; `frame_rate`); for AV2 only None or 10 is accepted.
        lanes: a `LaneMap`, a `glk-lanes/1` path, `"from_tracks"`, or None (automatic).
        agent_types: keep only these agent types; None keeps the reader's default (all
            CitySim vehicles; AV2 "vehicle").
        estimator: the state estimator, "causal" (default), "centred" or "dataset"
            (`glk_env.data.state_estimation`).
        lanes_from: derive the lanes from the tracks of this other recording file instead.
        lanes_split: derive the lanes from the first `lanes_split` (a fraction in (0, 1)) of
            the recording's time span; `provenance["lanes_split_s"]` is where scoring should
            start (`Protocol.start_s`).

    Returns:
        The recording; `provenance["lanes_source"]` says where its lanes came from
        (`"derived from the scored tracks"` comes with a warning: it flatters lane models).

    Raises:
        FileNotFoundError: when the recording (or a named lanes file) does not exist.
        ValueError: on an unknown file type (naming the path and the accepted suffixes), an
            fps given for AV2 other than 10, more than one of lanes/lanes_from/lanes_split,
            or any reader error.
    """
    path = Path(path)
    given, derive, source = _given_lanes(path, lanes, lanes_from, lanes_split)
    rec, source = _read_file(path, fps, agent_types, estimator, given, derive, source)
    if rec.lanes is None and given is None:
        derived, source = _derived(rec, lanes_from, lanes_split, estimator)
        rec = with_lanes(rec, derived)
        if source.get("lanes_from_scored_tracks"):
            warnings.warn(
                f"{path}: lanes derived from the very tracks being scored: this flatters every "
                "lane model; use a lane map (--lanes), lanes of another recording "
                "(--lanes-from) or a time split (--lanes-split)",
                stacklevel=2,
            )
    if rec.lanes is None:
        source = {**source, "lanes_source": source.get("lanes_source", "none")
                  + " (no lane found: lane models fall back to CV)"}
    elif rec.lanes.num_segments == 0:
        warnings.warn(
            f"{path}: its lane map has no lane with two or more vertices; every lane model "
            "falls back to CV on it",
            stacklevel=2,
        )
    return _provenance(rec, **source)
