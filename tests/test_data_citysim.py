"""CitySim CSV reader: units, fps, sizes, velocities and headings under pixel noise, errors.

`make_citysim_rows` is also used by tests/test_data_lanes.py: cars on known straight lines and
quarter circles (metres in, feet out), 30 fps, Gaussian "pixel" noise on every coordinate.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from glk_env.data import read_citysim
from glk_env.data.citysim import FEET_TO_M
from glk_env.data.state_estimation import causal_heading

FPS = 30.0


def straight(p0, theta, speed, duration):
    """Track function on a straight line: returns (xy [T, 2] m, heading [T] rad) of t [T]."""
    p0 = np.asarray(p0, float)
    u = np.array([np.cos(theta), np.sin(theta)])

    def f(t):
        return p0 + speed * t[:, None] * u, np.full(t.shape, theta)

    return f, duration


def arc(center, radius, phi0, speed, angle=np.pi / 2, left=True):
    """Quarter (or other) circle at constant speed; left = counter-clockwise."""
    c = np.asarray(center, float)
    sgn = 1.0 if left else -1.0
    omega = sgn * speed / radius

    def f(t):
        phi = phi0 + omega * t
        xy = c + radius * np.stack([np.cos(phi), np.sin(phi)], axis=1)
        return xy, phi + sgn * np.pi / 2

    return f, angle * radius / speed


def make_citysim_rows(
    tracks,
    noise_m=0.03,
    seed=0,
    length=4.5,
    width=1.8,
    first_frame=0,
    lane_ids=None,
    start_frames=None,
):
    """A CitySim-like DataFrame (feet) of the given track functions.

    Args:
        tracks: list of (f, duration) with f(t [T]) -> (xy [T, 2] m, heading [T] rad).
        noise_m: std of Gaussian noise on every coordinate, m.
        lane_ids: optional per track a function xy [T, 2] -> laneId [T].
    """
    rng = np.random.default_rng(seed)
    parts = []
    for k, (f, duration) in enumerate(tracks):
        n = max(1, round(duration * FPS) + 1)
        t = np.arange(n) / FPS
        xy, heading = f(t)
        u = np.stack([np.cos(heading), np.sin(heading)], axis=1)
        nrm = np.stack([-u[:, 1], u[:, 0]], axis=1)
        head = xy + 0.5 * length * u
        tail = xy - 0.5 * length * u
        corners = [
            xy + 0.5 * length * u + 0.5 * width * nrm,
            xy - 0.5 * length * u + 0.5 * width * nrm,
            xy - 0.5 * length * u - 0.5 * width * nrm,
            xy + 0.5 * length * u - 0.5 * width * nrm,
        ]

        def noisy(a):
            return (a + rng.normal(0.0, noise_m, a.shape)) / FEET_TO_M

        start = first_frame if start_frames is None else start_frames[k]
        d = {
            "frameNum": start + np.arange(n),
            "carId": np.full(n, 100 + k),
            "carCenterX": rng.normal(500, 1, n),
            "carCenterY": rng.normal(500, 1, n),
        }
        c = noisy(xy)
        d["carCenterXft"], d["carCenterYft"] = c[:, 0], c[:, 1]
        h, tl = noisy(head), noisy(tail)
        d["headXft"], d["headYft"] = h[:, 0], h[:, 1]
        d["tailXft"], d["tailYft"] = tl[:, 0], tl[:, 1]
        for i, corner in enumerate(corners, start=1):
            cc = noisy(corner)
            d[f"boundingBox{i}Xft"], d[f"boundingBox{i}Yft"] = cc[:, 0], cc[:, 1]
        d["speed"] = np.full(n, 99.0)
        d["course"] = np.full(n, 123.0)  # deliberately wrong: must not be trusted
        if lane_ids is not None:
            d["laneId"] = lane_ids[k](xy)
        parts.append(pd.DataFrame(d))
    return pd.concat(parts, ignore_index=True)


def write_csv(df: pd.DataFrame, path: Path, shuffle: bool = True) -> Path:
    if shuffle:
        df = df.sample(frac=1.0, random_state=1).reset_index(drop=True)
    df.to_csv(path, index=False)
    return path


@pytest.fixture
def basic_csv(tmp_path):
    tracks = [
        straight((0.0, 0.0), 0.3, 10.0, 4.0),  # id 100
        arc((50.0, 0.0), 15.0, -np.pi / 2, 8.0),  # id 101, left quarter circle
        straight((20.0, 30.0), 2.0, 0.0, 3.0),  # id 102, stopped
        straight((5.0, 5.0), 1.0, 5.0, 0.0),  # id 103, a single row
    ]
    df = make_citysim_rows(tracks)
    return write_csv(df, tmp_path / "rec.csv"), df


def track(rec, agent_id):
    sl = rec.track_slice(agent_id)
    return {k: getattr(rec, k)[sl] for k in ("frame", "x", "y", "vx", "vy", "heading",
                                              "length", "width")}


def test_units_fps_and_sizes(basic_csv):
    path, df = basic_csv
    rec = read_citysim(path)
    assert rec.name == "rec.csv"
    assert rec.fps == 30.0
    assert rec.num_rows == len(df)
    assert set(rec.agent_ids.tolist()) == {100, 101, 102, 103}
    rows = df.set_index(["carId", "frameNum"]).sort_index()
    np.testing.assert_allclose(rec.x, rows["carCenterXft"].to_numpy() * 0.3048, rtol=0, atol=1e-9)
    np.testing.assert_allclose(rec.y, rows["carCenterYft"].to_numpy() * 0.3048, rtol=0, atol=1e-9)
    np.testing.assert_allclose(rec.time[rec.track_slice(100)][:3], [0, 1 / 30, 2 / 30])
    # running medians of noisy per-frame values: within a few cm of the truth once a second
    # of the track is seen, within the noise of a few measurements before
    seen = np.concatenate([np.arange(s.stop - s.start) for s in map(rec.track_slice,
                                                                     rec.agent_ids)])
    many = (rec.agent != 103) & (seen >= 30)
    np.testing.assert_allclose(rec.length[many], 4.5, atol=0.03)
    np.testing.assert_allclose(rec.width[many], 1.8, atol=0.03)
    np.testing.assert_allclose(rec.length, 4.5, atol=0.2)
    assert np.all(rec.agent_type == "vehicle")
    assert np.all(rec.lane_id == -1)


def test_fps_override(basic_csv):
    rec = read_citysim(basic_csv[0], fps=25.0)
    assert rec.fps == 25.0
    t = track(rec, 100)
    assert rec.frame_at(1.0) == 25
    # positions do not depend on fps, velocities scale with it
    assert np.median(np.hypot(t["vx"], t["vy"])) == pytest.approx(10.0 * 25 / 30, abs=0.05)


def test_straight_constant_speed_velocity(basic_csv):
    t = track(read_citysim(basic_csv[0]), 100)
    err = np.hypot(t["vx"] - 10 * np.cos(0.3), t["vy"] - 10 * np.sin(0.3))[20:]
    # full causal window (a line over 0.7 s): noise 3 cm per coordinate -> 0.03 m/s per axis
    assert np.mean(err) < 0.06
    assert abs(np.mean(t["vx"][20:]) - 10 * np.cos(0.3)) < 0.03
    assert abs(np.mean(t["vy"][20:]) - 10 * np.sin(0.3)) < 0.03
    np.testing.assert_allclose(t["heading"][20:], 0.3, atol=0.02)


def test_circle_heading_follows_tangent(basic_csv):
    t = track(read_citysim(basic_csv[0]), 101)
    phi = np.arctan2(t["y"] - 0.0, t["x"] - 50.0)
    tangent = phi + np.pi / 2
    diff = (t["heading"] - tangent + np.pi) % (2 * np.pi) - np.pi
    # a line over the last 0.7 s lags the turn by ~0.33 s x yaw rate 0.53 rad/s = 0.18 rad
    lag = 0.5 * 20 / FPS * 8.0 / 15.0
    assert np.max(np.abs(diff[20:] + lag)) < 0.03
    speed = np.hypot(t["vx"], t["vy"])
    # the chord of the arc is a bit shorter than the arc
    np.testing.assert_allclose(speed[20:], 8.0, atol=0.15)


def test_stopped_car_keeps_heading_and_zero_speed(basic_csv):
    t = track(read_citysim(basic_csv[0]), 102)
    assert np.max(np.hypot(t["vx"], t["vy"])[20:]) < 0.2  # full window: noise only
    diff = (t["heading"] - 2.0 + np.pi) % (2 * np.pi) - np.pi
    assert np.max(np.abs(diff)) < 0.05  # from head-tail, frame by frame


def test_stopped_car_without_head_tail_holds_last_moving_heading(tmp_path):
    # drives along +y for 2 s, then stands for 2 s; no head/tail/box columns
    t = np.arange(121) / FPS
    y = np.where(t < 2.0, 6.0 * t, 12.0)
    rng = np.random.default_rng(3)
    df = pd.DataFrame({
        "frameNum": np.arange(121),
        "carId": 7,
        "carCenterXft": (3.0 + rng.normal(0, 0.02, 121)) / FEET_TO_M,
        "carCenterYft": (y + rng.normal(0, 0.02, 121)) / FEET_TO_M,
    })
    rec = read_citysim(write_csv(df, tmp_path / "stop.csv"))
    tr = track(rec, 7)
    np.testing.assert_allclose(tr["heading"][20:], np.pi / 2, atol=0.05)
    assert np.all(np.hypot(tr["vx"], tr["vy"])[t > 2.8] < 0.3)
    assert np.all(np.isnan(tr["length"])) and np.all(np.isnan(tr["width"]))


def test_one_row_track_is_finite(basic_csv):
    t = track(read_citysim(basic_csv[0]), 103)
    assert t["frame"].shape == (1,)
    assert t["vx"][0] == 0.0 and t["vy"][0] == 0.0
    assert np.isfinite(t["heading"][0])
    assert t["heading"][0] == pytest.approx(1.0, abs=0.05)  # from head-tail


def test_short_track_and_gap(tmp_path):
    # a 3-row track (shorter than any window) and a track with a 1 s gap: both finite, and the
    # gap does not create a velocity spike
    t = np.arange(60) / FPS
    frames = np.concatenate([np.arange(30), np.arange(60, 90)])
    x = 10.0 * frames / FPS
    df = pd.DataFrame({
        "frameNum": np.concatenate([frames, [5, 6, 7]]),
        "carId": np.concatenate([np.full(60, 1), [2, 2, 2]]),
        "carCenterXft": np.concatenate([x, [0.0, 0.1, 0.2]]) / FEET_TO_M,
        "carCenterYft": np.concatenate([np.zeros(60), [0.0, 0.0, 0.0]]) / FEET_TO_M,
    })
    assert t.shape == (60,)
    rec = read_citysim(write_csv(df, tmp_path / "gap.csv"))
    a = track(rec, 1)
    # each run restarts the estimate: zero at its first frame, exact after
    np.testing.assert_array_equal(a["vx"][[0, 30]], 0.0)
    np.testing.assert_allclose(np.delete(a["vx"], [0, 30]), 10.0, atol=1e-6)
    b = track(rec, 2)
    np.testing.assert_allclose(b["vx"], [0.0, 3.0, 3.0], atol=1e-6)


def test_lane_id_and_gzip(tmp_path):
    tracks = [straight((0.0, 0.0), 0.0, 10.0, 2.0)]
    df = make_citysim_rows(tracks, lane_ids=[lambda xy: np.where(xy[:, 0] < 10, 3, 4)])
    df.loc[5, "laneId"] = np.nan
    path = tmp_path / "rec.csv.gz"
    df.to_csv(path, index=False)
    rec = read_citysim(path)
    assert rec.lane_id[5] == -1
    assert set(np.unique(rec.lane_id).tolist()) == {-1, 3, 4}
    assert rec.lane_id[0] == 3 and rec.lane_id[-1] == 4


def test_agent_types_filter(basic_csv):
    assert read_citysim(basic_csv[0], agent_types=("vehicle",)).num_rows > 0
    assert read_citysim(basic_csv[0], agent_types=("pedestrian",)).num_rows == 0


# ------------------------------------------------------------------------- errors
def _minimal(tmp_path, name="bad.csv"):
    df = pd.DataFrame({
        "frameNum": [0, 1, 2], "carId": [1, 1, 1],
        "carCenterXft": [0.0, 1.0, 2.0], "carCenterYft": [0.0, 0.0, 0.0],
    })
    return df, tmp_path / name


def test_missing_required_column(tmp_path):
    df, path = _minimal(tmp_path)
    df.drop(columns="carCenterYft").to_csv(path, index=False)
    with pytest.raises(ValueError, match=r"bad\.csv.*carCenterYft"):
        read_citysim(path)


def test_text_in_number_column(tmp_path):
    df, path = _minimal(tmp_path)
    df["carCenterXft"] = df["carCenterXft"].astype(object)
    df.loc[1, "carCenterXft"] = "oops"
    df.to_csv(path, index=False)
    with pytest.raises(ValueError, match=r"bad\.csv.*carCenterXft.*'oops'.*row 2"):
        read_citysim(path)


def test_text_in_optional_number_column(tmp_path):
    df, path = _minimal(tmp_path)
    df["laneId"] = ["1", "x", "2"]
    df.to_csv(path, index=False)
    with pytest.raises(ValueError, match=r"bad\.csv.*laneId.*'x'"):
        read_citysim(path)


def test_missing_value_in_required_column(tmp_path):
    df, path = _minimal(tmp_path)
    df.loc[2, "carCenterYft"] = np.nan
    df.to_csv(path, index=False)
    with pytest.raises(ValueError, match=r"bad\.csv.*carCenterYft.*row 3"):
        read_citysim(path)


def test_duplicated_rows(tmp_path):
    df, path = _minimal(tmp_path)
    pd.concat([df, df.iloc[[1]]]).to_csv(path, index=False)
    with pytest.raises(ValueError, match=r"bad\.csv.*duplicated.*frameNum=1, carId=1"):
        read_citysim(path)


def test_non_integer_frame(tmp_path):
    df, path = _minimal(tmp_path)
    df["frameNum"] = [0.0, 1.5, 2.0]
    df.to_csv(path, index=False)
    with pytest.raises(ValueError, match=r"bad\.csv.*frameNum.*integers"):
        read_citysim(path)


def test_empty_file(tmp_path):
    path = tmp_path / "empty.csv"
    path.write_text("")
    with pytest.raises(ValueError, match=r"empty\.csv.*empty"):
        read_citysim(path)


def test_header_only_file(tmp_path):
    path = tmp_path / "header.csv"
    path.write_text("frameNum,carId,carCenterXft,carCenterYft\n")
    with pytest.raises(ValueError, match=r"header\.csv.*no data rows"):
        read_citysim(path)


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"nope\.csv"):
        read_citysim(tmp_path / "nope.csv")


def test_a_row_longer_than_the_header_is_an_error(tmp_path):
    path = tmp_path / "long.csv"
    rows = [f"{f},1,{f},10" for f in range(8)]
    rows[4] += ",99"  # a field the header does not name
    path.write_text("frameNum,carId,carCenterXft,carCenterYft\n" + "\n".join(rows) + "\n")
    with pytest.raises(ValueError, match=r"long\.csv: a row has more fields than the header.*"
                                         r"4,1,4,10,99"):
        read_citysim(path)


@pytest.mark.parametrize("ids", [(1, 1 + 2**32), (-1, 2**31), (-(2**62), 2**62)])
def test_any_int64_car_ids_keep_their_own_rows(tmp_path, ids):
    # the (agent, frame) lookup key once multiplied the id by 2^32 and wrapped around
    path = tmp_path / "ids.csv"
    rows = [f"{f},{car},{f},{5 * k}" for k, car in enumerate(ids) for f in range(10)]
    path.write_text("frameNum,carId,carCenterXft,carCenterYft\n" + "\n".join(rows) + "\n")
    rec = read_citysim(path)
    xy, ok = rec.positions_at(np.array(ids), np.array([0.1, 0.2]))
    assert ok.all()
    np.testing.assert_allclose(xy[:, :, 1], [[0.0, 0.0], [5 * FEET_TO_M, 5 * FEET_TO_M]])
    scene = rec.scene_at(0.1, history_s=0.1)
    assert scene.ids.tolist() == sorted(ids)
    np.testing.assert_allclose(scene.position[:, 1], [0.0, 5 * FEET_TO_M])  # ids ascending
    assert scene.history is not None and scene.history.valid.all()
    _, found = rec.rows_at(np.array([ids[0], 12345]), np.array([0, 0]))
    assert found.tolist() == [True, False]


# ------------------------------------------------------------------------- synthetic round trip
@pytest.fixture(scope="module")
def synthetic_csv(tmp_path_factory):
    """The shipped synthetic default (or, until it ships, a short one generated here)."""
    from glk_env.data import synthetic

    try:
        return synthetic.default_recording_paths()
    except FileNotFoundError:
        out = tmp_path_factory.mktemp("synthetic")
        return synthetic.generate_default(out, seed=0, duration_s=30.0, warmup_s=10.0)


def test_synthetic_round_trip(synthetic_csv):
    csv, _ = synthetic_csv
    rec = read_citysim(csv)
    df = pd.read_csv(csv).sort_values(["carId", "frameNum"])
    assert rec.num_rows == len(df)
    np.testing.assert_allclose(rec.x, df.carCenterXft.to_numpy() * 0.3048)
    np.testing.assert_array_equal(rec.lane_id, df.laneId.to_numpy())
    # the simulator's own speed (mph) and heading (course, deg from the x axis) are recovered
    # from noisy positions alone
    speed = np.abs(df.speed.to_numpy()) * 0.44704
    err = np.abs(np.hypot(rec.vx, rec.vy) - speed)
    assert np.median(err) < 0.1
    moving = speed > 2.0
    dh = (rec.heading - np.deg2rad(df.course.to_numpy()) + np.pi) % (2 * np.pi) - np.pi
    assert np.median(np.abs(dh[moving])) < 0.02
    assert np.all(np.isfinite(rec.length)) and np.all(np.isfinite(rec.width))
    assert np.all(rec.length > rec.width)


# ------------------------------------------------------------------------- held heading
def _held_reference(values, moving, track_start, fallback):
    """Plain-loop reference of the causal per-track hold: the last moving value so far, else
    the row's own fallback."""
    out = np.zeros(len(values))
    starts = [*np.flatnonzero(track_start).tolist(), len(values)]
    for a, b in itertools.pairwise(starts):
        for i in range(a, b):
            before = [j for j in range(a, i + 1) if moving[j]]
            out[i] = values[before[-1]] if before else fallback[i]
    return out


