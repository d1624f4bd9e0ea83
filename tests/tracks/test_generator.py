import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from racing.tracks import generator
from racing.tracks.errors import TrackError
from racing.tracks.generator import STYLE_NAMES, generate_track_spec
from racing.tracks.geometry import TrackSpec, build_track, fit_widths_to_turns

SEED_WITH_REFUSALS = {"flowing": 3, "technical": 2, "circuit": 8, "tightening": 9, "varying": 9, "hairpin": 1,
                      "blind-hairpin": 6}  # seeds whose first accepted draw comes after 3-18 refused ones


def test_same_seed_same_track():
    a, b = generate_track_spec(7), generate_track_spec(7)
    assert np.array_equal(a.centerline_m, b.centerline_m)
    assert not np.array_equal(a.centerline_m, generate_track_spec(8).centerline_m)


@pytest.mark.slow
@settings(max_examples=15, deadline=None)
@given(st.integers(0, 10_000))
def test_generated_tracks_are_valid(seed):
    track = build_track(generate_track_spec(seed), "generated")
    assert 2000 <= track.length_m <= 5000
    widths = track.width_left_m + track.width_right_m
    assert 10.0 <= widths.min() <= widths.max() <= 15.0


def ellipse(a, b, half_width, angle, dx, dy, n=60):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    pts = np.stack([a * np.cos(t), b * np.sin(t)], axis=1)
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    return TrackSpec("e", "train", "test", pts @ rot.T + (dx, dy), np.array(half_width), np.array(half_width))


@pytest.mark.slow
@settings(max_examples=25, deadline=None)
@given(
    a=st.floats(150, 600), ratio=st.floats(0.5, 1.0), half_width=st.floats(3, 8),
    angle=st.floats(0, 2 * np.pi), dx=st.floats(-1e4, 1e4), dy=st.floats(-1e4, 1e4),
)
def test_loader_is_invariant_to_rigid_motion(a, ratio, half_width, angle, dx, dy):
    base = build_track(ellipse(a, a * ratio, half_width, 0.0, 0.0, 0.0), "base")
    moved = build_track(ellipse(a, a * ratio, half_width, angle, dx, dy), "moved")
    assert moved.length_m == np.float64(moved.length_m)
    assert abs(moved.length_m - base.length_m) < 1e-3 * base.length_m
    assert np.allclose(np.sort(moved.curvature), np.sort(base.curvature), atol=2e-4)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(allow_nan=True, allow_infinity=True, width=32),
                          st.floats(allow_nan=True, allow_infinity=True, width=32)), min_size=0, max_size=30),
       st.floats(-5, 20))
def test_loader_raises_only_track_errors(points, width):
    spec = TrackSpec("x", "train", "fuzz", np.array(points, dtype=float).reshape(-1, 2), np.array(width), np.array(width))
    try:
        track = build_track(spec, "fuzz")
    except TrackError as err:
        assert str(err).startswith("fuzz: ")
    else:
        assert np.isfinite(track.length_m) and track.length_m > 0


@pytest.mark.slow
@settings(max_examples=8, deadline=None)
@given(st.integers(0, 10_000))
def test_technical_tracks_are_valid_and_twistier(seed):
    technical = build_track(generate_track_spec(seed, style="technical"), "technical")
    assert 2000 <= technical.length_m <= 5000
    widths = technical.width_left_m + technical.width_right_m
    assert 10.0 <= widths.min() <= widths.max() <= 15.0
    assert 1.0 / np.abs(technical.curvature).max() >= 1.6 * widths.min() / 2 - 1e-6


@pytest.mark.slow
def test_technical_style_has_tighter_turns_and_unknown_styles_are_named():
    tightest = {style: np.median([1.0 / np.abs(build_track(generate_track_spec(s, style=style), "t").curvature).max()
                                  for s in range(6)]) for style in ("flowing", "technical")}
    assert tightest["technical"] < tightest["flowing"]
    try:
        generate_track_spec(1, style="wiggly")
    except TrackError as err:
        assert "unknown style 'wiggly'" in str(err)
    else:
        raise AssertionError("no error for an unknown style")


