"""What the replay env replays: the config's recording and lanes, loaded and checked.

`config["recording"]` is a file path (CitySim CSV, AV2 scenario, the synthetic generator's
files: `glk_env.data.io.load_recording`), an in-memory `Recording` or None (the embedded
default recording); `config["lanes"]` a `LaneMap`, a glk-lanes/1 file or None.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from glk_env.data.recording import Recording
from glk_env.geometry.lane_map import LaneMap

__all__ = ["eligible_egos", "frames_per_step", "load_replay_data"]


def load_replay_data(cfg: Mapping[str, Any]) -> tuple[Recording, LaneMap | None]:
    """The recording (re-timed to `config["fps"]` when given) and its lane map.

    ValueError naming the config key: no such file, an empty recording, a bad type.
    """
    rec = _load_recording(cfg["recording"], cfg["fps"], cfg["lanes"])
    if cfg["fps"] is not None and abs(rec.fps - float(cfg["fps"])) > 1e-9:
        rec = Recording.from_columns(
            rec.name, float(cfg["fps"]), rec.frame, rec.agent, rec.x, rec.y, rec.vx, rec.vy,
            rec.heading, rec.length, rec.width, rec.agent_type, rec.lane_id, lanes=rec.lanes)
    if rec.num_rows == 0:
        raise ValueError(f"config['recording']: {rec.name} has no rows")
    # a file's lanes were attached by its loader; an in-memory Recording takes them here
    given = isinstance(cfg["recording"], Recording) and cfg["lanes"] is not None
    return rec, (_load_lanes(cfg["lanes"]) if given else rec.lanes)


def frames_per_step(fps: float, policy_frequency: float) -> int:
    """Recording frames per env step, `fps / policy_frequency`; ValueError unless that is a
    positive integer (replayed vehicles sit on logged rows, never interpolated)."""
    ratio = fps / float(policy_frequency)
    if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
        raise ValueError(
            f"config['policy_frequency'] = {policy_frequency!r} Hz does not divide the "
            f"recording's {fps} fps; choose a divisor of the frame rate "
            "(or set config['fps'])"
        )
    return round(ratio)


def eligible_egos(rec: Recording, ego: Any, min_track_s: float) -> np.ndarray:
    """`[E]` agent ids with at least `min_track_s` s of track (the random ego's pool).

    ValueError when `ego` (an agent id, or "random") is not in `rec`, or when the pool of a
    random ego is empty."""
    duration = rec.last_time(rec.agent_ids) - rec.first_time(rec.agent_ids)
    eligible = rec.agent_ids[duration >= float(min_track_s) - 1e-9]
    if ego != "random":
        if not np.any(rec.agent_ids == int(ego)):
            raise ValueError(
                f"config['ego'] = {ego!r} is not an agent of {rec.name} "
                f"(ids {rec.agent_ids[:5].tolist()}...)"
            )
    elif eligible.size == 0:
        raise ValueError(
            f"config['min_ego_track_s'] = {min_track_s!r}: no agent of {rec.name} "
            f"has that much track (longest {float(duration.max()):.2f} s)"
        )
    return eligible


def _load_recording(source: Any, fps: float | None, lanes: Any) -> Recording:
    """The config's `recording` (path, Recording or None) as a Recording."""
    if isinstance(source, Recording):
        return source
    if source is None:
        try:
            from glk_env.data.synthetic import default_recording_paths

            csv, lanes_path = default_recording_paths()
        except (ImportError, FileNotFoundError) as err:
            raise ValueError(
                f"config['recording'] is None but the embedded default recording is not "
                f"available ({err}); pass a file path or a Recording"
            ) from None
        return _load_path(Path(csv), fps, lanes if lanes is not None else Path(lanes_path))
    if isinstance(source, (str, Path)):
        path = Path(source)
        if not path.is_file():
            raise ValueError(f"config['recording']: no such file {str(path)!r}")
        return _load_path(path, fps, lanes)
    raise ValueError(
        f"config['recording'] must be a path, a Recording or None, got {type(source).__name__}"
    )


def _load_path(path: Path, fps: float | None, lanes: Any) -> Recording:
    try:
        from glk_env.data.io import load_recording
    except ImportError:
        pass
    else:
        return load_recording(path, fps=fps, lanes=lanes)
    from glk_env.data.citysim import read_citysim

    kwargs: dict[str, Any] = {} if fps is None else {"fps": fps}
    return read_citysim(path, lanes=_load_lanes(lanes), **kwargs)


def _load_lanes(lanes: Any) -> LaneMap | None:
    """`config['lanes']` for an in-memory Recording: a LaneMap, a glk-lanes/1 file or None."""
    if lanes is None or isinstance(lanes, LaneMap):
        return lanes
    if isinstance(lanes, (str, Path)):
        path = Path(lanes)
        if not path.is_file():
            raise ValueError(f"config['lanes']: no such file {str(path)!r}")
        from glk_env.data.lanes_json import read_lanes

        return read_lanes(path)
    raise ValueError(
        f"config['lanes'] must be a path, a LaneMap or None, got {type(lanes).__name__}"
    )