@given(
    st.lists(st.tuples(st.booleans(), st.booleans()), min_size=1, max_size=40),
)
@settings(max_examples=60, deadline=None)
def test_held_heading_matches_reference(flags):
    moving = np.array([m for m, _ in flags])
    track_start = np.array([s for _, s in flags])
    track_start[0] = True
    values = np.linspace(-3.0, 3.0, len(flags))
    fallback = np.linspace(10.0, 20.0, len(flags))
    got = causal_heading(values, moving, track_start, fallback)
    np.testing.assert_array_equal(got, _held_reference(values, moving, track_start, fallback))


def test_stopped_at_start_has_no_heading_from_the_future(tmp_path):
    # waits 1 s, then drives along -y; and a car that never moves (no head/tail): while a car
    # has not moved yet nothing tells its heading (0), the later motion must not leak back
    t = np.arange(90) / FPS
    y = np.where(t < 1.0, 0.0, -8.0 * (t - 1.0))
    df = pd.DataFrame({
        "frameNum": np.concatenate([np.arange(90), np.arange(30)]),
        "carId": np.concatenate([np.full(90, 1), np.full(30, 2)]),
        "carCenterXft": np.zeros(120),
        "carCenterYft": np.concatenate([y, np.zeros(30)]) / FEET_TO_M,
    })
    rec = read_citysim(write_csv(df, tmp_path / "wait.csv"))
    np.testing.assert_array_equal(track(rec, 1)["heading"][:30], 0.0)
    np.testing.assert_allclose(track(rec, 1)["heading"][40:], -np.pi / 2, atol=1e-6)
    np.testing.assert_array_equal(track(rec, 2)["heading"], 0.0)


