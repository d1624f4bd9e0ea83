"""The four TORCS tracks of the seed paper, imported with their heights, against the XML itself."""

import math
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from racing.tracks.catalog import TRACKS_DIR
from racing.tracks.errors import TrackError
from racing.tracks.io import load_track
from racing.tracks.torcs import read_torcs_track
from tests.tracks.test_torcs import STADIUM, segment, write

SOURCES = sorted((TRACKS_DIR / "torcs" / "source").glob("*.xml"))
UNITS = {"deg": math.pi / 180.0, "%": 0.01, "m": 1.0}


def _segments(path: Path):
    text = re.sub(r"<!DOCTYPE.*?\]>", "", path.read_text(errors="replace"), flags=re.S)
    root = ET.fromstring(re.sub(r"&[A-Za-z][\w.-]*;", "", text))
    main = next(s for s in root.iter("section") if s.get("name") == "Main Track")
    segments = next(s for s in main.findall("section") if s.get("name") == "Track Segments")
    return main, segments.findall("section")


def _value(section, name, default=None):
    for attribute in section.findall("attnum") + section.findall("attstr"):
        if attribute.get("name") == name:
            value = attribute.get("val")
            return value if attribute.tag == "attstr" else float(value) * UNITS.get(attribute.get("unit"), 1.0)
    return default


def integrate(path: Path) -> tuple[float, float]:
    """TORCS's lap length and the centre line's total climb, integrated segment by segment
    every centimetre of the profile (TORCS's ``CreateSegRing``, the centre line only)."""
    main, segments = _segments(path)
    global_step = _value(main, "profil steps length", 0.0)
    length_m = climb_m = 0.0
    z = slope = 0.0
    grade = None
    for seg in segments:
        if _value(seg, "type") == "str":
            nominal = actual = _value(seg, "lg")
        else:
            radius, arc = _value(seg, "radius"), _value(seg, "arc")
            end_radius = _value(seg, "end radius", radius)
            nominal = actual = arc * (radius + end_radius) / 2.0
        steps = int(_value(seg, "profil steps", 1.0))
        if steps == 1 and _value(seg, "profil steps length", global_step) > 0:
            steps = int(nominal / _value(seg, "profil steps length", global_step)) + 1
        if _value(seg, "type") != "str" and end_radius != radius and steps > 1:
            radii = np.linspace(radius, end_radius, steps)  # equal steps, scaled to the arc
            actual = nominal * arc / np.sum(nominal / steps / radii)
        length_m += actual
        z = _value(seg, "z start", z)
        grade = _value(seg, "grade", grade)
        z_end = _value(seg, "z end", z + nominal * grade if grade is not None else z)
        start_slope = _value(seg, "profil start tangent", slope)
        slope = _value(seg, "profil end tangent", slope)
        knots = np.linspace(0.0, 1.0, steps + 1)
        h1 = 3 * knots**2 - 2 * knots**3
        profile = ((1 - h1) * z + h1 * z_end + (knots**3 - 2 * knots**2 + knots) * start_slope * nominal
                   + (knots**3 - knots**2) * slope * nominal)
        fine = np.interp(np.linspace(0.0, 1.0, max(2, int(nominal * 100))), knots, profile)
        rise = np.diff(fine)
        climb_m += float(rise[rise > 0].sum())
        z = z_end
    return length_m, climb_m


def test_the_four_paper_tracks_are_vendored():
    assert [p.stem for p in SOURCES] == ["e-track-4", "g-track-1", "g-track-2", "wheel-2"]


@pytest.mark.parametrize("source", SOURCES, ids=lambda p: p.stem)
def test_length_and_climb_agree_with_the_xml(source):
    track = load_track(source)
    length_m, climb_m = integrate(source)
    assert track.elevated
    assert track.length_m == pytest.approx(length_m, rel=2e-3)
    assert track.climb_m() == pytest.approx(climb_m, rel=0.01, abs=0.1)


def test_wheel_2_is_a_figure_eight_over_a_bridge():
    track = load_track(TRACKS_DIR / "torcs" / "source" / "wheel-2.xml")
    heading = np.unwrap(np.arctan2(track.tangent[:, 1], track.tangent[:, 0]))
    assert abs(heading[-1] - heading[0]) < math.radians(10.0)  # it turns 0 degrees in all
    assert track.z_m.min() == pytest.approx(2.0, abs=0.2) and track.z_m.max() == pytest.approx(15.0, abs=0.2)


