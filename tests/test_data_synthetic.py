"""The synthetic CitySim-format intersection recording: units, frames, lanes, determinism."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from glk_env.cli.synth import main as synth_main
from glk_env.data.synthetic import (
    CITYSIM_COLUMNS,
    FEET_PER_PIXEL,
    FEET_TO_M,
    PIXEL_ORIGIN_FT,
    default_recording_paths,
    generate_default,
    simulate_intersection,
    tracks_to_citysim,
)
from glk_env.geometry.lane_map import LaneMap

SHORT = {"duration_s": 10.0, "warmup_s": 10.0}


@pytest.fixture(scope="module")
def short_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, Path]]:
    root = tmp_path_factory.mktemp("synth")
    return {
        "a": generate_default(root / "a", seed=0, **SHORT),
        "b": generate_default(root / "b", seed=0, **SHORT),
        "c": generate_default(root / "c", seed=1, **SHORT),
    }


def _lanes(path: Path) -> tuple[LaneMap, list[dict]]:
    doc = json.loads(path.read_text())
    assert doc["format"] == "glk-lanes/1" and doc["units"] == "m"
    lanes = doc["lanes"]
    lm = LaneMap.from_polylines(
        [lane["centerline"] for lane in lanes],
        ids=[lane["id"] for lane in lanes],
        widths=[lane["width"] for lane in lanes],
        successors={lane["id"]: lane["successors"] for lane in lanes},
    )
    return lm, lanes


def _segment_distance(points: np.ndarray, lm: LaneMap) -> np.ndarray:
    """`[R, S]` distance of every point to every segment of the map, m."""
    a, b = lm.seg_start[None], lm.seg_end[None]
    ab = b - a
    t = np.clip(((points[:, None] - a) * ab).sum(-1) / (ab * ab).sum(-1), 0.0, 1.0)
    foot = a + t[..., None] * ab
    return np.hypot(*(foot - points[:, None]).transpose(2, 0, 1))


def _xy_m(df: pd.DataFrame, point: str = "carCenter") -> np.ndarray:
    return df[[f"{point}Xft", f"{point}Yft"]].to_numpy() * FEET_TO_M


def test_columns_and_frames(short_runs: dict[str, tuple[Path, Path]]) -> None:
    csv_path, _ = short_runs["a"]
    assert csv_path.suffix == ".csv"  # small: not gzipped
    df = pd.read_csv(csv_path)
    assert tuple(df.columns) == CITYSIM_COLUMNS
    frames = np.unique(df["frameNum"])
    np.testing.assert_array_equal(frames, np.arange(300))  # 10 s at 30 fps, from 0
    # every car is seen on consecutive frames (one row per 1/30 s), once per frame
    assert not df.duplicated(["frameNum", "carId"]).any()
    gaps = df.sort_values(["carId", "frameNum"]).groupby("carId")["frameNum"].diff().dropna()
    assert set(gaps.unique()) == {1}


def test_feet_match_the_lane_map_frame(short_runs: dict[str, tuple[Path, Path]]) -> None:
    csv_path, lanes_path = short_runs["a"]
    df = pd.read_csv(csv_path)
    lm, lanes = _lanes(lanes_path)
    assert lm.num_lanes == 20 and sum(map(len, lm.successors)) > 0
    assert all(lane["zone"] == int(lane["id"]) for lane in lanes)
    xy = _xy_m(df)
    dist = _segment_distance(xy, lm)  # [R, S]
    assert np.all(dist.min(axis=1) < 0.5 * lm.widths.min())
    # and the centre lies on the very lane its laneId names
    own = np.where(lm.seg_lane[None, :] == df["laneId"].to_numpy()[:, None], dist, np.inf)
    assert np.all(own.min(axis=1) <= 0.5 * lm.widths[df["laneId"].to_numpy()] + 0.25)


def test_pixels_boxes_speed_and_angles(short_runs: dict[str, tuple[Path, Path]]) -> None:
    df = pd.read_csv(short_runs["a"][0])
    ft = df[["carCenterXft", "carCenterYft"]].to_numpy()
    px = df[["carCenterX", "carCenterY"]].to_numpy()
    np.testing.assert_allclose(px, (ft - np.asarray(PIXEL_ORIGIN_FT)) / FEET_PER_PIXEL, atol=0.02)
    assert np.all(px > 0)

    # head/tail are half a car length (5 m) either side of the centre; the box is rigid
    head, tail, centre = _xy_m(df, "head"), _xy_m(df, "tail"), _xy_m(df)
    np.testing.assert_allclose(np.hypot(*(head - tail).T), 5.0, atol=2e-3)
    np.testing.assert_allclose(0.5 * (head + tail), centre, atol=2e-3)
    box = np.stack([_xy_m(df, f"boundingBox{k}") for k in range(1, 5)], axis=1)
    np.testing.assert_allclose(np.hypot(*(box[:, 0] - box[:, 1]).T), 2.0, atol=2e-3)  # width
    np.testing.assert_allclose(np.hypot(*(box[:, 1] - box[:, 2]).T), 5.0, atol=2e-3)
    np.testing.assert_allclose(box.mean(axis=1), centre, atol=2e-3)

    # course: direction tail -> head from the x axis; heading: compass, north = -y
    d = head - tail
    course = np.degrees(np.arctan2(d[:, 1], d[:, 0])) % 360.0
    diff = (df["course"].to_numpy() - course + 180.0) % 360.0 - 180.0
    assert np.max(np.abs(diff)) < 0.1
    np.testing.assert_allclose((df["course"] + 90.0) % 360.0, df["heading"], atol=2e-3)

    # speed (mph) agrees with the displacement over 10 frames (1/3 s) of the noisy positions
    df = df.sort_values(["carId", "frameNum"]).reset_index(drop=True)
    xy = _xy_m(df)
    same = (df["carId"].to_numpy()[10:] == df["carId"].to_numpy()[:-10]) & (
        df["frameNum"].to_numpy()[10:] - df["frameNum"].to_numpy()[:-10] == 10
    )
    v_fd = np.hypot(*(xy[10:] - xy[:-10]).T) / (10 / 30.0)
    v_mid = 0.5 * (df["speed"].to_numpy()[10:] + df["speed"].to_numpy()[:-10]) * 0.44704
    err = np.abs(v_fd - v_mid)[same]
    assert err.size > 100 and np.median(err) < 0.3


def test_determinism(short_runs: dict[str, tuple[Path, Path]]) -> None:
    (csv_a, lanes_a), (csv_b, lanes_b), (csv_c, _) = (short_runs[k] for k in "abc")
    assert csv_a.read_bytes() == csv_b.read_bytes()
    assert lanes_a.read_bytes() == lanes_b.read_bytes()
    assert csv_a.read_bytes() != csv_c.read_bytes()


def test_noise_is_a_rigid_seeded_offset_of_the_given_size() -> None:
    tracks = simulate_intersection(seed=3, duration_s=5.0, warmup_s=8.0)
    assert tracks.frame.size > 0 and np.all(tracks.lane >= 0)
    clean = tracks_to_citysim(tracks, position_noise_m=0.0)
    np.testing.assert_allclose(_xy_m(clean), tracks.position, atol=1e-3)
    noisy = tracks_to_citysim(tracks, position_noise_m=0.2, seed=5)
    offset = _xy_m(noisy) - _xy_m(clean)
    assert np.std(offset) == pytest.approx(0.2, rel=0.1)
    np.testing.assert_allclose(_xy_m(noisy, "head") - _xy_m(clean, "head"), offset, atol=2e-3)
    again = tracks_to_citysim(tracks, position_noise_m=0.2, seed=5)
    pd.testing.assert_frame_equal(noisy, again)
    np.testing.assert_array_equal(noisy["speed"], clean["speed"])


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"duration_s": 0.0}, "duration_s"),
        ({"fps": float("nan")}, "fps"),
        ({"position_noise_m": -0.1}, "position_noise_m"),
        ({"name": "a/b"}, "name"),
        ({"mean_headway_s": 0.0}, "mean_headway_s"),
    ],
)
def test_bad_arguments_name_themselves(tmp_path: Path, kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        generate_default(tmp_path, **kwargs)


def test_cli_writes_both_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["--out", str(tmp_path), "--seed", "4", "--duration", "1", "--warmup", "15"]
    assert synth_main(argv) == 0
    out = capsys.readouterr().out
    assert "intersection.csv" in out and "intersection.lanes.json" in out
    df = pd.read_csv(tmp_path / "intersection.csv")
    assert df["frameNum"].max() == 29
    with pytest.raises(SystemExit) as exc:
        synth_main(["--out", str(tmp_path), "--duration", "-1"])
    assert exc.value.code == 2


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--warmup", "0", "--duration", "5"], "no car is in view during the 5 s recorded"),
        (["--seed", "-1", "--duration", "1"], "seed must be an integer >= 0, got -1"),
    ],
)
def test_cli_refuses_what_its_reader_would(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                           argv: list[str], message: str) -> None:
    with pytest.raises(SystemExit) as exc:
        synth_main(["--out", str(tmp_path), *argv])
    assert exc.value.code == 2 and message in capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # no header-only file left behind


# ---------------------------------------------------------------- the shipped recording


@pytest.fixture(scope="module")
def shipped() -> tuple[pd.DataFrame, LaneMap, list[dict]]:
    csv_path, lanes_path = default_recording_paths()
    assert csv_path.stat().st_size < 15e6
    lm, lanes = _lanes(lanes_path)
    return pd.read_csv(csv_path), lm, lanes


def test_shipped_default_size_and_movements(shipped) -> None:
    df, lm, lanes = shipped
    assert tuple(df.columns) == CITYSIM_COLUMNS
    assert df["frameNum"].min() == 0
    assert (df["frameNum"].max() + 1) / 30.0 >= 100.0
    assert df["carId"].nunique() >= 40
    assert df["speed"].min() >= 0.0  # stopped cars do not roll backwards
    df = df.sort_values(["carId", "frameNum"])
    first = df.groupby("carId").first()
    last = df.groupby("carId").last()
    # heading change between a car's first and last row (completed movements only)
    done = (first["frameNum"] > 0) & (last["frameNum"] < df["frameNum"].max())
    turn = ((last["course"] - first["course"] + 180.0) % 360.0 - 180.0)[done]
    assert (turn > 60).sum() >= 3  # one turning direction (clockwise on screen)
    assert (turn < -60).sum() >= 3  # the other
    assert (turn.abs() < 15).sum() >= 3  # straight through

    # cars appear at the entries and leave at the ends of the exit lanes
    names = {lane["name"]: k for k, lane in enumerate(lanes)}
    entries = np.array([lm.centerline(names[f"o{k}>ir{k}>0"])[0] for k in range(4)])
    exits = np.array([lm.centerline(names[f"il{k}>o{k}>0"])[-1] for k in range(4)])
    f_xy = first.loc[first["frameNum"] > 0, ["carCenterXft", "carCenterYft"]].to_numpy()
    l_xy = last.loc[last["frameNum"] < df["frameNum"].max(), ["carCenterXft", "carCenterYft"]]
    d_in = np.hypot(*(f_xy[:, None] * FEET_TO_M - entries[None]).transpose(2, 0, 1)).min(1)
    d_out = np.hypot(
        *(l_xy.to_numpy()[:, None] * FEET_TO_M - exits[None]).transpose(2, 0, 1)
    ).min(1)
    assert d_in.size >= 30 and np.all(d_in < 8.0)
    assert d_out.size >= 30 and np.all(d_out < 8.0)


def test_shipped_default_lies_on_its_lanes(shipped) -> None:
    df, lm, _ = shipped
    sample = df.iloc[:: max(1, len(df) // 4000)]
    dist = _segment_distance(_xy_m(sample), lm)
    assert np.all(dist.min(axis=1) < 0.5 * lm.widths.min())


def test_a_recording_without_cars_is_a_valid_empty_file(tmp_path: Path) -> None:
    csv_path, lanes_path = generate_default(tmp_path, seed=0, duration_s=0.2, warmup_s=0.0)
    df = pd.read_csv(csv_path)
    assert tuple(df.columns) == CITYSIM_COLUMNS
    assert len(df) == 0  # the first arrival of seed 0 comes later than 0.2 s
    assert _lanes(lanes_path)[0].num_lanes == 20


def test_simulation_leaves_highway_envs_idm_class_settings_alone():
    # intersection-v0's reset writes DISTANCE_WANTED etc. onto IDMVehicle itself; a later
    # highway-fast-v0 in the same process must drive as if no recording had been generated
    from highway_env.vehicle.behavior import IDMVehicle

    from glk_env.data.synthetic import simulate_intersection

    names = ("DISTANCE_WANTED", "COMFORT_ACC_MAX", "COMFORT_ACC_MIN")
    before = {k: IDMVehicle.__dict__.get(k) for k in names}
    IDMVehicle.COMFORT_ACC_MAX = 1.25  # a value intersection-v0 would overwrite with 6
    try:
        simulate_intersection(seed=0, duration_s=1.0, fps=10.0, warmup_s=0.0)
        assert IDMVehicle.COMFORT_ACC_MAX == 1.25
        assert {k: IDMVehicle.__dict__.get(k) for k in names if k != "COMFORT_ACC_MAX"} == {
            k: v for k, v in before.items() if k != "COMFORT_ACC_MAX"}
    finally:
        IDMVehicle.COMFORT_ACC_MAX = before["COMFORT_ACC_MAX"]