# ------------------------------------------------------------ fuzz findings (issue 18.7)
def test_headers_equal_after_stripping_are_refused_by_name(basic_csv, tmp_path):
    _, df = basic_csv
    df = df.copy()
    df["carCenterXft "] = df["carCenterXft"] + 100.0
    path = write_csv(df, tmp_path / "ambiguous.csv")
    with pytest.raises(ValueError, match=r"ambiguous\.csv: ambiguous header: columns "
                       r"\['carCenterXft', 'carCenterXft '\] are all 'carCenterXft'"):
        read_citysim(path)
    # an unused column may be doubled: nothing depends on it
    df = df.drop(columns=["carCenterXft "])
    df["carCenterX "] = df["carCenterX"]
    assert read_citysim(write_csv(df, tmp_path / "unused.csv")).num_rows == len(df)


@pytest.mark.parametrize("first", [1 << 32, (1 << 40) + 3])
def test_frames_starting_high_are_legal(basic_csv, tmp_path, first):
    path, df = basic_csv
    df = df.copy()
    df["frameNum"] = df["frameNum"] + first
    rec = read_citysim(write_csv(df, tmp_path / "high.csv"), fps=30.0)
    low = read_citysim(path, fps=30.0)
    np.testing.assert_array_equal(rec.frame, low.frame + first)
    np.testing.assert_array_equal(rec.vx, low.vx)
    xy, found = rec.positions_at(np.array([100]), np.array([first / 30.0 + 1.0]))
    assert found.all() and np.allclose(xy[0, 0], [low.x[30], low.y[30]])


