"""Track format version 2: heights, banking and bridges."""

import json
import math

import numpy as np
import pytest

from racing.tracks.errors import TrackError
from racing.tracks.geometry import BRIDGE_CLEARANCE_M, MAX_GRADE
from racing.tracks.io import load_track, read_track_spec, write_track_spec
from tests.conftest import circle_track_dict


def hill_circle(height_m: float = 8.0, bank_deg=5.0) -> dict:
    data = circle_track_dict()
    angles = np.linspace(0.0, 2.0 * np.pi, len(data["centerline_m"]), endpoint=False)
    data.update(version=2, z_m=(height_m * (1.0 - np.cos(angles)) / 2.0).round(6).tolist(), bank_deg=bank_deg)
    return data


def figure_eight(lift_m: float, n: int = 240) -> dict:
    """A lemniscate 600 m across whose passes cross at the origin, ``lift_m`` apart in height there."""
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    denominator = 1.0 + np.sin(t) ** 2
    points = np.stack([300.0 * np.cos(t) / denominator, 300.0 * np.sin(t) * np.cos(t) / denominator], axis=1)
    data = circle_track_dict()
    data.update(version=2, centerline_m=points.round(6).tolist(), z_m=(lift_m / 2.0 * np.sin(t)).round(6).tolist())
    return data


def test_a_version_1_file_is_flat(circle_track_file):
    track = load_track(circle_track_file)
    assert not track.elevated and track.z_m is None and track.climb_m() == 0.0


def test_heights_and_banking_are_read_and_resampled(write_track):
    track = load_track(write_track(hill_circle()))
    assert track.elevated
    assert track.z_m.min() == pytest.approx(0.0, abs=0.05) and track.z_m.max() == pytest.approx(8.0, abs=0.05)
    assert track.climb_m() == pytest.approx(8.0, abs=0.05)
    assert np.allclose(np.degrees(track.bank_rad), 5.0)
    # the grade is the slope of the resampled heights: it integrates back to them
    rebuilt = np.concatenate([[0.0], np.cumsum(track.grade[:-1] * np.diff(track.s_m))]) + track.z_m[0]
    assert np.abs(rebuilt - track.z_m).max() < 0.1


def test_a_track_in_three_dimensions_is_written_as_version_2_and_reads_back(write_track, tmp_path):
    spec = read_track_spec(write_track(hill_circle(bank_deg=[2.0] * 36 + [4.0] * 36)))
    path = tmp_path / "again.json"
    write_track_spec(spec, path)
    data = json.loads(path.read_text())
    assert data["version"] == 2 and len(data["z_m"]) == 72 and data["bank_deg"][-1] == 4.0
    again = read_track_spec(path)
    assert np.allclose(again.z_m, spec.z_m, atol=1e-4) and np.allclose(again.bank_deg, spec.bank_deg)


def test_a_flat_track_is_still_written_as_version_1(circle_track_file, tmp_path):
    path = tmp_path / "flat.json"
    write_track_spec(read_track_spec(circle_track_file), path)
    data = json.loads(path.read_text())
    assert data["version"] == 1 and "z_m" not in data and "bank_deg" not in data


BAD_HEIGHTS = [
    (dict(version=1), r'"bank_deg" needs "version": 2'),
    (dict(bank_deg=31.0), "banking must be within ±30 degrees"),
    (dict(bank_deg=[0.0] * 71), r'"bank_deg" has 71 values for 72 points'),
    (dict(z_m=5.0), r'"z_m" must be a list of heights'),
    (dict(z_m=[0.0] * 70), r'"z_m" has 70 values for 72 points'),
    (dict(z_m=[0.0] * 71 + ["high"]), r"z_m\[71\] is not a number"),
    (dict(z_m=[0.0] * 71 + [10**400]), r"z_m\[71\] is NaN or infinite"),
    (dict(z_m=[0.0] * 71 + [2000.0]), r"z_m\[71\] is 2000 m; heights must be within ±1000 m"),
    (dict(z_m=[0.0] * 71 + [6.0]), r"z_m: the grade from point 70 to point 71 is 34%; at most 25% is drivable"),
]


@pytest.mark.parametrize("changes, message", BAD_HEIGHTS)
def test_bad_heights_are_refused_in_one_line_naming_file_and_field(write_track, changes, message):
    data = hill_circle()
    data.update(changes)
    path = write_track(data)
    with pytest.raises(TrackError, match=message) as err:
        load_track(path)
    assert str(err.value).startswith(str(path)) and "\n" not in str(err.value)


def test_the_steepest_grade_allowed_is_a_quarter():
    assert MAX_GRADE == 0.25


def test_a_level_figure_eight_is_refused_as_before(write_track):
    data = figure_eight(0.0)
    del data["z_m"]
    data["version"] = 1
    with pytest.raises(TrackError, match="crosses itself at .0, 0. m, .*a flat world cannot hold a figure-eight"):
        load_track(write_track(data))


def test_a_figure_eight_with_a_bridge_loads(write_track):
    track = load_track(write_track(figure_eight(BRIDGE_CLEARANCE_M + 1.0)))
    assert track.elevated and track.length_m > 1500.0


def test_a_figure_eight_whose_passes_are_too_close_in_height_is_refused(write_track):
    with pytest.raises(TrackError, match=r"crosses itself .*a bridge needs its passes at least 4.5 m apart"):
        load_track(write_track(figure_eight(BRIDGE_CLEARANCE_M - 1.0)))
