"""Seeded procedural tracks: same seed, same track, written in the track file format.

Generated tracks are kept in the disk cache (:mod:`racing.tracks.cache`), keyed by
:func:`generator_version`, style and seed: a track is generated once per machine, not once per
process, and reads back bit for bit as generated.
"""

from __future__ import annotations

import functools
import hashlib
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import scipy
from scipy.interpolate import splev

from racing.tracks import geometry
from racing.tracks.cache import cache_dir, read_entry, write_entry
from racing.tracks.errors import TrackError
from racing.tracks.geometry import SPLITS, Track, TrackSpec, build_track, fit_widths_to_turns

MAX_ATTEMPTS = 2000  # draws per seed; a twisty style can need hundreds (technical seed 358: over 200)


@dataclass(frozen=True)
class TrackStyle:
    """How wild a generated track is: control points, their jitter, and the tightest turn."""

    points: tuple[int, int]  # control points, drawn from [lo, hi)
    angle_jitter: float  # fraction of the spacing between control points
    mean_radius_m: tuple[float, float]
    radius_spread: float  # each control point's radius is mean * U(spread, 1)
    min_turn_radius_widths: float  # tightest turn radius, in half widths


STYLES = {
    "flowing": TrackStyle((10, 17), 0.35, (320.0, 700.0), 0.45, 2.5),
    "technical": TrackStyle((16, 26), 0.45, (300.0, 600.0), 0.3, 1.6),  # hairpins and chicanes
}
CIRCUIT = "circuit"  # straights joined by arcs, like a real circuit: long braking zones into hairpins
TIGHTENING = "tightening"  # the circuit style, its sharp turns entered through a gentle one: a turn that tightens
VARYING = "varying"  # the circuit style with widths that vary along the lap and between the sides, as real circuits'
HAIRPIN = "hairpin"  # the varying style with long straights run on into hairpins of 140-180°
BLIND_HAIRPIN = "blind-hairpin"  # the hairpin style, each hairpin met out of a fast bend: it comes into view late
STYLE_NAMES = (*STYLES, CIRCUIT, TIGHTENING, VARYING, HAIRPIN, BLIND_HAIRPIN)
CIRCUIT_STYLES = (CIRCUIT, TIGHTENING, VARYING, HAIRPIN, BLIND_HAIRPIN)
HAIRPIN_STYLES = (HAIRPIN, BLIND_HAIRPIN)
VARYING_HALF_WIDTH_M = (3.5, 11.5)  # the imported real circuits' half widths run 3.5-11.2 m
CIRCUIT_SAMPLE_M = 5.0  # spacing of the generated centre-line points (the racetrack-database's)


