"""A deterministic CitySim-format recording of highway-env IDM traffic at a four-way intersection.

The package ships one such recording (`default_recording_paths()`), generated with
`generate_default(seed=0)` (or `glk-synth`), so that benchmarks and the replay env run without
downloading a dataset.

Simulation
    The road is highway-env's `intersection-v0` network (four single-lane approaches, right
    turns, left turns and straight crossings, highway-env's priority rules enforced by its
    `RegulatedRoad`). There is no ego vehicle: every car is an IDM vehicle (`IDMVehicle`, with
    intersection-v0's gap and comfort settings) with a random destination among the three
    other exits (left / straight / right equally likely). Cars arrive at each entry as a
    Poisson process (mean headway `mean_headway_s`, at least `min_headway_s` apart, held back
    while the entry is occupied), enter at 5 m along the approach lane at 7-9 m/s, and are
    removed `remove_margin_m` before the end of their exit lane. The simulation step is
    1 / fps (30 Hz by default); `warmup_s` of traffic are simulated before frame 0 so the
    recording starts with cars on the road. Everything is drawn from one seeded generator
    (highway-env's road generator is replaced by it, and numpy's global state is seeded and
    restored), so the same arguments give byte-identical files. The road and its cars are
    driven through `glk_env.sim.highway_env.intersection_road` (the one place that touches
    highway-env's insides); this module owns the arrivals and the recording.

Files
    `<name>.csv` (or `<name>.csv.gz` when larger than `gzip_above_bytes`; gzip with mtime 0,
    so still byte-deterministic) and `<name>.lanes.json`.

Frames and units of the CSV (one row per frame and car, sorted by frame then carId)
    - `frameNum`: 0, 1, ... at `fps` frames per second; `carId`: 1, 2, ... in order of spawn.
    - feet columns (`*ft`): the highway-env metre frame divided by 0.3048 (no offset, no axis
      flip): `x_m = carCenterXft * 0.3048`. This is the frame of the lanes JSON.
    - pixel columns: the image frame has the same axes (highway-env's y axis points down the
      screen like an image's), `pixel = (x_ft - PIXEL_ORIGIN_FT) / FEET_PER_PIXEL`, with
      `FEET_PER_PIXEL = 0.1` and the origin at (-400 ft, -400 ft) so every pixel is positive.
    - `head*`/`tail*`: the centre +/- half the car length along its heading.
      `boundingBox1..4`: the car's rectangle corners, head-left, head-right, tail-right,
      tail-left (left/right in the car's own frame: left is +90 deg from the heading in the
      metre frame).
    - `speed`: mph. `course`: degrees in [0, 360) of the heading from the image x axis,
      measured towards the image y axis (= highway-env's heading in degrees).
      `heading`: compass degrees in [0, 360) clockwise from north, north being image up
      (-y): `heading = (course + 90) mod 360`.
    - `laneId`: the index of the car's highway-env lane (`vehicle.lane_index`) in the lanes
      JSON; that file's lane `id` is `str(laneId)`, with `"zone": laneId` and the highway-env
      name (`"name": "o0>ir0>0"`) as extra keys.
    - Noise: every position column of a row (centre, head, tail, box, pixels and feet) is
      shifted by one Gaussian offset (`position_noise_m`, default 0.05 m per axis, seeded), the
      box stays rigid; `speed`, `heading`, `course` and `laneId` are the simulator's.
"""

from __future__ import annotations

import gzip
import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from glk_env.geometry.lane_map import LaneMap
from glk_env.sim.highway_env import IntersectionRoad, intersection_road

__all__ = [
    "CITYSIM_COLUMNS",
    "FEET_PER_PIXEL",
    "FEET_TO_M",
    "PIXEL_ORIGIN_FT",
    "SyntheticTracks",
    "default_recording_paths",
    "generate_default",
    "simulate_intersection",
    "tracks_to_citysim",
]

FEET_TO_M = 0.3048
MPS_TO_MPH = 1.0 / 0.44704
FEET_PER_PIXEL = 0.1
PIXEL_ORIGIN_FT = (-400.0, -400.0)

_POINTS = ("carCenter", "head", "tail", "boundingBox1", "boundingBox2", "boundingBox3",
           "boundingBox4")
CITYSIM_COLUMNS: tuple[str, ...] = (
    "frameNum",
    "carId",
    *(f"{p}{c}" for p in _POINTS for c in "XY"),
    *(f"{p}{c}ft" for p in _POINTS for c in "XY"),
    "speed",
    "heading",
    "course",
    "laneId",
)

_DEFAULT_DIR = Path(__file__).resolve().parent / "default"
_DEFAULT_NAME = "intersection"


