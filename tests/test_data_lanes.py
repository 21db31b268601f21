"""glk-lanes/1 files (round trip, every malformed case), lanes derived from tracks, and
`load_recording`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import AV2_SCENARIO
from test_data_citysim import make_citysim_rows, write_csv

from glk_env.data import (
    lanes_from_tracks,
    load_recording,
    read_av2,
    read_citysim,
    read_lanes,
    write_lanes,
)
from glk_env.data.lanes_from_tracks import resample_by_arc_length, track_paths
from glk_env.data.recording import Recording
from glk_env.geometry.lane_map import DEFAULT_LANE_WIDTH, LaneMap

# ------------------------------------------------------------------------- glk-lanes/1


def sample_map() -> LaneMap:
    return LaneMap.from_polylines(
        [[[0.0, 0.0], [10.0, 0.0]], [[10.0, 0.0], [20.0, 0.5], [30.25, 1.0 / 3.0]], [[5, 5]]],
        ids=["a1", "a2", "solo"],
        widths=[3.0, None, 2.5],
        successors={"a1": ["a2"]},
    )


def test_round_trip(tmp_path):
    m = sample_map()
    path = write_lanes(m, tmp_path / "m.lanes.json", extra={"source": "test"},
                       lane_extra={"a1": {"zone": 3}})
    doc = json.loads(path.read_text())
    assert doc["format"] == "glk-lanes/1" and doc["units"] == "m" and doc["source"] == "test"
    assert doc["lanes"][0]["zone"] == 3
    back = read_lanes(path)
    assert back.ids == m.ids
    np.testing.assert_array_equal(back.vertices, m.vertices)  # exact: JSON floats round-trip
    np.testing.assert_array_equal(back.offsets, m.offsets)
    np.testing.assert_array_equal(back.widths, [3.0, DEFAULT_LANE_WIDTH, 2.5])
    assert back.successors == ((1,), (), ())


def test_optional_fields_and_extra_keys(tmp_path):
    path = tmp_path / "x.json"
    path.write_text(json.dumps({"format": "glk-lanes/1", "lanes": [
        {"id": 7, "centerline": [[0, 0], [1, 1]], "zone": 4, "name": "o0>ir0>0"},
    ]}))
    m = read_lanes(path)
    assert m.ids == ("7",) and m.widths[0] == DEFAULT_LANE_WIDTH and m.successors == ((),)


def test_feet_are_converted(tmp_path):
    path = tmp_path / "ft.json"
    path.write_text(json.dumps({"format": "glk-lanes/1", "units": "ft", "lanes": [
        {"id": "a", "centerline": [[0, 0], [10, 0]], "width": 12},
    ]}))
    m = read_lanes(path)
    np.testing.assert_allclose(m.vertices, [[0, 0], [3.048, 0]])
    assert m.widths[0] == pytest.approx(12 * 0.3048)


def _doc(**over):
    doc = {"format": "glk-lanes/1", "units": "m", "lanes": [
        {"id": "a1", "centerline": [[0, 0], [1, 0]], "successors": ["a2"]},
        {"id": "a2", "centerline": [[1, 0], [2, 0]]},
    ]}
    doc.update(over)
    return doc


def _lane(k, **over):
    doc = _doc()
    doc["lanes"][k].update(over)
    for key in [key for key, v in over.items() if v is _DROP]:
        del doc["lanes"][k][key]
    return doc


_DROP = object()

MALFORMED = {
    "wrong format": (_doc(format="glk-lanes/2"), r"format"),
    "missing format": ({"lanes": []}, r"format"),
    "units": (_doc(units="km"), r"units.*'km'"),
    "lanes not a list": (_doc(lanes={"a1": {}}), r"'lanes' must be a list"),
    "lane not an object": (_doc(lanes=[[0, 0]]), r"lane 0 must be an object"),
    "no id": (_lane(1, id=_DROP), r"lane 1 has no valid 'id'"),
    "no centerline": (_lane(1, centerline=_DROP), r"lane 1 \(id 'a2'\) has no 'centerline'"),
    "empty centerline": (_lane(0, centerline=[]), r"lane 0 \(id 'a1'\).*centerline"),
    "3-d points": (_lane(0, centerline=[[0, 0, 0]]), r"lane 0 \(id 'a1'\).*\[x, y\]"),
    "text coordinate": (_lane(1, centerline=[[0, "a"]]), r"lane 1 \(id 'a2'\).*finite"),
    "bad width": (_lane(1, width=-1), r"lane 1 \(id 'a2'\).*width"),
    "duplicated id": (_lane(1, id="a1"), r"lane 1 \(id 'a1'\) duplicates.*lane 0"),
    "unknown successor": (_lane(0, successors=["zz"]), r"lane 0 \(id 'a1'\).*unknown successor"),
    "successors not a list": (_lane(0, successors="a2"), r"lane 0 \(id 'a1'\).*successors"),
    "successor far away": (_lane(1, centerline=[[30, 0], [40, 0]]),
                           r"lane 'a1' ends 29 m from the start of its successor 'a2'"),
    "open lane as its own successor": (_lane(1, successors=["a2"], centerline=[[1, 0], [5, 0]]),
                                       r"continues into itself only when closed"),
}


@pytest.mark.parametrize("case", list(MALFORMED), ids=list(MALFORMED))
def test_malformed(tmp_path, case):
    doc, pattern = MALFORMED[case]
    path = tmp_path / "bad.lanes.json"
    path.write_text(json.dumps(doc).replace("NaN", "null"))
    with pytest.raises(ValueError, match=r"bad\.lanes\.json.*" + pattern):
        read_lanes(path)


def test_invalid_json_and_missing_file(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text('{"format": "glk-lanes/1", "lanes": [')
    with pytest.raises(ValueError, match=r"broken\.json.*JSON"):
        read_lanes(path)
    path.write_text('["glk-lanes/1"]')
    with pytest.raises(ValueError, match=r"broken\.json.*object"):
        read_lanes(path)
    with pytest.raises(FileNotFoundError, match=r"nothere\.json"):
        read_lanes(tmp_path / "nothere.json")


def test_write_refuses_reserved_keys(tmp_path):
    with pytest.raises(ValueError, match="reserved"):
        write_lanes(sample_map(), tmp_path / "x.json", extra={"lanes": []})
    with pytest.raises(ValueError, match="reserved"):
        write_lanes(sample_map(), tmp_path / "x.json", lane_extra={"a1": {"width": 1}})
    with pytest.raises(ValueError, match="unknown lanes"):
        write_lanes(sample_map(), tmp_path / "x.json", lane_extra={"zz": {"zone": 1}})


# ------------------------------------------------------------------------- lanes from tracks


def polyline(*parts: np.ndarray) -> np.ndarray:
    return np.concatenate(parts, axis=0)


def line(p0, p1, step=0.5):
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    n = max(2, int(np.ceil(np.hypot(*(p1 - p0)) / step)) + 1)
    return p0 + np.linspace(0, 1, n)[:, None] * (p1 - p0)


def circle(center, radius, phi0, phi1, step=0.5):
    n = max(2, int(np.ceil(abs(phi1 - phi0) * radius / step)) + 1)
    phi = np.linspace(phi0, phi1, n)
    return np.asarray(center) + radius * np.stack([np.cos(phi), np.sin(phi)], axis=1)


# True lanes (m): a straight east-bound crossing, a left turn sharing its entry, and a
# west-bound straight lane.
STRAIGHT = line((0, 0), (80, 0))
LEFT = polyline(line((0, 0), (30, 0))[:-1], circle((30, 20), 20, -np.pi / 2, 0)[:-1],
                line((50, 20), (50, 50)))
WEST = line((80, 6), (0, 6))


def zone_straight(xy):
    return np.where(xy[:, 0] < 30, 1, np.where(xy[:, 0] < 50, 2, 3))


def zone_left(xy):
    return np.where(xy[:, 0] < 30, 1, np.where(xy[:, 1] < 20, 5, 6))


def zone_west(xy):
    return np.full(xy.shape[0], 7)


def along(path, speed, offset, s0=0.0, s1=0.0):
    """A track on `path` at constant speed, shifted laterally by `offset` m, starting s0 m
    after the path start and ending s1 m before its end."""
    dense = resample_by_arc_length(path, 2000)
    step = np.hypot(*np.diff(dense, axis=0).T)
    cum = np.concatenate([[0], np.cumsum(step)])
    tangent = np.gradient(dense, axis=0)
    heading_dense = np.unwrap(np.arctan2(tangent[:, 1], tangent[:, 0]))
    duration = (cum[-1] - s0 - s1) / speed

    def f(t):
        s = s0 + speed * t
        hd = np.interp(s, cum, heading_dense)
        xy = np.stack([np.interp(s, cum, dense[:, 0]), np.interp(s, cum, dense[:, 1])], axis=1)
        normal = np.stack([-np.sin(hd), np.cos(hd)], axis=1)
        return xy + offset * normal, hd

    return f, duration


def distance_to(points: np.ndarray, target: np.ndarray) -> np.ndarray:
    """`[P]` distance of points to the polyline `target [K, 2]` (closed form per segment)."""
    a, b = target[:-1], target[1:]
    ab = b - a
    t = np.clip(np.einsum("pkc,kc->pk", points[:, None] - a[None], ab)
                / np.sum(ab * ab, axis=1), 0, 1)
    return np.linalg.norm(points[:, None] - (a[None] + t[..., None] * ab[None]), axis=2).min(1)


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    rng = np.random.default_rng(5)
    tracks, zones = [], []
    for path, zone in ((STRAIGHT, zone_straight), (LEFT, zone_left), (WEST, zone_west)):
        for _ in range(5):
            tracks.append(along(path, rng.uniform(8, 12), rng.normal(0, 0.15),
                                rng.uniform(0, 2), rng.uniform(0, 2)))
            zones.append(zone)
    # a parked car and a lone car on a path nobody else takes
    tracks.append((lambda t: (np.tile([40.0, -8.0], (t.size, 1)), np.zeros(t.size)), 5.0))
    zones.append(lambda xy: np.full(xy.shape[0], 9))
    tracks.append(along(line((0, 30), (40, 30)), 10.0, 0.0))
    zones.append(lambda xy: np.full(xy.shape[0], 11))
    # two cars seen only on the entry zone (the recording ends): a sub-path of "1-2-3"
    for _ in range(2):
        tracks.append(along(line((0, 0), (25, 0)), 10.0, rng.normal(0, 0.15)))
        zones.append(zone_straight)
    df = make_citysim_rows(tracks, noise_m=0.05, seed=2, lane_ids=zones,
                           start_frames=rng.integers(0, 300, len(tracks)))
    # a one-frame zone flicker on the first track, at a zone border
    first = np.flatnonzero(df.carId.to_numpy() == 100)
    df.loc[first[100], "laneId"] = 2
    path = write_csv(df, tmp_path_factory.mktemp("gen") / "gen.csv")
    return path, read_citysim(path)


def assert_recovers(lane: np.ndarray, truth: np.ndarray, tol: float = 0.15) -> None:
    """Mean distance recovered <-> true below `tol` m both ways, max below 3 tol."""
    there = distance_to(lane, truth)  # recovered -> true
    back = distance_to(truth, lane)  # true -> recovered (the lane covers the path)
    assert there.mean() < tol, there.mean()
    assert there.max() < 3 * tol, there.max()
    assert back.mean() < tol, back.mean()


def test_lanes_from_zone_sequences(generated):
    _, rec = generated
    lanes = lanes_from_tracks(rec)
    # the flicker (one frame of zone 2) does not create a path "1-2-1-2-3"; the parked car and
    # the lone car are dropped
    assert set(lanes.ids) == {"1-2-3", "1-5-6", "7"}
    for lane_id, truth in (("1-2-3", STRAIGHT), ("1-5-6", LEFT), ("7", WEST)):
        cl = lanes.centerline(lanes.index_of(lane_id))
        assert cl.shape[0] > 90
        assert_recovers(cl, truth)
    assert lanes.successors == ((), (), ())
    np.testing.assert_array_equal(lanes.widths, DEFAULT_LANE_WIDTH)


def test_lanes_from_entry_exit_clusters(generated):
    _, rec = generated
    lanes = lanes_from_tracks(rec, use_lane_id=False, width=3.2)
    assert lanes.num_lanes == 3
    np.testing.assert_array_equal(lanes.widths, 3.2)
    for truth in (STRAIGHT, LEFT, WEST):
        best = min(range(3), key=lambda k: distance_to(lanes.centerline(k), truth).mean())
        assert_recovers(lanes.centerline(best), truth)


def test_plain_average_is_the_papers_method(generated):
    _, rec = generated
    plain = lanes_from_tracks(rec, refine_iterations=0)
    cl = plain.centerline(plain.index_of("1-5-6"))
    assert_recovers(cl, LEFT, tol=0.5)  # close, though tracks starting apart cut corners


def test_min_tracks_and_degenerate(generated):
    _, rec = generated
    lanes = lanes_from_tracks(rec, min_tracks=1)
    assert "11" in lanes.ids and "9" not in lanes.ids  # lone car kept, parked car never
    assert "1" not in lanes.ids
    assert "1" in lanes_from_tracks(rec, drop_subpaths=False).ids
    assert lanes_from_tracks(rec, use_lane_id=False, drop_subpaths=False).num_lanes == 4
    assert lanes_from_tracks(rec, min_tracks=10).num_lanes == 0
    assert lanes_from_tracks(rec, agent_types=("pedestrian",)).num_lanes == 0
    with pytest.raises(ValueError, match="resample_points"):
        lanes_from_tracks(rec, resample_points=1)
    one = resample_by_arc_length(np.array([[1.0, 2.0]]), 5)
    np.testing.assert_array_equal(one, np.tile([1.0, 2.0], (5, 1)))


def test_successors_link_split_paths(tmp_path):
    # one straight road seen as two paths (tracks cut at x = 40): the halves are linked
    rng = np.random.default_rng(0)
    first, second = line((0, 0), (40, 0)), line((40, 0), (80, 0))
    tracks = [along(p, 10.0, rng.normal(0, 0.1)) for p in (first, second) for _ in range(3)]
    rec = read_citysim(write_csv(make_citysim_rows(tracks, noise_m=0.03), tmp_path / "r.csv"))
    lanes = lanes_from_tracks(rec, use_lane_id=False)
    assert lanes.num_lanes == 2
    a = int(np.argmin([lanes.centerline(k)[0, 0] for k in range(2)]))
    assert lanes.successors[a] == (1 - a,)
    assert lanes.successors[1 - a] == ()


@pytest.mark.parametrize("spacing_m", [0.0, 1.0])
def test_opposite_directions_on_one_line_are_two_lanes(tmp_path, spacing_m):
    # a two-way road whose centre lines (nearly) coincide: averaging the two directions
    # cancelled them out into one zero-length lane
    rng = np.random.default_rng(1)
    east, west = line((0, 0), (80, 0)), line((80, spacing_m), (0, spacing_m))
    tracks = [along(p, 10.0, rng.normal(0, 0.05)) for p in (east, west) for _ in range(3)]
    rec = read_citysim(write_csv(make_citysim_rows(tracks, noise_m=0.03), tmp_path / "two.csv"))
    lanes = lanes_from_tracks(rec, use_lane_id=False)
    assert lanes.num_lanes == 2
    for truth in (east, west):
        # the lane driven the same way: it starts where the truth starts
        best = min(range(2), key=lambda k: float(np.hypot(*(lanes.centerline(k)[0]
                                                                - truth[0]))))
        assert np.hypot(*(lanes.centerline(best)[0] - truth[0])) < 5.0
        assert np.hypot(*(lanes.centerline(best)[-1] - truth[-1])) < 5.0
        assert_recovers(lanes.centerline(best), truth)


def test_partial_tracks_support_but_do_not_make_lanes(tmp_path):
    # one complete east-bound car and two seen only in part (already on the road at the
    # start, still on it at the end): not a lane of their own, but support for the path
    rng = np.random.default_rng(3)
    south = line((80, -6), (0, -6))
    tracks = [along(STRAIGHT, 10.0, 0.0)]
    tracks += [along(STRAIGHT, 10.0, rng.normal(0, 0.1), s0=30.0),
               along(STRAIGHT, 10.0, rng.normal(0, 0.1), s1=35.0)]
    tracks += [along(path, rng.uniform(8, 12), rng.normal(0, 0.1))
               for path, n in ((LEFT, 3), (WEST, 2), (south, 2)) for _ in range(n)]
    rec = read_citysim(write_csv(make_citysim_rows(tracks, noise_m=0.05, seed=4),
                                 tmp_path / "partial.csv"))
    lanes = lanes_from_tracks(rec, use_lane_id=False)
    assert lanes.num_lanes == 4
    for truth in (STRAIGHT, LEFT, WEST, south):
        best = min(range(4), key=lambda k: distance_to(lanes.centerline(k), truth).mean())
        assert_recovers(lanes.centerline(best), truth)
    # the straight path has 3 tracks (1 complete + 2 partial)
    assert lanes_from_tracks(rec, use_lane_id=False, min_tracks=3).num_lanes == 2
    # partial tracks kept apart: the straight path has 1 track, each partial one its own
    assert lanes_from_tracks(rec, use_lane_id=False, drop_subpaths=False).num_lanes == 3
    assert lanes_from_tracks(rec, use_lane_id=False, drop_subpaths=False,
                             min_tracks=1).num_lanes == 6


# ------------------------------------------------------------------------- load_recording


def test_load_recording_derives_lanes(generated):
    path, _ = generated
    with pytest.warns(UserWarning, match=r"gen\.csv: lanes derived from the very tracks being "
                      r"scored: this flatters every lane model"):
        rec = load_recording(path)
    assert rec.lanes is not None and set(rec.lanes.ids) == {"1-2-3", "1-5-6", "7"}
    assert rec.provenance["lanes_source"] == "derived from the scored tracks"
    assert rec.provenance["lanes_from_scored_tracks"] is True
    assert rec.fps == 30.0
    assert load_recording(path, fps=15.0).fps == 15.0


def test_lanes_from_another_recording(generated, tmp_path):
    path, _ = generated
    other = tmp_path / "other.csv"
    other.write_bytes(Path(path).read_bytes())
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=".*very tracks being scored.*")
        rec = load_recording(path, lanes_from=other)
    assert set(rec.lanes.ids) == {"1-2-3", "1-5-6", "7"}
    assert rec.provenance["lanes_source"] == f"derived from the tracks of {other.name}"
    assert "lanes_from_scored_tracks" not in rec.provenance


def test_lanes_from_the_first_part_only(generated):
    path, _ = generated
    full = load_recording(path, lanes="from_tracks")
    rec = load_recording(path, lanes_split=0.5)
    split = rec.provenance["lanes_split_s"]
    assert split == pytest.approx(full.start_time + 0.5 * full.duration)
    want = lanes_from_tracks(full.select_time(full.start_time, split))
    assert rec.lanes.ids == want.ids
    for k in range(want.num_lanes):
        np.testing.assert_array_equal(rec.lanes.centerline(k), want.centerline(k))
    assert "time split 0.5" in rec.provenance["lanes_source"]
    with pytest.raises(ValueError, match=r"lanes_split must be a fraction in \(0, 1\)"):
        load_recording(path, lanes_split=1.0)
    with pytest.raises(ValueError, match="at most one of lanes, lanes_from and lanes_split"):
        load_recording(path, lanes="from_tracks", lanes_split=0.5)


def test_lanes_json_with_a_bom_reads_like_without(tmp_path):
    m = sample_map()
    plain = write_lanes(m, tmp_path / "plain.lanes.json")
    bom = tmp_path / "bom.lanes.json"
    bom.write_bytes(b"\xef\xbb\xbf" + plain.read_bytes())
    a, b = read_lanes(plain), read_lanes(bom)
    assert a.ids == b.ids
    for k in range(a.num_lanes):
        np.testing.assert_array_equal(a.centerline(k), b.centerline(k))


def test_load_recording_lanes_argument(generated, tmp_path):
    path, _ = generated
    m = sample_map()
    assert load_recording(path, lanes=m).lanes is m
    lanes_path = write_lanes(m, tmp_path / "given.lanes.json")
    assert load_recording(path, lanes=lanes_path).lanes.ids == m.ids
    assert load_recording(path, lanes=str(lanes_path)).lanes.ids == m.ids


def test_load_recording_sidecar(generated, tmp_path):
    path, _ = generated
    csv = tmp_path / "site.csv"
    csv.write_bytes(Path(path).read_bytes())
    write_lanes(sample_map(), tmp_path / "site.lanes.json")
    assert load_recording(csv).lanes.ids == sample_map().ids
    derived = load_recording(csv, lanes="from_tracks")
    assert set(derived.lanes.ids) == {"1-2-3", "1-5-6", "7"}


def test_load_recording_av2():
    scenario = AV2_SCENARIO
    rec = load_recording(scenario)
    direct = read_av2(scenario)
    assert rec.num_rows == direct.num_rows and rec.lanes.ids == direct.lanes.ids
    assert load_recording(scenario, agent_types=None).agent_ids.shape == (32,)
    assert load_recording(scenario, agent_types=("pedestrian",)).agent_ids.shape == (12,)
    with pytest.raises(ValueError, match="10 Hz"):
        load_recording(scenario, fps=30.0)


def test_load_recording_errors(tmp_path):
    bad = tmp_path / "rec.txt"
    bad.write_text("x")
    with pytest.raises(ValueError, match=r"rec\.txt.*\.csv"):
        load_recording(bad)
    with pytest.raises(FileNotFoundError, match=r"missing\.csv"):
        load_recording(tmp_path / "missing.csv")


# ------------------------------------------------------------------------- synthetic default
@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    """The shipped synthetic default (or, until it ships, a short one generated here)."""
    from glk_env.data import synthetic

    try:
        csv, lanes = synthetic.default_recording_paths()
    except FileNotFoundError:
        out = tmp_path_factory.mktemp("synthetic")
        csv, lanes = synthetic.generate_default(out, seed=0, duration_s=40.0, warmup_s=10.0)
    return csv, lanes, read_citysim(csv), read_lanes(lanes)


def test_synthetic_lanes_are_recovered(synthetic):
    """Derived centre lines lie on the true lanes of their zone sequence (mean 0.15 m), and
    follow each true lane as closely as the simulated cars do, which drive up to ~1 m inside
    the centre line in turns: median distance at most the cars' median + 0.15 m with 400
    points per path, + 1 m with the paper's 100 points (over ~200 m paths the Savitzky-Golay
    window of 21 points spans ~40 m and rounds the turns further)."""
    _, _, rec, truth = synthetic
    xy = np.stack([rec.x, rec.y], axis=1)
    for kwargs, max_tol, extra in (({}, 2.0, 1.0), ({"resample_points": 400}, 1.0, 0.15)):
        derived = lanes_from_tracks(rec, **kwargs)
        assert derived.num_lanes >= 4
        covered = set()
        for k, lane_id in enumerate(derived.ids):
            zones = lane_id.split("-")
            covered.update(zones)
            cl = derived.centerline(k)
            d = np.min([distance_to(cl, truth.centerline(truth.index_of(z))) for z in zones],
                       axis=0)
            assert d.mean() < 0.15, (lane_id, d.mean())
            assert d.max() < max_tol, (lane_id, d.max())
        # median: the true lanes extend beyond where the cars spawn and are removed
        for z in covered:
            tl = truth.centerline(truth.index_of(z))
            d = np.min([distance_to(tl, c) for c in derived.centerlines()], axis=0)
            cars = np.median(distance_to(xy[rec.lane_id == int(z)][::10], tl))
            assert np.median(d) < cars + extra, (z, np.median(d), cars)


def test_load_recording_uses_synthetic_sidecar(synthetic):
    csv, _, _, truth = synthetic
    rec = load_recording(csv)
    assert rec.lanes is not None and rec.lanes.ids == truth.ids
    np.testing.assert_array_equal(rec.lanes.vertices, truth.vertices)


def without_lane_id(rec: Recording) -> Recording:
    return Recording.from_columns(rec.name, rec.fps, rec.frame, rec.agent, rec.x, rec.y,
                                  rec.vx, rec.vy, rec.heading, rec.length, rec.width,
                                  rec.agent_type, lane_id=None)


def true_movements(rec: Recording, truth: LaneMap, min_tracks: int = 2):
    """The movements through the intersection (zone sequences entry, connector, exit) that any
    car follows, as {sequence: true route (the zones' centre lines concatenated)}; the
    sequences that at least `min_tracks` complete cars (not on the road at the recording's
    first or last frame) follow; the complete cars' rows."""
    agents, seqs = track_paths(rec, np.arange(rec.num_rows))
    first, last = rec.first_time(agents), rec.last_time(agents)
    complete = (first > rec.start_time) & (last < rec.end_time)
    count: dict[tuple[int, ...], int] = {}
    for seq, ok in zip(seqs, complete, strict=True):
        if len(seq) == 3:
            count[seq] = count.get(seq, 0) + int(ok)
    routes = {seq: np.concatenate([truth.centerline(truth.index_of(str(z)))[1 if i else 0:]
                                   for i, z in enumerate(seq)])  # joins: no repeated point
              for seq in count}
    required = {seq for seq, n in count.items() if n >= min_tracks}
    return routes, required, np.isin(rec.agent, agents[complete])


def assert_covers_movements(lanes: LaneMap, routes: dict, required: set,
                            on_route_m: float = 0.15, along_route_m: float = 0.5) -> None:
    """Every derived lane lies on a true route (mean distance below `on_route_m`, max 2 m),
    no two on the same one, and every required route has a derived lane whose mean distance
    over the route where cars drive (the true lanes run 5 m beyond the spawn and removal
    points) is below `along_route_m`."""
    seqs = list(routes)
    on = np.array([[distance_to(lanes.centerline(k), routes[q]).mean() for q in seqs]
                   for k in range(lanes.num_lanes)])  # [lanes, routes]
    route_of = np.argmin(on, axis=1)
    for k, j in enumerate(route_of):
        assert on[k, j] < on_route_m, (lanes.ids[k], seqs[j], on[k, j])
        assert distance_to(lanes.centerline(k), routes[seqs[j]]).max() < 2.0
    assert len(set(route_of.tolist())) == lanes.num_lanes  # one lane per movement
    for seq in required:
        hits = np.flatnonzero(route_of == seqs.index(seq))
        assert hits.size == 1, (seq, "not found")
        inner = routes[seq][np.abs(routes[seq]).max(axis=1) <= 105.0]
        back = distance_to(inner, lanes.centerline(int(hits[0]))).mean()
        assert back < along_route_m, (seq, back)


def test_synthetic_lanes_without_lane_id(synthetic):
    """Without laneId, the derived lanes are the true movements: a lane for every (entry,
    exit) movement that at least min_tracks complete cars follow, on its true route, none
    elsewhere, and every complete car drives within 1.5 m of a derived lane (cars cut turns
    by up to ~1 m)."""
    _, _, rec, truth = synthetic
    routes, required, complete_rows = true_movements(rec, truth)
    assert len(required) >= 4
    lanes = lanes_from_tracks(without_lane_id(rec))
    assert len(required) <= lanes.num_lanes <= len(routes)
    assert_covers_movements(lanes, routes, required)
    cars = np.stack([rec.x, rec.y], axis=1)[complete_rows][::5]
    d = np.min([distance_to(cars, c) for c in lanes.centerlines()], axis=0)
    assert d.max() < 1.5, d.max()
    # the zones give the same lanes
    zoned = lanes_from_tracks(rec)
    for k in range(zoned.num_lanes):
        nearest = min(distance_to(zoned.centerline(k), c).mean() for c in lanes.centerlines())
        assert nearest < 0.15, (zoned.ids[k], nearest)


def test_synthetic_lanes_without_lane_id_short(synthetic):
    """The first 60 s (cars already on the road at the start and still on it at the end,
    some movements with one complete car): every lane the zones give is found too (the
    entry/exit clustering of tracks found 2 of their 4), and every derived lane lies on a
    true movement."""
    _, _, rec, truth = synthetic
    short = rec.select_time(rec.start_time, rec.start_time + 60.0)
    zoned = lanes_from_tracks(short)
    assert zoned.num_lanes >= 3
    lanes = lanes_from_tracks(without_lane_id(short))
    assert lanes.num_lanes >= zoned.num_lanes
    for k, lane_id in enumerate(zoned.ids):
        cl = zoned.centerline(k)
        nearest = min(distance_to(cl, c).mean() for c in lanes.centerlines())
        assert nearest < 0.15, (lane_id, nearest)
    routes, required, _ = true_movements(short, truth)
    assert_covers_movements(lanes, routes, required)


def test_a_map_without_usable_lanes_warns_that_lane_models_are_cv(tmp_path):
    from glk_env.data.io import load_recording

    csv = tmp_path / "rec.csv"
    csv.write_text("frameNum,carId,carCenterXft,carCenterYft\n"
                   + "".join(f"{f},1,{f},0\n" for f in range(40)))
    lanes = tmp_path / "rec.lanes.json"
    lanes.write_text(json.dumps({"format": "glk-lanes/1", "lanes": []}))
    with pytest.warns(UserWarning, match=r"rec\.csv: its lane map has no lane with two or more"):
        rec = load_recording(csv)
    assert rec.lanes is not None and rec.lanes.num_segments == 0