def test_a_real_span_beyond_2_32_frames_is_still_refused(basic_csv, tmp_path):
    _, df = basic_csv
    df = df.copy()
    df.loc[df.index[0], "frameNum"] = 1 << 33
    with pytest.raises(ValueError, match=r"frames span .* more than 2\^32"):
        read_citysim(write_csv(df, tmp_path / "span.csv"), fps=30.0)


def test_frame_numbers_beyond_int64_name_column_and_row(basic_csv, tmp_path):
    _, df = basic_csv
    df = df.copy()
    df["frameNum"] = df["frameNum"].astype(float)
    df.loc[df.index[4], "frameNum"] = 1e19
    path = write_csv(df, tmp_path / "huge.csv", shuffle=False)
    with pytest.raises(ValueError, match=r"huge\.csv: column 'frameNum' has 1e\+19 at data "
                       r"row 5 \(line 6\), beyond the 64-bit integer range"):
        read_citysim(path, fps=30.0)


# ------------------------------------------------------------ frame rate (issue 18.1)
def _with_speed(df: pd.DataFrame, every: int) -> pd.DataFrame:
    """Every `every`-th frame of a 30 fps table, renumbered: a 30 / every fps recording, its
    `speed` column (mph) the true speed of each car."""
    out = df[df.frameNum % every == 0].copy()
    out["frameNum"] //= every
    speeds = {100: 10.0, 101: 8.0, 102: 0.0, 103: 5.0}
    out["speed"] = out["carId"].map(speeds) / 0.44704
    return out