@dataclass(frozen=True)
class SyntheticTracks:
    """Clean simulated tracks, one row per (frame, car), sorted by frame then car.

    Attributes:
        fps: frames per second.
        frame: `[R]` int64, 0 at the first recorded frame.
        car: `[R]` int64 car ids (1, 2, ... in order of spawn).
        position: `[R, 2]` m, highway-env frame.
        heading: `[R]` rad (highway-env's, counter-clockwise from +x in that frame).
        speed: `[R]` m/s.
        size: `[R, 2]` (length, width) m.
        lane: `[R]` int64, index in `lanes` of the car's highway-env lane.
        lanes: the road's lane map (`glk_env.wrappers.highway.lane_map_from_road`).
        lane_names: `[L]` highway-env lane names ("o0>ir0>0") aligned with `lanes`.
        crashes: number of cars highway-env flagged as crashed during the recording.
    """

    fps: float
    frame: np.ndarray
    car: np.ndarray
    position: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    size: np.ndarray
    lane: np.ndarray
    lanes: LaneMap
    lane_names: tuple[str, ...]
    crashes: int


def _check_positive(name: str, value: float, allow_zero: bool = False) -> float:
    value = float(value)
    ok = np.isfinite(value) and (value >= 0 if allow_zero else value > 0)
    if not ok:
        raise ValueError(f"{name} must be {'>= 0' if allow_zero else '> 0'}, got {value!r}")
    return value


_SPAWN_S = 5.0  # m along the approach lane where cars enter
_SPAWN_CLEAR_M = 15.0  # a due car waits while another car is this close to its spawn point


class _Traffic:
    """One simulation's arrivals and rows (local to one `simulate_intersection` call)."""

    def __init__(self, sim: IntersectionRoad, rng: np.random.Generator,
                 lane_index: dict[Any, int], mean_headway_s: float,
                 min_headway_s: float) -> None:
        self.sim, self.rng, self.lane_index = sim, rng, lane_index
        self.mean_headway_s, self.min_headway_s = mean_headway_s, min_headway_s
        self.spawn_points = sim.entry_points(_SPAWN_S)  # [4, 2] m
        self.next_arrival = rng.exponential(mean_headway_s, size=4)
        self.crashed: set[int] = set()
        self.rows: dict[str, list[np.ndarray]] = {"frame": [], "car": [], "state": [],
                                                  "lane": []}

    def arrivals(self, t: float) -> None:
        """Cars due at time `t` s enter (a due car waits while its entry is occupied)."""
        rng = self.rng
        for k in np.flatnonzero(self.next_arrival <= t):
            pos = self.sim.positions()
            if len(pos) and np.hypot(*(pos - self.spawn_points[k]).T).min() < _SPAWN_CLEAR_M:
                continue
            destination = (k + rng.integers(1, 4)) % 4  # left, straight or right
            self.sim.spawn(int(k), int(destination), _SPAWN_S, float(rng.uniform(7.0, 9.0)))
            self.next_arrival[k] = t + max(self.min_headway_s,
                                           rng.exponential(self.mean_headway_s))

    def record(self, frame: int) -> None:
        """One row per car on the road at `frame`."""
        car, state, lane, crashed = self.sim.snapshot(self.lane_index)
        if car.size == 0:
            return
        self.rows["frame"].append(np.full(car.size, frame, dtype=np.int64))
        self.rows["car"].append(car)
        self.rows["state"].append(state)
        self.rows["lane"].append(lane)
        self.crashed.update(car[crashed].tolist())

    def tracks(self, fps: float, lanes: LaneMap, names: tuple[str, ...]) -> SyntheticTracks:
        """The recorded rows as `SyntheticTracks`, sorted by (frame, car)."""
        if self.rows["frame"]:
            frame, car, state, lane = (np.concatenate(self.rows[k])
                                       for k in ("frame", "car", "state", "lane"))
            lane = lane.astype(np.int64)
        else:
            frame = car = lane = np.zeros(0, dtype=np.int64)
            state = np.zeros((0, 6))
        order = np.lexsort((car, frame))
        state = state[order]
        return SyntheticTracks(
            fps=fps, frame=frame[order], car=car[order], position=state[:, 0:2],
            heading=state[:, 2], speed=state[:, 3], size=state[:, 4:6], lane=lane[order],
            lanes=lanes, lane_names=names, crashes=len(self.crashed),
        )


