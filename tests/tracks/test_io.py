import json
import math

import numpy as np
import pytest

from racing.tracks.catalog import resolve_track, shipped_tracks
from racing.tracks.errors import TrackError
from racing.tracks.geometry import fit_widths_to_turns
from racing.tracks.io import load_track, read_racetrack_csv, read_track_spec, write_track_spec
from tests.conftest import REAL_TRACKS, circle_track_dict


def test_circle_geometry(circle_track_file):
    track = load_track(circle_track_file)
    assert track.length_m == pytest.approx(2 * math.pi * 200.0, rel=1e-3)
    assert np.allclose(track.curvature, 1 / 200.0, rtol=0.02)
    assert track.direction == "anticlockwise"
    assert np.allclose(np.diff(track.s_m), track.length_m / track.n_points, rtol=0.01)
    left, right = track.edges()
    assert np.allclose(np.linalg.norm(left, axis=1), 194.0, atol=0.05)
    assert np.allclose(np.linalg.norm(right, axis=1), 206.0, atol=0.05)


def test_clockwise_direction(write_track):
    assert load_track(write_track(circle_track_dict(clockwise=True))).direction == "clockwise"


def mutate(data, **changes):
    data = json.loads(json.dumps(data))
    data.update(changes)
    return data


BAD_INPUTS = [
    (dict(centerline_m=[[0, 0], [10, 0], [10, 10]]), "at least 4 distinct points"),
    (dict(width_left_m=0), "left width must be 1 to 50 m, but is 0 m"),
    (dict(width_right_m=-3), "right width must be 1 to 50 m, but is -3 m"),
    (dict(width_left_m=1e-9), "left width must be 1 to 50 m"),
    (dict(width_right_m=1e9), "right width must be 1 to 50 m"),
    (dict(width_left_m=10**400), "width_left_m is NaN or infinite"),
    (dict(centerline_m=(np.array(circle_track_dict()["centerline_m"]) + 1e12).tolist()),
     r"point 0 \(1e\+12, 1e\+12\) m is more than 25000 m from the origin"),
    (dict(width_left_m="wide"), "width_left_m is not a number"),
    (dict(split="holdout"), "split must be one of"),
    (dict(version=7), "unsupported format version"),
]


@pytest.mark.parametrize("changes, message", BAD_INPUTS)
def test_bad_values_rejected(write_track, changes, message):
    path = write_track(mutate(circle_track_dict(), **changes))
    with pytest.raises(TrackError, match=message) as err:
        load_track(path)
    assert str(path) in str(err.value)


def test_non_numeric_point(write_track):
    data = circle_track_dict()
    data["centerline_m"][5][1] = "abc"
    with pytest.raises(TrackError, match=r"centerline_m\[5\]\[1\] is not a number"):
        load_track(write_track(data))


def test_nan_and_inf(write_track, tmp_path):
    data = circle_track_dict()
    text = json.dumps(data).replace(str(data["centerline_m"][3][0]), "NaN", 1)
    path = tmp_path / "nan.json"
    path.write_text(text)
    with pytest.raises(TrackError, match="NaN or infinite"):
        load_track(path)
    csv = tmp_path / "inf.csv"
    csv.write_text("# x_m,y_m,w_tr_right_m,w_tr_left_m\n0,0,5,5\n10,0,inf,5\n10,10,5,5\n0,10,5,5\n")
    with pytest.raises(TrackError, match="line 3: w_tr_right_m is NaN or infinite"):
        load_track(csv)


def test_open_loop(write_track):
    data = circle_track_dict()
    data["centerline_m"] = data["centerline_m"][:50]
    with pytest.raises(TrackError, match="does not close"):
        load_track(write_track(data))


def test_fold_over(write_track):
    with pytest.raises(TrackError, match="fold over themselves"):
        load_track(write_track(circle_track_dict(radius_m=20.0, half_width_m=25.0)))