@settings(max_examples=8, deadline=None)
@given(st.integers(0, 10_000))
def test_circuit_tracks_are_valid_with_straights_and_hairpins(seed):
    circuit = build_track(generate_track_spec(seed, style="circuit"), "circuit")
    assert 2000 <= circuit.length_m <= 6000
    widths = circuit.width_left_m + circuit.width_right_m
    assert 8.0 <= widths.min() <= widths.max() <= 14.0
    straight_m = np.sum(np.gradient(circuit.s_m)[np.abs(circuit.curvature) < 1.0 / 500.0])
    assert straight_m > 0.5 * circuit.length_m


@pytest.mark.slow
def test_circuit_style_is_seeded_and_tighter_than_technical():
    a, b = generate_track_spec(3, style="circuit"), generate_track_spec(3, style="circuit")
    assert np.array_equal(a.centerline_m, b.centerline_m)
    tightest = {style: np.median([1.0 / np.abs(build_track(generate_track_spec(s, style=style), "t").curvature).max()
                                  for s in range(6)]) for style in ("technical", "circuit")}
    assert tightest["circuit"] < tightest["technical"]


def _hairpins_after_a_bend(seed: int, style: str) -> int:
    """Points of a turn tighter than 1.7 half widths with a bend of radius 30–150 m 5–80 m before."""
    spec = generate_track_spec(seed, style=style)
    track = build_track(spec, style)
    curvature, spacing_m = np.abs(track.curvature), track.length_m / track.n_points
    before = np.arange(int(5 / spacing_m), int(80 / spacing_m))
    count = 0
    for i in np.flatnonzero(curvature > 1.0 / (1.7 * float(spec.width_left_m))):
        prior = curvature[(i - before) % track.n_points]
        count += bool(np.any((prior > 1.0 / 150.0) & (prior < 1.0 / 30.0)))
    return count


@pytest.mark.slow
def test_tightening_style_enters_its_hairpins_through_a_bend_and_is_seeded():
    a, b = generate_track_spec(4, style="tightening"), generate_track_spec(4, style="tightening")
    assert np.array_equal(a.centerline_m, b.centerline_m)
    counts = {style: sum(_hairpins_after_a_bend(s, style) for s in range(6)) for style in ("circuit", "tightening")}
    assert counts["tightening"] > 3 * counts["circuit"], counts


@pytest.mark.slow
def test_varying_style_widths_wander_along_the_lap_and_between_the_sides():
    a, b = generate_track_spec(5, style="varying"), generate_track_spec(5, style="varying")
    assert np.array_equal(a.width_left_m, b.width_left_m) and np.array_equal(a.centerline_m, b.centerline_m)
    totals = []
    for seed in range(6):
        track = build_track(generate_track_spec(seed, style="varying"), "varying")
        width = track.width_left_m + track.width_right_m
        assert 7.0 <= width.min() and width.max() <= 23.0
        assert width.max() - width.min() > 2.0  # it narrows and widens along the lap
        assert np.abs(track.width_left_m - track.width_right_m).max() > 0.3  # and is off-centre
        inner = np.where(track.curvature > 0, track.width_left_m, track.width_right_m)
        assert np.all(np.abs(track.curvature) * inner < 1.0)  # hairpins narrowed on the inside, never folded
        totals.append(np.median(width))
    assert max(totals) - min(totals) > 3.0  # tracks differ in width too
    constant = build_track(generate_track_spec(5, style="circuit"), "circuit")
    assert np.ptp(constant.width_left_m) == 0.0


@pytest.mark.slow
def test_a_seed_that_needs_hundreds_of_draws_still_generates():
    track = build_track(generate_track_spec(358, style="technical"), "technical-358")  # over 200 draws
    assert 2000 <= track.length_m <= 5000