def simulate_intersection(
    seed: int = 0,
    duration_s: float = 120.0,
    fps: float = 30.0,
    *,
    warmup_s: float = 20.0,
    mean_headway_s: float = 10.0,
    min_headway_s: float = 2.0,
    remove_margin_m: float = 3.0,
    stuck_after_s: float = 4.0,
) -> SyntheticTracks:
    """Run the IDM intersection traffic and return the clean tracks (see the module docstring).

    Args:
        seed: seeds every random draw (spawns, destinations, driver parameters).
        duration_s: recorded time, s (> 0); `round(duration_s * fps)` frames.
        fps: frames per second = simulation frequency, Hz (> 0, at least 2).
        warmup_s: simulated time before frame 0, s (>= 0).
        mean_headway_s: mean time between arrivals at each of the four entries, s.
        min_headway_s: smallest time between two arrivals at one entry, s.
        remove_margin_m: cars are removed this far before the end of their exit lane, m.
        stuck_after_s: a car stopped this long inside the junction ignores its leader and any
            yield order until it moves again (breaks highway-env gridlocks), s.

    Raises:
        ValueError: naming the parameter, on non-positive durations/rates.
    """
    from glk_env.wrappers.highway import lane_map_from_road

    duration_s = _check_positive("duration_s", duration_s)
    fps = _check_positive("fps", fps)
    if fps < 2:
        raise ValueError(f"fps must be >= 2 (highway-env regulates at 2 Hz), got {fps!r}")
    warmup_s = _check_positive("warmup_s", warmup_s, allow_zero=True)
    mean_headway_s = _check_positive("mean_headway_s", mean_headway_s)
    min_headway_s = _check_positive("min_headway_s", min_headway_s, allow_zero=True)
    remove_margin_m = _check_positive("remove_margin_m", remove_margin_m, allow_zero=True)
    stuck_after_s = _check_positive("stuck_after_s", stuck_after_s)
    dt = 1.0 / fps
    # one generator for every draw: arrivals, destinations, speeds, driver parameters
    rng = np.random.default_rng([int(seed), 20240611])
    with intersection_road(seed, dt, stuck_after_s, rng) as sim:
        lanes, lane_index = lane_map_from_road(sim.network)
        traffic = _Traffic(sim, rng, lane_index, mean_headway_s, min_headway_s)
        warmup_steps = round(warmup_s * fps)
        for step in range(warmup_steps + round(duration_s * fps)):
            traffic.arrivals(step * dt)
            if step >= warmup_steps:
                traffic.record(step - warmup_steps)
            sim.step(dt)
            sim.depart(remove_margin_m)
    return traffic.tracks(fps, lanes, tuple(lanes.ids))


def tracks_to_citysim(
    tracks: SyntheticTracks, position_noise_m: float = 0.05, seed: int = 0
) -> pd.DataFrame:
    """The CitySim columns (`CITYSIM_COLUMNS`) of clean tracks, with rigid position noise.

    Args:
        tracks: from `simulate_intersection`.
        position_noise_m: standard deviation per axis of the per-row position offset, m (>= 0).
        seed: seeds the noise.

    Returns:
        DataFrame with one row per (frame, car), units as in the module docstring.
    """
    position_noise_m = _check_positive("position_noise_m", position_noise_m, allow_zero=True)
    r = tracks.frame.shape[0]
    rng = np.random.default_rng([int(seed), 7])
    noise = rng.normal(0.0, position_noise_m, size=(r, 2)) if position_noise_m > 0 else 0.0
    centre = tracks.position + noise
    h = tracks.heading
    fwd = np.stack([np.cos(h), np.sin(h)], axis=1)
    left = np.stack([-np.sin(h), np.cos(h)], axis=1)
    half_l = 0.5 * tracks.size[:, :1]
    half_w = 0.5 * tracks.size[:, 1:]
    points_m = {
        "carCenter": centre,
        "head": centre + half_l * fwd,
        "tail": centre - half_l * fwd,
        "boundingBox1": centre + half_l * fwd + half_w * left,
        "boundingBox2": centre + half_l * fwd - half_w * left,
        "boundingBox3": centre - half_l * fwd - half_w * left,
        "boundingBox4": centre - half_l * fwd + half_w * left,
    }
    origin = np.asarray(PIXEL_ORIGIN_FT)
    cols: dict[str, np.ndarray] = {"frameNum": tracks.frame, "carId": tracks.car}
    for name, p in points_m.items():
        px = (p / FEET_TO_M - origin) / FEET_PER_PIXEL
        cols[f"{name}X"] = np.round(px[:, 0], 2)
        cols[f"{name}Y"] = np.round(px[:, 1], 2)
    for name, p in points_m.items():
        ft = p / FEET_TO_M
        cols[f"{name}Xft"] = np.round(ft[:, 0], 3)
        cols[f"{name}Yft"] = np.round(ft[:, 1], 3)
    course = np.degrees(h) % 360.0
    cols["speed"] = np.round(tracks.speed * MPS_TO_MPH, 3)
    cols["heading"] = np.round((course + 90.0) % 360.0, 3)
    cols["course"] = np.round(course, 3)
    cols["laneId"] = tracks.lane
    return pd.DataFrame(cols, columns=list(CITYSIM_COLUMNS))


