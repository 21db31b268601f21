"""AV2 reader on the shipped scenario (data/av2 in the repository) and its error cases."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pandas as pd
import pytest
from conftest import AV2_DIR

from glk_env.data import read_av2
from glk_env.data.av2 import AV2_AGENT_SIZES, av2_track_ids, find_av2_map, read_av2_map

SCENARIO = AV2_DIR / "scenario_0a1e6f0a-1817-4a98-b02e-db8c9327d151.parquet"
MAP = AV2_DIR / "log_map_archive_0a1e6f0a-1817-4a98-b02e-db8c9327d151.json"


def polyline_distance(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """`[P]` Euclidean distance of points to a polyline (test-side closed form)."""
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.clip(np.einsum("pkc,kc->pk", points[:, None] - a[None], ab)
                / np.sum(ab * ab, axis=1), 0, 1)
    foot = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(points[:, None] - foot, axis=2).min(axis=1)


@pytest.fixture(scope="module")
def rec():
    return read_av2(SCENARIO)


def test_counts(rec):
    assert rec.fps == 10.0
    assert rec.agent_ids.shape == (32,)  # vehicles, the AV included
    assert rec.frames.min() == 0 and rec.frames.max() == 109
    assert np.all(rec.agent_type == "vehicle")
    everything = read_av2(SCENARIO, object_types=None, with_map=False)
    assert everything.agent_ids.shape == (58,)
    assert everything.frames.shape == (110,)
    assert everything.lanes is None
    assert set(np.unique(everything.agent_type)) >= {"vehicle", "pedestrian", "static"}


def test_track_ids_are_stable_indices(rec):
    ids = av2_track_ids(SCENARIO)
    assert len(ids) == 58 and list(ids) == sorted(ids)
    raw = pd.read_parquet(SCENARIO)
    av = ids.index("AV")
    sl = rec.track_slice(av)
    truth = raw[raw.track_id == "AV"].sort_values("timestep")
    np.testing.assert_array_equal(rec.x[sl], truth.position_x.to_numpy())
    np.testing.assert_array_equal(rec.heading[sl], truth.heading.to_numpy())
    own = read_av2(SCENARIO, estimator="dataset")
    np.testing.assert_array_equal(own.vy[sl], truth.velocity_y.to_numpy())
    # the causal estimate (a line over the last 0.7 s of positions) agrees with the file's
    # velocities once it has a full window, within the lag of a line fit (the file's come
    # from AV2's own tracker; the AV accelerates and brakes by up to ~2 m/s^2 here)
    causal = np.hypot(rec.vx[sl], rec.vy[sl])[7:]
    file_speed = np.hypot(truth.velocity_x, truth.velocity_y).to_numpy()[7:]
    assert np.median(np.abs(causal - file_speed)) < 0.5
    assert np.mean(causal) == pytest.approx(np.mean(file_speed), rel=0.05)
    # the same id whatever the type filter
    peds = read_av2(SCENARIO, object_types=("pedestrian",), with_map=False)
    assert not set(peds.agent_ids.tolist()) & set(rec.agent_ids.tolist())
    assert np.all(np.array(ids)[peds.agent_ids] != "AV")


def test_sizes_from_type_defaults(rec):
    np.testing.assert_array_equal(rec.length, AV2_AGENT_SIZES["vehicle"][0])
    np.testing.assert_array_equal(rec.width, AV2_AGENT_SIZES["vehicle"][1])
    everything = read_av2(SCENARIO, object_types=None, with_map=False)
    static = everything.agent_type == "static"
    assert np.all(np.isnan(everything.length[static]))


def test_lane_graph(rec):
    lanes = rec.lanes
    doc = json.loads(MAP.read_text())["lane_segments"]
    vehicle = {k for k, v in doc.items() if v["lane_type"] in ("VEHICLE", "BUS")}
    assert set(lanes.ids) == vehicle and lanes.num_lanes == 34
    assert sum(len(s) for s in lanes.successors) > 10
    # successors are kept lanes only and match the file
    for k, nexts in enumerate(lanes.successors):
        want = [str(s) for s in doc[lanes.ids[k]]["successors"] if str(s) in vehicle]
        assert [lanes.ids[j] for j in nexts] == want
    # a successor starts where its predecessor ends
    gaps = [np.hypot(*(lanes.centerline(j)[0] - lanes.centerline(k)[-1]))
            for k, nexts in enumerate(lanes.successors) for j in nexts]
    assert max(gaps) < 0.5
    assert np.all((lanes.widths > 2.0) & (lanes.widths < 6.0))


def test_moving_vehicles_are_near_lanes():
    rec = read_av2(SCENARIO, estimator="dataset")  # "moving" by the file's own speeds
    lanes = rec.lanes
    xy = np.stack([rec.x, rec.y], axis=1)
    x0, y0, x1, y1 = lanes.bounds()
    inside = (xy[:, 0] > x0) & (xy[:, 0] < x1) & (xy[:, 1] > y0) & (xy[:, 1] < y1)
    moving = np.hypot(rec.vx, rec.vy) > 2.0
    sel = inside & moving
    d = np.min([polyline_distance(xy[sel], lanes.centerline(k))
                for k in range(lanes.num_lanes)], axis=0)
    assert sel.sum() > 200
    median = pd.Series(d).groupby(rec.agent[sel]).median()
    assert len(median) >= 8
    # one vehicle leaves the mapped road (into a driveway); every other one drives on a lane
    assert (median < 1.5).sum() >= len(median) - 1
    # the AV drives on the lane centre all along
    sl = rec.track_slice(av2_track_ids(SCENARIO).index("AV"))
    d_av = np.min([polyline_distance(xy[sl], lanes.centerline(k))
                   for k in range(lanes.num_lanes)], axis=0)
    assert d_av.max() < 1.0


def test_bike_lanes_optional():
    lanes = read_av2_map(MAP, lane_types=("VEHICLE", "BIKE", "BUS"))
    assert lanes.num_lanes == 71


def test_find_map(tmp_path):
    assert find_av2_map(SCENARIO) == MAP
    shutil.copy(SCENARIO, tmp_path / SCENARIO.name)
    with pytest.raises(FileNotFoundError, match="log_map_archive"):
        find_av2_map(tmp_path / SCENARIO.name)
    with pytest.raises(FileNotFoundError, match="log_map_archive"):
        read_av2(tmp_path / SCENARIO.name)
    rec = read_av2(tmp_path / SCENARIO.name, map_path=MAP)
    assert rec.lanes is not None and rec.lanes.num_lanes == 34


def test_missing_files(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"nope\.parquet"):
        read_av2(tmp_path / "nope.parquet")
    with pytest.raises(FileNotFoundError, match=r"nomap\.json"):
        read_av2(SCENARIO, map_path=tmp_path / "nomap.json")


def test_missing_column(tmp_path):
    path = tmp_path / "scenario_x.parquet"
    pd.read_parquet(SCENARIO).drop(columns=["velocity_x"]).to_parquet(path)
    with pytest.raises(ValueError, match=r"scenario_x\.parquet.*velocity_x"):
        read_av2(path, with_map=False)


def test_duplicated_rows(tmp_path):
    path = tmp_path / "scenario_dup.parquet"
    df = pd.read_parquet(SCENARIO)
    pd.concat([df, df.iloc[[3]]]).to_parquet(path)
    with pytest.raises(ValueError, match=r"scenario_dup\.parquet.*duplicated"):
        read_av2(path, with_map=False)


def test_not_parquet_and_bad_map(tmp_path):
    bad = tmp_path / "scenario_bad.parquet"
    bad.write_text("not parquet")
    with pytest.raises(ValueError, match=r"scenario_bad\.parquet"):
        read_av2(bad, with_map=False)
    bad_map = tmp_path / "log_map_archive_bad.json"
    bad_map.write_text('{"drivable_areas": {}}')
    with pytest.raises(ValueError, match=r"log_map_archive_bad\.json.*lane_segments"):
        read_av2_map(bad_map)
    bad_map.write_text("{")
    with pytest.raises(ValueError, match=r"log_map_archive_bad\.json.*JSON"):
        read_av2_map(bad_map)


# ------------------------------------------------------------ fuzz findings (issue 18.7)
@pytest.mark.parametrize("column", ["object_type", "track_id"])
def test_null_type_or_track_is_a_clear_error(tmp_path, column):
    path = tmp_path / "scenario_null.parquet"
    df = pd.read_parquet(SCENARIO)
    df[column] = df[column].astype(object)
    df.loc[df.index[5], column] = None
    df.to_parquet(path)
    with pytest.raises(ValueError, match=rf"scenario_null\.parquet: column '{column}' has a "
                       r"missing \(null\) value at row 5"):
        read_av2(path, with_map=False)


def test_cli_reports_a_null_column_as_a_usage_error(tmp_path, capsys):
    from glk_env.cli.bench import main

    path = tmp_path / "scenario_null.parquet"
    df = pd.read_parquet(SCENARIO)
    df["object_type"] = df["object_type"].astype(object)
    df.loc[df.index[0], "object_type"] = None
    df.to_parquet(path)
    with pytest.raises(SystemExit) as exc:
        main(["--recording", str(path), "--lanes", "from_tracks", "--models", "cv",
              "--out", str(tmp_path / "o"), "--quiet"])
    assert exc.value.code == 2
    assert "column 'object_type' has a missing (null) value" in capsys.readouterr().err


def test_a_scenario_without_vehicles_says_so(tmp_path, capsys):
    from glk_env.cli.bench import main

    path = tmp_path / "scenario_peds.parquet"
    df = pd.read_parquet(SCENARIO)
    df[df.object_type == "pedestrian"].to_parquet(path)
    with pytest.raises(ValueError, match=r"scenario_peds\.parquet: no agent of the kept "
                       r"object types \['vehicle'\].*pedestrian"):
        read_av2(path, with_map=False)
    with pytest.raises(SystemExit) as exc:
        main(["--recording", str(path), "--lanes", "from_tracks", "--models", "cv",
              "--out", str(tmp_path / "o"), "--quiet"])
    assert exc.value.code == 2
    assert "no agent of the kept object types" in capsys.readouterr().err


def test_timesteps_with_a_large_offset_read_like_the_original(tmp_path):
    path = tmp_path / "scenario_offset.parquet"
    df = pd.read_parquet(SCENARIO)
    offset = (1 << 33) + 7
    df["timestep"] = df["timestep"] + offset
    df.to_parquet(path)
    a = read_av2(SCENARIO, with_map=False)
    b = read_av2(path, with_map=False)
    np.testing.assert_array_equal(b.frame, a.frame + offset)
    for col in ("x", "y", "vx", "vy", "heading"):
        np.testing.assert_array_equal(getattr(b, col), getattr(a, col))
    rows, found = b.rows_at(b.agent[:3], b.frame[:3])
    assert found.all() and np.array_equal(rows, [0, 1, 2])


def test_estimators_and_their_provenance():
    causal = read_av2(SCENARIO, with_map=False)
    own = read_av2(SCENARIO, with_map=False, estimator="dataset")
    centred = read_av2(SCENARIO, with_map=False, estimator="centred")
    assert causal.provenance["estimator"] == "causal"
    assert own.provenance["estimator"] == "dataset"
    assert not np.array_equal(causal.vx, own.vx)
    assert not np.array_equal(causal.vx, centred.vx)
    np.testing.assert_array_equal(causal.heading, own.heading)  # the file's box heading
    with pytest.raises(ValueError, match="estimator must be one of"):
        read_av2(SCENARIO, with_map=False, estimator="kalman")