@pytest.mark.parametrize("every", [1, 3])
def test_fps_from_the_speed_column(basic_csv, tmp_path, every):
    import warnings

    _, df = basic_csv
    path = write_csv(_with_speed(df, every), tmp_path / "speed.csv")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing to warn about: the file says it
        rec = read_citysim(path)
    assert rec.fps == 30.0 / every
    assert rec.provenance["fps_source"] == "speed column"
    speed = np.hypot(rec.vx, rec.vy)[rec.agent == 100][25:]
    np.testing.assert_allclose(np.median(speed), 10.0, atol=0.05)
    with pytest.warns(UserWarning, match=rf"fps={30 // every + 5}.*speed column says "
                      rf"{30 // every:g} fps"):
        wrong = read_citysim(path, fps=30.0 / every + 5)
    assert wrong.fps == 30.0 / every + 5 and wrong.provenance["fps_source"] == "given"


def test_fps_from_a_time_column(basic_csv, tmp_path):
    _, df = basic_csv
    df = df.drop(columns=["speed"]).copy()
    df["timestamp_ms"] = df["frameNum"] * 40.0  # 25 fps
    rec = read_citysim(write_csv(df, tmp_path / "time.csv"))
    assert rec.fps == 25.0
    assert rec.provenance["fps_source"] == "time column 'timestamp_ms'"