def _with_chicanes(vertices: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Put a chicane (a sideways jog of 8–20 m over 40–90 m) in about a third of the long straights."""
    out = []
    for k in range(len(vertices)):
        a, b = vertices[k], vertices[(k + 1) % len(vertices)]
        out.append(a)
        length = float(np.linalg.norm(b - a))
        if length < 300.0 or rng.random() > 0.35:
            continue
        along, left = (b - a) / length, np.array([-(b - a)[1], (b - a)[0]]) / length
        jog_length, offset = rng.uniform(40.0, 90.0), rng.uniform(8.0, 20.0) * rng.choice([-1.0, 1.0])
        entry = a + along * rng.uniform(0.3, 0.7) * (length - jog_length)
        out += [entry, entry + along * jog_length / 3 + left * offset,
                entry + along * 2 * jog_length / 3 + left * offset, entry + along * jog_length]
    return np.array(out)


def _rotated(vector: np.ndarray, angle_rad: float) -> np.ndarray:
    return np.array([[np.cos(angle_rad), -np.sin(angle_rad)], [np.sin(angle_rad), np.cos(angle_rad)]]) @ vector


def _fast_bend_rad(rng: np.random.Generator) -> float:
    return float(rng.choice([-1.0, 1.0]) * np.radians(rng.uniform(20.0, 45.0)))


def _with_hairpins(vertices: np.ndarray, rng: np.random.Generator,
                   blind: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run about 80% of the straights of 300 m or more on past their corner, 0-120 m, into a hairpin.

    The hairpin turns 140-180° towards the side the corner turned, and its leg back runs 120-320 m
    to the next corner. Real circuits have such turns at the end of their longest straights; the
    other circuit styles' corners hardly ever turn past 140°. With ``blind``, the straight bends
    by 20-45° either way (a fast bend, see :func:`_circuit_centre_line`) 120-220 m before the
    tip: a car at speed sees the hairpin only once out of the bend, with little room left to
    brake. The leg back bends so too, 120-220 m after the tip, then runs 80-200 m on, so the
    track is blind in either direction of travel. Returns the new vertices, which of them are
    hairpin tips and which are such bends.
    """
    lengths, _, incoming, turns = _corners(vertices)
    out, tips, bends = [], [], []
    for corner, along, incoming_length, turn in zip(vertices, incoming, np.roll(lengths, 1), turns):
        if incoming_length < 300.0 or rng.random() > 0.8:
            out.append(corner)
            tips.append(False)
            bends.append(False)
            continue
        hairpin = np.sign(turn) * np.radians(rng.uniform(140.0, 180.0))
        tip = corner + along * rng.uniform(0.0, 120.0)
        if not blind:
            out += [tip, tip + _rotated(along, hairpin) * rng.uniform(120.0, 320.0)]
            tips += [True, False]
            bends += [False, False]
            continue
        bend_to_tip = rng.uniform(120.0, 220.0)
        entry_bend = tip - along * bend_to_tip
        along = _rotated(along, _fast_bend_rad(rng))
        tip = entry_bend + along * bend_to_tip
        back = _rotated(along, hairpin)
        exit_bend = tip + back * rng.uniform(120.0, 220.0)
        back = _rotated(back, _fast_bend_rad(rng))
        out += [entry_bend, tip, exit_bend, exit_bend + back * rng.uniform(80.0, 200.0)]
        tips += [False, True, False, False]
        bends += [True, False, True, False]
    return np.array(out), np.array(tips), np.array(bends)


def _corners(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Of a closed polygon: each edge's length and direction (edge k runs from vertex k to k + 1),
    the direction arriving at each vertex, and the signed turn there (positive to the left)."""
    edges = np.roll(vertices, -1, axis=0) - vertices
    lengths = np.linalg.norm(edges, axis=1)
    directions = edges / lengths[:, None]
    incoming = np.roll(directions, 1, axis=0)
    turns = np.arctan2(incoming[:, 0] * directions[:, 1] - incoming[:, 1] * directions[:, 0],
                       np.sum(incoming * directions, axis=1))
    return lengths, directions, incoming, turns


def _tightening_corners(vertices: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Split about 70% of the turns sharper than 60° in two: 25–60 m before the corner the road
    bends by a fifth to two fifths of the turn, the rest comes at the corner. Returns the new
    vertices and which of them are such tight exits (the gentle entries are the ones before)."""
    lengths, _, incoming, turns = _corners(vertices)
    out, tight_exit = [], []
    for corner, along, incoming_length, turn in zip(vertices, incoming, np.roll(lengths, 1), turns):
        if abs(turn) < np.radians(60.0) or rng.random() > 0.7:
            out.append(corner)
            tight_exit.append(False)
            continue
        lead = min(rng.uniform(25.0, 60.0), 0.35 * incoming_length)
        entry_turn = abs(turn) * rng.uniform(0.2, 0.4)
        inside = np.sign(turn) * np.array([-along[1], along[0]])
        out += [corner - along * lead, corner + inside * lead * np.tan(entry_turn)]
        tight_exit += [False, True]
    return np.array(out), np.array(tight_exit)


def _circuit_centre_line(rng: np.random.Generator, tightening: bool = False,
                         hairpins: bool = False, blind: bool = False) -> tuple[np.ndarray, float]:
    """A polygon with jittered, sometimes re-entrant corners, each rounded by an arc.

    Corner radii run from 1.2 half widths (a hairpin) to 60 m; re-entrant corners turn the other
    way, which gives chicanes and turns of more than 150°. With ``tightening``, sharp turns are
    entered through a gentle one (radius 40–80 m) and end in a hairpin of 1.2–1.6 half widths:
    a turn that tightens as it goes. With ``hairpins``, long straights run on into a hairpin of
    140-180° and 1.2-1.6 half widths (:func:`_with_hairpins`); with ``blind`` too, each met out of
    a bend of 150-400 m radius. Returns the points and the half width.
    """
    n = int(rng.integers(5, 11))
    angles = 2.0 * np.pi * (np.arange(n) + rng.uniform(-0.3, 0.3, n)) / n
    radii = rng.uniform(350.0, 800.0) * rng.uniform(0.2, 1.0, n)
    vertices = _with_chicanes(np.stack([radii * np.cos(angles), radii * np.sin(angles)], axis=1), rng)
    n = len(vertices)
    half_width = rng.uniform(4.0, 7.0)
    tight_exit = None
    if tightening:
        vertices, tight_exit = _tightening_corners(vertices, rng)
        n = len(vertices)
    if hairpins:
        vertices, tips, bends = _with_hairpins(vertices, rng, blind)
        n = len(vertices)
    lengths, directions, incoming, turns = _corners(vertices)
    half_tan = np.maximum(np.tan(np.abs(turns) / 2.0), 1e-9)
    if hairpins:
        radii_m = np.where(tips, rng.uniform(1.2 * half_width, 1.6 * half_width, n), rng.uniform(1.2 * half_width, 60.0, n))
        if blind:
            radii_m = np.where(bends, rng.uniform(150.0, 400.0, n), radii_m)
    elif tight_exit is None:
        radii_m = rng.uniform(1.2 * half_width, 60.0, n)
    else:
        gentle_entry = np.roll(tight_exit, -1)
        radii_m = np.where(tight_exit, rng.uniform(1.2 * half_width, 1.6 * half_width, n),
                           np.where(gentle_entry, rng.uniform(40.0, 80.0, n), rng.uniform(1.2 * half_width, 60.0, n)))
    cuts = np.minimum(radii_m * half_tan, 0.45 * np.minimum(lengths, np.roll(lengths, 1)))
    pieces = []
    for k in range(n):
        arc_radius = cuts[k] / half_tan[k]
        arc_start = vertices[k] - incoming[k] * cuts[k]
        left = np.array([-incoming[k][1], incoming[k][0]])
        centre = arc_start + np.sign(turns[k]) * arc_radius * left
        phi0 = np.arctan2(arc_start[1] - centre[1], arc_start[0] - centre[0])
        steps = max(2, int(np.ceil(abs(turns[k]) * arc_radius / CIRCUIT_SAMPLE_M)) + 1)
        phi = phi0 + np.sign(turns[k]) * np.linspace(0.0, abs(turns[k]), steps)
        pieces.append(centre + arc_radius * np.stack([np.cos(phi), np.sin(phi)], axis=1))
        straight_start = vertices[k] + directions[k] * cuts[k]
        straight_end = vertices[(k + 1) % n] - directions[k] * cuts[(k + 1) % n]
        straight = float(np.linalg.norm(straight_end - straight_start))
        along = np.arange(CIRCUIT_SAMPLE_M, straight - CIRCUIT_SAMPLE_M / 2, CIRCUIT_SAMPLE_M)
        pieces.append(straight_start + directions[k] * along[:, None])
    return np.concatenate(pieces), half_width


def _varying_widths(points: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Half widths to the left and right of a closed centre line that wander along the lap.

    Each side is a base half width of 4-9 m times ``exp`` of a smooth periodic profile (six
    harmonics of the lap, amplitude up to ±0.35), mostly shared between the sides, clipped to
    :data:`VARYING_HALF_WIDTH_M`: roads from 7 to 23 m wide that narrow and widen over a few
    hundred metres and are off-centre by up to a few metres, like Norisring's or Spa's.
    """
    steps = np.linalg.norm(np.roll(points, -1, axis=0) - points, axis=1)
    phase = 2.0 * np.pi * np.concatenate([[0.0], np.cumsum(steps[:-1])]) / steps.sum()
    harmonics = np.arange(1, 7)

    def profile() -> np.ndarray:
        shape = (rng.normal(size=(len(harmonics), 1)) / harmonics[:, None]
                 * np.cos(harmonics[:, None] * phase + rng.uniform(0.0, 2.0 * np.pi, (len(harmonics), 1)))).sum(axis=0)
        return shape / np.abs(shape).max()

    base_m, amplitude = rng.uniform(4.0, 9.0), rng.uniform(0.15, 0.35)
    shared = profile()
    left = base_m * np.exp(amplitude * (0.8 * shared + 0.2 * profile()))
    right = base_m * np.exp(amplitude * (0.8 * shared + 0.2 * profile()))
    return np.clip(left, *VARYING_HALF_WIDTH_M), np.clip(right, *VARYING_HALF_WIDTH_M)


def _spline_centre_line(rng: np.random.Generator, p: TrackStyle) -> np.ndarray:
    """Control points at jittered angles around a centre with random radii (as in gymnasium's
    CarRacing); the periodic spline through them is the centre line."""
    n = int(rng.integers(*p.points))
    base = 2.0 * np.pi * np.arange(n) / n
    angles = base + rng.uniform(-p.angle_jitter, p.angle_jitter, n) * (2.0 * np.pi / n)
    mean_radius = rng.uniform(*p.mean_radius_m)
    radii = mean_radius * rng.uniform(p.radius_spread, 1.0, n)
    return np.stack([radii * np.cos(angles), radii * np.sin(angles)], axis=1)


SPEC_ARRAYS = ("centerline_m", "width_left_m", "width_right_m")
TRACK_ARRAYS = ("s_m", "xy_m", "tangent", "normal", "curvature", "width_left_m", "width_right_m", "u")
ENTRY_ARRAYS = {f"spec_{a}" for a in SPEC_ARRAYS} | set(TRACK_ARRAYS)


@functools.cache
def generator_version() -> str:
    """A digest of all a generated track depends on: the source of this module and of the track
    geometry, and the numpy and scipy versions (random streams, splines). Editing the generator
    invalidates the cached tracks by itself; there is no version number to forget to bump."""
    digest = hashlib.sha256(f"numpy {np.__version__}, scipy {scipy.__version__}".encode())
    for module in (sys.modules[__name__], geometry):
        digest.update(Path(module.__file__).read_bytes())
    return digest.hexdigest()[:16]


def generate_track_spec(seed: int, split: str = "train", style: str = "flowing") -> TrackSpec:
    """The spec of :func:`generate_track`'s track, drawn afresh: a one-off track (a track file,
    a fresh seed each episode) is not worth a cache entry."""
    return generate_track(seed, split, style, cache=False).spec


def generate_track(seed: int, split: str = "train", style: str = "flowing", source: str | None = None,
                   cache: bool = True) -> Track:
    """A closed track of about 2–5 km (6 km for the circuit styles) drawn from ``seed``.

    ``style`` is ``"flowing"`` (sweeping turns, 10–15 m wide), ``"technical"`` (more and tighter
    turns, down to hairpins) or ``"circuit"`` (straights of up to 1 km into corners from 60 m
    radius down to hairpins, 8–14 m wide, like the imported real circuits), ``"tightening"``
    (``"circuit"`` with sharp turns entered through a gentle one), ``"varying"`` (``"circuit"``
    with widths that vary along the lap and between the sides, 7–23 m; see :func:`_varying_widths`)
    or ``"hairpin"`` (``"varying"`` with long straights run on into hairpins of 140–180°; see
    :func:`_with_hairpins`) or ``"blind-hairpin"`` (``"hairpin"`` with each hairpin met out of a
    fast bend 120–220 m before it). Draws that fail the
    track checks (crossings, folds, overlaps) are redrawn from the same generator; either
    direction of travel is equally likely. Returns the built track (``source`` names it, the
    track's name by default), from the disk cache when there; ``cache=False`` neither reads nor
    writes it.
    """
    name = f"procedural-{seed}" if style == "flowing" else f"procedural-{style}-{seed}"
    if style not in STYLE_NAMES:
        raise TrackError(name, f"unknown style {style!r}; styles are {', '.join(STYLE_NAMES)}")
    if split not in SPLITS:
        raise TrackError(name, f"split must be one of {', '.join(SPLITS)}, not {split!r}")
    provenance = f"procedural generator, {style} style, seed {seed}"
    source = name if source is None else str(source)
    directory = cache_dir() if cache else None
    if directory is None:
        return replace(_draw(seed, style, name, split, provenance), source=source)
    key = {"generator": generator_version(), "style": style, "seed": int(seed)}
    path = directory / "generated" / key["generator"] / f"{style}-{seed}.json"
    entry = read_entry(path, key)
    if entry is not None and (set(entry[0]), set(entry[1])) == ({"length_m"}, ENTRY_ARRAYS):
        scalars, arrays = entry
        spec = TrackSpec(name, split, provenance, *(arrays[f"spec_{a}"] for a in SPEC_ARRAYS))
        return Track(name, split, provenance, source, length_m=scalars["length_m"], spec=spec,
                     **{a: arrays[a] for a in TRACK_ARRAYS})
    track = _draw(seed, style, name, split, provenance)
    write_entry(path, key, {"length_m": track.length_m},
                {**{f"spec_{a}": getattr(track.spec, a) for a in SPEC_ARRAYS},
                 **{a: getattr(track, a) for a in TRACK_ARRAYS}})
    return replace(track, source=source)


def _draw(seed: int, style: str, name: str, split: str, provenance: str) -> Track:
    """Draw from ``seed`` until a track passes the checks (the loop of :func:`generate_track`)."""
    rng = np.random.default_rng(seed)
    varying = style in (VARYING, *HAIRPIN_STYLES)
    for _ in range(MAX_ATTEMPTS):
        if style in CIRCUIT_STYLES:
            points, half_width = _circuit_centre_line(rng, tightening=style == TIGHTENING, hairpins=style in HAIRPIN_STYLES,
                                                      blind=style == BLIND_HAIRPIN)
        else:
            points = _spline_centre_line(rng, STYLES[style])
        if rng.random() < 0.5:
            points = points[::-1]
        points = np.roll(points, -int(rng.integers(len(points))), axis=0)
        if style in CIRCUIT_STYLES:
            min_radius_m, max_length_m = 1.1 * half_width, 6000.0
        else:
            half_width = rng.uniform(5.0, 7.5)
            min_radius_m, max_length_m = STYLES[style].min_turn_radius_widths * half_width, 5000.0
        width_left_m, width_right_m = (_varying_widths(points, rng) if varying
                                       else (np.array(half_width), np.array(half_width)))
        spec = TrackSpec(
            name=name,
            split=split,
            provenance=provenance,
            centerline_m=points,
            width_left_m=width_left_m,
            width_right_m=width_right_m,
            smoothing_m=0.0,
        )
        if _sure_to_fail(spec, min_radius_m, max_length_m, exact=varying):
            continue
        try:
            if varying:  # the inside of a hairpin narrows to a point, as in the imports
                spec, _ = fit_widths_to_turns(spec, spec.name)
            track = build_track(spec, spec.name)
        except TrackError:
            continue
        if _within_bounds(track, min_radius_m, max_length_m):
            return track
    raise TrackError(name, f"no valid track after {MAX_ATTEMPTS} draws")


MIN_LENGTH_M = 2000.0
COARSE_LENGTH_MARGIN = 0.02  # the coarse lap length is within 0.1% of build_track's (seeds 0-24, every style)
COARSE_CURVATURE_MARGIN = 0.25
COARSE_RUN_M = 4.5  # over two of build_track's 2 m resampling steps: such a stretch holds one of its points


def _within_bounds(track: Track, min_radius_m: float, max_length_m: float) -> bool:
    return MIN_LENGTH_M <= track.length_m <= max_length_m and 1.0 / float(np.abs(track.curvature).max()) >= min_radius_m


def _sure_to_fail(spec: TrackSpec, min_radius_m: float, max_length_m: float, exact: bool) -> bool:
    """Whether a draw is sure to be refused, found before :func:`build_track` and its checks.

    Most draws fail (about 13 a track; a technical one, 30), nearly all on their length or
    tightest turn. Many are found on the spline evaluated at 4 points a control point (a tenth
    of build_track's cost): a lap 2% short of the minimum, or a stretch of :data:`COARSE_RUN_M`
    where the curvature is 25% over the bound throughout (a narrower spike could fall between
    build_track's points). With ``exact`` (for the styles whose widths are then fitted to the
    turns, which costs more than build_track), the rest on the geometry build_track derives,
    the widths aside: the length and radius bounds, then a centre line that crosses itself. A
    draw that passes is built and checked as before, so no accepted track changes:
    ``benchmarks/track_pool.py identity`` checks the training pool's and the evaluation range's.
    """
    try:
        xy = geometry._validated_points(spec, spec.name)[0]
        tck, _ = geometry._fit_spline(xy, spec.smoothing_m, spec.name)
    except TrackError:
        return True
    u = np.linspace(0.0, 1.0, 4 * max(1000, len(xy)) + 1)
    x, y = splev(u, tck)
    arc_m = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    if arc_m[-1] < (1.0 - COARSE_LENGTH_MARGIN) * MIN_LENGTH_M:
        return True
    (dx, dy), (ddx, ddy) = splev(u, tck, der=1), splev(u, tck, der=2)
    with np.errstate(divide="ignore", invalid="ignore"):
        curvature = np.abs(dx * ddy - dy * ddx) / np.hypot(dx, dy) ** 3
    over = curvature > (1.0 + COARSE_CURVATURE_MARGIN) / min_radius_m
    edges = np.diff(np.concatenate([[0], over, [0]]).astype(np.int8))  # +1 where a run of over starts, -1 past its end
    if np.any(arc_m[np.flatnonzero(edges == -1) - 1] - arc_m[np.flatnonzero(edges == 1)] >= COARSE_RUN_M):
        return True
    if not exact:
        return False
    try:
        track, _ = geometry._derive(spec, spec.name)
        if not _within_bounds(track, min_radius_m, max_length_m):
            return True
        geometry._check_centre_line_simple(track, spec.name)
    except TrackError:
        return True
    return False