def _turn_angles_deg(track) -> np.ndarray:
    """The angle turned over ±60 m around each point tighter than 15 m radius that is a local apex."""
    curvature, spacing_m = track.curvature, track.length_m / track.n_points
    window = int(60 / spacing_m)
    apexes = [i for i in np.flatnonzero(np.abs(curvature) > 1.0 / 15.0)
              if np.abs(curvature[i]) >= np.abs(curvature[np.arange(i - window, i + window) % track.n_points]).max()]
    return np.array([abs(np.degrees(curvature[np.arange(i - window, i + window) % track.n_points].sum() * spacing_m))
                     for i in apexes])


@pytest.mark.slow
def test_hairpin_style_runs_straights_into_hairpins_and_is_seeded():
    a, b = generate_track_spec(6, style="hairpin"), generate_track_spec(6, style="hairpin")
    assert np.array_equal(a.centerline_m, b.centerline_m) and np.array_equal(a.width_left_m, b.width_left_m)
    counts = {}
    for style in ("varying", "hairpin"):
        angles = []
        for seed in range(10):
            track = build_track(generate_track_spec(seed, style=style), style)
            assert 2000 <= track.length_m <= 6000
            width = track.width_left_m + track.width_right_m
            assert 7.0 <= width.min() and width.max() <= 23.0
            angles.extend(_turn_angles_deg(track))
        counts[style] = int(np.sum(np.array(angles) > 140.0))
    assert counts["hairpin"] >= 8 and counts["hairpin"] > 4 * max(counts["varying"], 1), counts


def _hairpins_out_of_a_fast_bend(track) -> int:
    """Apexes turning over 140° with at least 15° of bend of radius 130–450 m 30–330 m before them."""
    curvature, spacing_m = track.curvature, track.length_m / track.n_points
    window = int(60 / spacing_m)
    before = np.arange(int(30 / spacing_m), int(330 / spacing_m))
    count = 0
    for i in np.flatnonzero(np.abs(curvature) > 1.0 / 15.0):
        around = curvature[np.arange(i - window, i + window) % track.n_points]
        if np.abs(curvature[i]) < np.abs(around).max() or abs(np.degrees(around.sum() * spacing_m)) < 140.0:
            continue
        prior = curvature[(i - before) % track.n_points]
        fast = (np.abs(prior) > 1.0 / 450.0) & (np.abs(prior) < 1.0 / 130.0)
        count += bool(abs(np.degrees(prior[fast].sum() * spacing_m)) >= 15.0)
    return count


@pytest.mark.slow
def test_blind_hairpin_style_meets_its_hairpins_out_of_a_fast_bend_and_is_seeded():
    a, b = generate_track_spec(6, style="blind-hairpin"), generate_track_spec(6, style="blind-hairpin")
    assert np.array_equal(a.centerline_m, b.centerline_m) and np.array_equal(a.width_left_m, b.width_left_m)
    counts = {}
    for style in ("hairpin", "blind-hairpin"):
        tracks = [build_track(generate_track_spec(seed, style=style), style) for seed in range(10)]
        assert all(2000 <= track.length_m <= 6000 for track in tracks)
        counts[style] = sum(_hairpins_out_of_a_fast_bend(track) for track in tracks)
    assert counts["blind-hairpin"] >= 6 and counts["blind-hairpin"] > 3 * max(counts["hairpin"], 1), counts


@pytest.mark.slow
@pytest.mark.parametrize("style", STYLE_NAMES)
def test_draws_refused_before_they_are_built_would_have_failed_the_checks(monkeypatch, style):
    """The cheap checks only save time: every draw they refuse fails build_track or the bounds too."""
    refused = []
    sure_to_fail = generator._sure_to_fail

    def checked(spec, min_radius_m, max_length_m, exact):
        if not sure_to_fail(spec, min_radius_m, max_length_m, exact):
            return False
        try:
            if style in (generator.VARYING, *generator.HAIRPIN_STYLES):
                spec, _ = fit_widths_to_turns(spec, spec.name)
            assert not generator._within_bounds(build_track(spec, spec.name), min_radius_m, max_length_m)
        except TrackError:
            pass
        refused.append(spec)
        return True

    monkeypatch.setattr(generator, "_sure_to_fail", checked)
    generate_track_spec(SEED_WITH_REFUSALS[style], style=style)
    assert refused