def hill_stadium(linear: bool = False, **first_straight):
    """The stadium oval of ``test_torcs``, its first straight given ``first_straight``'s numbers."""
    first = segment("s1", "str", lg=(100, 'unit="m"'), **first_straight)
    if linear:
        first = first.replace("</section>", '<attstr name="profil" val="linear"/></section>')
    return [first, *STADIUM[1:]]


def test_a_flat_torcs_track_imports_flat(tmp_path):
    assert read_torcs_track(write(tmp_path, STADIUM)).z_m is None


def test_heights_follow_the_segments_and_close_on_the_start(tmp_path):
    # up 4 m on the first straight (a spline profile in 10 steps, level at both ends), down on the last turn
    segments = hill_stadium(z_end=(4, 'unit="m"'), profil_steps=(10, ""))
    segments[3] = segments[3].replace(
        "</section>", '<attnum name="z end" unit="m" val="0"/><attstr name="profil" val="linear"/></section>')
    spec = read_torcs_track(write(tmp_path, segments))
    assert spec.z_m[0] == 0.0 and spec.z_m.max() == pytest.approx(4.0)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(spec.centerline_m, axis=0), axis=1))])
    assert np.interp(50.0, s, spec.z_m) == pytest.approx(2.0, abs=0.05)  # the cubic's middle
    assert np.interp(25.0, s, spec.z_m) < 25.0 / 100.0 * 4.0  # level at the start: below the chord
    last = s > 200 + 2 * 50 * math.pi
    assert np.all(np.diff(spec.z_m[last]) <= 1e-9)  # the linear way down
    assert np.allclose(spec.bank_deg, 0.0)


def test_a_grade_holds_until_a_height_is_given(tmp_path):
    segments = hill_stadium(True, grade=(2, 'unit="%"'))
    segments[3] = segments[3].replace("</section>", '<attnum name="z end" unit="m" val="0"/></section>')
    spec = read_torcs_track(write(tmp_path, segments))
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(spec.centerline_m, axis=0), axis=1))])
    assert np.interp(100.0, s, spec.z_m) == pytest.approx(2.0, abs=0.05)  # 2% of 100 m
    assert np.interp(100.0 + 50 * math.pi, s, spec.z_m) == pytest.approx(2.0 + 0.02 * 50 * math.pi, abs=0.05)


def test_banking_tilts_the_edges_about_the_centre(tmp_path):
    segments = hill_stadium(True, banking_end=(8, 'unit="deg"'))
    spec = read_torcs_track(write(tmp_path, segments[:1] + [
        segments[1].replace("</section>", '<attnum name="banking end" unit="deg" val="0"/></section>'), *segments[2:]]))
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(spec.centerline_m, axis=0), axis=1))])
    assert np.interp([0.0, 50.0, 100.0], s, spec.bank_deg) == pytest.approx([0.0, 4.0, 8.0], abs=0.05)  # the edges rise linearly
    assert np.allclose(spec.z_m, 0.0)


def test_segments_that_do_not_close_in_height_are_refused(tmp_path):
    with pytest.raises(TrackError, match=r"do not close in height: they end \+3\.0 m"):
        read_torcs_track(write(tmp_path, hill_stadium(z_end=(3, 'unit="m"'))))


def test_the_paper_tracks_ship_as_held_out_test_tracks_outside_all():
    from racing.tracks.catalog import report_tracks, tracks_in_split

    shipped = {t.name: t for t in tracks_in_split("test") if "torcs" in t.source}
    assert sorted(shipped) == ["CG Speedway number 1", "CG track 2", "E-Track 4", "Wheel 2"]
    for track in shipped.values():
        xml = load_track(TRACKS_DIR / "torcs" / "source" / f"{Path(track.source).stem}.xml")
        assert track.elevated and track.length_m == pytest.approx(xml.length_m, rel=1e-4)
        assert track.climb_m() == pytest.approx(xml.climb_m(), abs=0.05)
    assert not {t.name for t in report_tracks()} & set(shipped)