def test_self_crossing_figure_eight(write_track):
    t = np.linspace(0, 2 * np.pi, 80, endpoint=False)
    points = np.stack([400 * np.sin(t), 200 * np.sin(2 * t)], axis=1)
    data = mutate(circle_track_dict(), centerline_m=points.tolist())
    with pytest.raises(TrackError, match="centre line crosses itself"):
        load_track(write_track(data))


def test_overlapping_sections(write_track):
    # a dumbbell whose waist brings two sections closer than the road is wide, with gentle turns
    t = np.linspace(0, 2 * np.pi, 120, endpoint=False)
    points = np.stack([400 * np.cos(t), np.sin(t) * (200 * np.cos(t) ** 2 + 5)], axis=1)
    data = mutate(circle_track_dict(), centerline_m=points.tolist(), width_left_m=6.0, width_right_m=6.0)
    with pytest.raises(TrackError, match="edges cross"):
        load_track(write_track(data))


@pytest.mark.slow
def test_invalid_json_and_missing_file(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(TrackError, match="not valid JSON"):
        load_track(bad)
    with pytest.raises(TrackError, match="no such track file"):
        load_track(tmp_path / "missing.json")
    with pytest.raises(TrackError, match="no such track; shipped tracks are"):
        resolve_track("atlantis")
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(TrackError, match="deep.json: is not a track file: its JSON is nested too deep"):
        load_track(deep)


def test_suzuka_rejected_as_figure_eight():
    with pytest.raises(TrackError, match="Suzuka.csv: the centre line crosses itself"):
        load_track(REAL_TRACKS / "Suzuka.csv")


@pytest.mark.slow
@pytest.mark.parametrize("name", ["Monza", "Norisring", "Silverstone", "Spa", "Spielberg"])
def test_real_circuits_import(name, tmp_path):
    source = REAL_TRACKS / f"{name}.csv"
    spec, _ = fit_widths_to_turns(read_racetrack_csv(source), source)
    out = tmp_path / f"{name}.json"
    write_track_spec(spec, out)
    track = load_track(out)
    assert 2000 < track.length_m < 7500
    assert "LGPL" in track.provenance


def test_round_trip_preserves_geometry(tmp_path):
    original = resolve_track("switchback")
    out = tmp_path / "copy.json"
    write_track_spec(original.spec, out)
    copy = load_track(out)
    assert copy.length_m == pytest.approx(original.length_m, rel=1e-6)
    assert read_track_spec(out).name == "Switchback"


@pytest.mark.slow
def test_shipped_tracks_meet_the_brief():
    tracks = {t.name: t for t in shipped_tracks()}
    for name in ("Sweepfield", "Meadow", "Harbour", "Switchback"):
        track = tracks[name]
        widths = track.width_left_m + track.width_right_m
        assert 2000 <= track.length_m <= 7000
        assert 10.0 <= widths.min() and widths.max() <= 15.0
    assert tracks["Sweepfield"].split == "train" and tracks["Sweepfield"].curvature[:20].mean() > 0
    for name in ("Meadow", "Harbour", "Switchback"):
        assert abs(tracks[name].curvature[:25]).max() < 1e-3, f"{name} starts with a straight"
    assert tracks["Meadow"].split == "dev"
    assert {t.direction for t in tracks.values()} == {"clockwise", "anticlockwise"}
    hard = tracks["Switchback"]
    assert 1.0 / abs(hard.curvature).max() < 25.0  # hairpins
    assert (hard.width_left_m + hard.width_right_m).min() <= 10.0  # narrow parts


def test_circuit_pools_are_outside_all():
    from racing.tracks.catalog import parse_tracks

    val = parse_tracks("split:val")
    assert len(val) == 9 and "Brands Hatch" in val and "Zandvoort" in val
    train = parse_tracks("split:train")
    assert len(train) == 10 and "Sweepfield" in train and "Austin" in train
    everything = parse_tracks("all")
    assert len(everything) == 9 and everything[:2] == ["Sweepfield", "Meadow"]
    assert not set(val) & set(everything) and set(train) & set(everything) == {"Sweepfield"}
    assert {resolve_track(name).split for name in everything} == {"train", "dev", "test"}