def _lanes_document(tracks: SyntheticTracks, seed: int) -> dict[str, Any]:
    lm = tracks.lanes
    lanes = []
    for k in range(lm.num_lanes):
        lanes.append(
            {
                "id": str(k),
                "zone": k,
                "name": tracks.lane_names[k],
                "centerline": np.round(lm.centerline(k), 4).tolist(),
                "successors": [str(j) for j in lm.successors[k]],
                "width": float(lm.widths[k]),
            }
        )
    return {
        "format": "glk-lanes/1",
        "units": "m",
        "source": (
            f"glk_env.data.synthetic: highway-env intersection-v0 road, seed {seed}; "
            "CSV laneId == int(id) == zone; frame = CSV feet columns x 0.3048"
        ),
        "lanes": lanes,
    }


def _write_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)


def generate_default(
    out_dir: str | Path,
    seed: int = 0,
    duration_s: float = 120.0,
    fps: float = 30.0,
    *,
    name: str = _DEFAULT_NAME,
    position_noise_m: float = 0.05,
    gzip_above_bytes: int = 8_000_000,
    warmup_s: float = 20.0,
    mean_headway_s: float = 10.0,
    allow_empty: bool = True,
) -> tuple[Path, Path]:
    """Simulate, then write `<name>.csv` (or `.csv.gz`) and `<name>.lanes.json` in `out_dir`.

    Args:
        out_dir: output directory (created if missing).
        seed: seeds the simulation and the noise; same arguments -> identical bytes.
        duration_s, fps, warmup_s, mean_headway_s: see `simulate_intersection`.
        name: file stem.
        position_noise_m: see `tracks_to_citysim`.
        gzip_above_bytes: gzip the CSV when its plain size exceeds this many bytes.
        allow_empty: write a header-only CSV when no car is in view (a valid empty
            recording for the generator's own users; `read_citysim` refuses such a file, so
            `glk-synth` passes False and gets a ValueError instead).

    Returns:
        `(csv_path, lanes_path)`.
    """
    if not name or "/" in name:
        raise ValueError(f"name must be a plain file stem, got {name!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    out = Path(out_dir)
    tracks = simulate_intersection(
        seed, duration_s, fps, warmup_s=warmup_s, mean_headway_s=mean_headway_s
    )
    frame = tracks_to_citysim(tracks, position_noise_m=position_noise_m, seed=seed)
    if len(frame) == 0 and not allow_empty:  # `read_citysim` refuses a header-only file
        raise ValueError(
            f"no car is in view during the {duration_s:g} s recorded (warmup {warmup_s:g} s, "
            f"mean headway {mean_headway_s:g} s); record longer or warm up longer"
        )
    buf = io.StringIO()
    frame.to_csv(buf, index=False, lineterminator="\n")
    data = buf.getvalue().encode("utf-8")
    plain = out / f"{name}.csv"
    packed = out / f"{name}.csv.gz"
    if len(data) > gzip_above_bytes:
        zbuf = io.BytesIO()
        # mtime=0 and no file name in the header: byte-identical output for the same input
        with gzip.GzipFile(filename="", mode="wb", fileobj=zbuf, mtime=0, compresslevel=9) as gz:
            gz.write(data)
        csv_path = packed
        _write_bytes(packed, zbuf.getvalue())
        plain.unlink(missing_ok=True)
    else:
        csv_path = plain
        _write_bytes(plain, data)
        packed.unlink(missing_ok=True)
    lanes_path = out / f"{name}.lanes.json"
    doc = _lanes_document(tracks, seed)
    _write_bytes(lanes_path, (json.dumps(doc, separators=(",", ":")) + "\n").encode("utf-8"))
    return csv_path, lanes_path


def default_recording_paths() -> tuple[Path, Path]:
    """`(csv_path, lanes_path)` of the recording shipped in `glk_env/data/default/`.

    Raises:
        FileNotFoundError: when the package was installed without its data files.
    """
    lanes = _DEFAULT_DIR / f"{_DEFAULT_NAME}.lanes.json"
    for csv in (_DEFAULT_DIR / f"{_DEFAULT_NAME}.csv.gz", _DEFAULT_DIR / f"{_DEFAULT_NAME}.csv"):
        if csv.is_file() and lanes.is_file():
            return csv, lanes
    raise FileNotFoundError(
        f"the default recording is missing from {_DEFAULT_DIR}; regenerate it with "
        f"`glk-synth --out {_DEFAULT_DIR}`"
    )