def test_no_rate_in_the_file_warns_and_assumes_30(basic_csv, tmp_path):
    _, df = basic_csv
    path = write_csv(df.drop(columns=["speed"]), tmp_path / "plain.csv")
    with pytest.warns(UserWarning, match=r"plain\.csv: the file states no frame rate.*assuming "
                      r"30 fps"):
        rec = read_citysim(path)
    assert rec.fps == 30.0 and rec.provenance["fps_source"] == "assumed"
    # a speed column that measures something else (here a constant) is not believed
    with pytest.warns(UserWarning, match=r"no frame rate|no common frame rate"):
        assert read_citysim(basic_csv[0]).fps == 30.0


def test_dataset_estimator_takes_speed_and_course(basic_csv, tmp_path):
    _, df = basic_csv
    df = _with_speed(df, 1)
    df["course"] = np.degrees(0.3)
    rec = read_citysim(write_csv(df, tmp_path / "own.csv"), estimator="dataset")
    t = track(rec, 100)
    np.testing.assert_allclose(t["vx"], 10.0 * np.cos(0.3), atol=1e-9)
    np.testing.assert_allclose(t["heading"], 0.3, atol=1e-12)
    assert rec.provenance["estimator"] == "dataset"
    with pytest.raises(ValueError, match=r"estimator 'dataset' needs the file's own"):
        read_citysim(write_csv(df.drop(columns=["course"]), tmp_path / "no.csv"),
                     estimator="dataset")
