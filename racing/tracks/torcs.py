"""Importing TORCS tracks: the main track of a TORCS track XML (``tracks/road/NAME/NAME.xml``).

A TORCS track is a chain of segments: ``str`` (a length ``lg``) and ``lft`` / ``rgt`` turns
(a ``radius``, an ``arc``, and optionally an ``end radius``, reached in circular steps, see
:func:`_turn_steps`). The importer integrates them from the start line into a centre line sampled
about every :data:`SAMPLE_STEP_M` metres, with the main track's ``width`` split evenly to
each side (the sides and kerbs beyond it are off the track, as for TORCS's ``trackPos``).
Numbers are converted from their ``unit`` attribute; a number without one is in SI units
(metres, radians), as TORCS reads it.

Heights and banking follow TORCS's track builder (``CreateSegRing`` in its ``track4.cpp``), see
:class:`_HeightProfile`. A figure-eight (Wheel 2, which turns 0 degrees in all and crosses itself
on a bridge) closes on position, like every track: its heading total is a whole number of turns.
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from racing.tracks.errors import TrackError
from racing.tracks.geometry import MAX_LENGTH_M, TrackSpec

SAMPLE_STEP_M = 2.0
MAX_CLOSURE_GAP_M = 5.0
"""The last segment must end within this distance of the start line, heading the same way."""
MAX_CLOSURE_HEADING_DEG = 5.0
MAX_CLOSURE_HEIGHT_M = 1.0
"""The last segment must end within this height of where the first starts."""
MAX_TURN_STEPS = 10_000
MAX_PROFILE_STEPS = 100_000
"""A height profile's steps: a segment of the longest length a track may be, every half metre."""
UNITS = {"m": 1.0, "km": 1000.0, "cm": 0.01, "mm": 0.001, "ft": 0.3048, "in": 0.0254,
         "deg": math.pi / 180.0, "rad": 1.0, "%": 0.01}
_DOCTYPE = re.compile(r"<!DOCTYPE.*?\]>", re.DOTALL)
_ENTITY = re.compile(r"&[A-Za-z][\w.-]*;")


def _parse(path: Path) -> ET.Element:
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        raise TrackError(path, "no such TORCS track file") from None
    except OSError as err:
        raise TrackError(path, f"cannot be read ({err})") from None
    # TORCS files pull shared surfaces and objects in through external entities; the
    # main track's geometry never needs them
    text = _ENTITY.sub("", _DOCTYPE.sub("", text, count=1))
    try:
        return ET.fromstring(text)
    except ET.ParseError as err:
        raise TrackError(path, f"is not valid XML: {err}") from None


def _section(parent: ET.Element, name: str, path: Path) -> ET.Element:
    for child in parent.findall("section"):
        if child.get("name") == name:
            return child
    raise TrackError(path, f"has no section {name!r} (is it a TORCS track XML?)")


def _number(section: ET.Element, name: str, path: Path, default: float | None = None) -> float:
    for child in section.findall("attnum"):
        if child.get("name") == name:
            unit = child.get("unit")
            if unit is not None and unit not in UNITS:
                raise TrackError(path, f"section {section.get('name')!r}: {name} has an unknown unit {unit!r}")
            try:
                value = float(child.get("val", "")) * UNITS.get(unit, 1.0)
            except ValueError:
                raise TrackError(path, f"section {section.get('name')!r}: {name} is not a number: "
                                       f"{child.get('val')!r}") from None
            if not math.isfinite(value):
                raise TrackError(path, f"section {section.get('name')!r}: {name} is NaN or infinite")
            return value
    if default is None:
        raise TrackError(path, f"section {section.get('name')!r} has no {name}")
    return default


def _optional(section: ET.Element, name: str, path: Path) -> float | None:
    """The number ``name`` of ``section``, or None where the section does not give it."""
    if not any(child.get("name") == name for child in section.findall("attnum")):
        return None
    return _number(section, name, path)


def _hermite(p0: float, p1: float, t0: float, t1: float, t: float) -> float:
    """TORCS's ``TrackSpline``: the cubic from ``p0`` to ``p1`` with end slopes ``t0``, ``t1`` (per unit t)."""
    h1 = 3.0 * t * t - 2.0 * t**3
    return (1.0 - h1) * p0 + h1 * p1 + (t**3 - 2.0 * t * t + t) * t0 + (t**3 - t * t) * t1


class _HeightProfile:
    """The heights of the road's left and right edges, segment by segment, as TORCS builds them.

    Each segment starts where the last ended, unless it sets ``z start`` (both edges) or ``z
    start left`` / ``z start right``; it ends at ``z end`` (or ``z end left`` / ``right``), or
    else ``grade`` times its length above its start (a grade, once given, holds for the segments
    after it), or else level. ``banking start`` / ``banking end`` then tilt each end about its
    centre (positive raises the left edge). Between the ends a ``spline`` profile (the default)
    follows TORCS's Hermite cubic with the end slopes ``profil start tangent`` / ``profil end
    tangent`` (a segment's start slope is the last one's end slope; the end slope, once given,
    holds), evaluated at the segment's ``profil steps`` (or its length over ``profil steps
    length``, plus one) and straight between them; a ``linear`` profile is one straight step.
    """

    def __init__(self, width_m: float, main: ET.Element, path: Path) -> None:
        self.width_m = width_m
        self.step_length_m = _number(main, "profil steps length", path, default=0.0)
        self.path = path
        self.z_left = self.z_right = 0.0
        self.slope_left = self.slope_right = 0.0
        self.grade: float | None = None

    def segment(self, segment: ET.Element, length_m: float):
        """The edges' heights along ``segment`` (``length_m`` long): a function of the fraction
        of its length travelled, giving (left, right) metres."""
        path = self.path
        get = lambda name: _optional(segment, name, path)  # noqa: E731
        zsl = _number(segment, "z start left", path, default=self.z_left)
        zsr = _number(segment, "z start right", path, default=self.z_right)
        zel = _number(segment, "z end left", path, default=self.z_left)
        zer = _number(segment, "z end right", path, default=self.z_right)
        zs, ze = get("z start"), get("z end")
        self.grade = _number(segment, "grade", path, default=self.grade) if get("grade") is not None else self.grade
        if zs is not None:
            zsl = zsr = zs
        else:
            zs = (zsl + zsr) / 2.0
        if ze is not None:
            zel = zer = ze
        elif self.grade is not None:
            ze = zs + length_m * self.grade
        else:
            ze = (zel + zer) / 2.0
        bank_start = _number(segment, "banking start", path, default=math.atan2(zsl - zsr, self.width_m))
        bank_end = _number(segment, "banking end", path, default=math.atan2(zel - zer, self.width_m))
        for name, angle in (("banking start", bank_start), ("banking end", bank_end)):
            if abs(angle) >= math.pi / 2.0:
                raise TrackError(path, f"segment {segment.get('name')!r}: {name} must be within ±90 degrees")
        half = self.width_m / 2.0
        zsl, zsr = zs + math.tan(bank_start) * half, zs - math.tan(bank_start) * half
        zel, zer = ze + math.tan(bank_end) * half, ze - math.tan(bank_end) * half
        if (_text(segment, "profil") or "spline") == "spline":
            steps = int(_number(segment, "profil steps", path, default=1.0))
            if steps == 1:
                step_length = _number(segment, "profil steps length", path, default=self.step_length_m)
                if step_length > 0.0:
                    steps = int(length_m / step_length) + 1
            start_left = _number(segment, "profil start tangent left", path, default=self.slope_left)
            start_right = _number(segment, "profil start tangent right", path, default=self.slope_right)
            self.slope_left = _number(segment, "profil end tangent left", path, default=self.slope_left)
            self.slope_right = _number(segment, "profil end tangent right", path, default=self.slope_right)
            start, end = get("profil start tangent"), get("profil end tangent")
            if start is not None:
                start_left = start_right = start
            if end is not None:
                self.slope_left = self.slope_right = end
        else:
            steps = 1
            start_left = self.slope_left = (zel - zsl) / length_m
            start_right = self.slope_right = (zer - zsr) / length_m
        if not 1 <= steps <= MAX_PROFILE_STEPS:
            raise TrackError(path, f"segment {segment.get('name')!r}: {steps} profile steps; 1 to "
                                   f"{MAX_PROFILE_STEPS} are read")
        knots = np.linspace(0.0, 1.0, steps + 1)
        left = [_hermite(zsl, zel, start_left * length_m, self.slope_left * length_m, t) for t in knots]
        right = [_hermite(zsr, zer, start_right * length_m, self.slope_right * length_m, t) for t in knots]
        self.z_left, self.z_right = left[-1], right[-1]
        return lambda fraction: (np.interp(fraction, knots, left), np.interp(fraction, knots, right))


def _text(section: ET.Element, name: str) -> str | None:
    for child in section.findall("attstr"):
        if child.get("name") == name:
            return child.get("val")
    return None


def _turn_steps(segment: ET.Element, main: ET.Element, path: Path) -> list[tuple[float, float]]:
    """A turn's circular pieces, (radius m, arc rad) each, as TORCS builds them.

    A turn with an ``end radius`` is cut into the steps of its height profile (``profil
    steps``, or its length over ``profil steps length``; one for a ``linear`` profile), of
    equal length, with radii from ``radius`` to ``end radius`` in equal increments, the length
    scaled so the arcs add up to ``arc``; with one step TORCS keeps the start radius.
    """
    where = f"segment {segment.get('name')!r}"
    radius = _number(segment, "radius", path)
    end_radius = _number(segment, "end radius", path, default=radius)
    arc = _number(segment, "arc", path)
    if min(radius, end_radius) <= 0.0 or arc <= 0.0:
        raise TrackError(path, f"{where}: radius, end radius and arc must be positive")
    length = arc * (radius + end_radius) / 2.0
    if length > MAX_LENGTH_M:
        raise TrackError(path, f"{where} is {length:.0f} m long; a track is at most {MAX_LENGTH_M:.0f} m")
    if end_radius == radius:
        return [(radius, arc)]
    steps = 1
    if (_text(segment, "profil") or "spline") == "spline":
        steps = int(_number(segment, "profil steps", path, default=1.0))
        if steps == 1:
            step_length = _number(segment, "profil steps length", path,
                                  default=_number(main, "profil steps length", path, default=0.0))
            if step_length > 0.0:
                steps = int(length / step_length) + 1
    if steps <= 1:
        return [(radius, length / radius)]
    if steps > MAX_TURN_STEPS:
        raise TrackError(path, f"{where}: {steps} profile steps; at most {MAX_TURN_STEPS} are read")
    radii = [radius + (end_radius - radius) * k / (steps - 1) for k in range(steps)]
    step_length = length / steps * arc / sum(length / steps / r for r in radii)
    return [(r, step_length / r) for r in radii]


def read_torcs_track(path: str | Path, split: str = "test", name: str | None = None) -> TrackSpec:
    """The main track of a TORCS track XML as a :class:`TrackSpec` (closed, start line first),
    with its heights and banking where the track has any."""
    path = Path(path)
    root = _parse(path)
    main = _section(root, "Main Track", path)
    width_m = _number(main, "width", path)
    if width_m <= 0.0:
        raise TrackError(path, f"the main track's width must be positive, not {width_m}")
    segments = _section(main, "Track Segments", path).findall("section")
    if not segments:
        raise TrackError(path, "has no track segments")
    profile = _HeightProfile(width_m, main, path)
    x, y, heading = 0.0, 0.0, 0.0
    points = [(x, y)]
    heights = []  # (left, right) edge heights at each point after the first
    travelled = 0.0
    for segment in segments:
        if travelled > MAX_LENGTH_M:
            raise TrackError(path, f"the segments run past {MAX_LENGTH_M:.0f} m, the longest a track may be")
        kind = _text(segment, "type")
        along = []  # distance of each new point from the segment's start
        if kind == "str":
            length = _number(segment, "lg", path)
            if not 0.0 < length <= MAX_LENGTH_M:
                raise TrackError(path, f"segment {segment.get('name')!r}: lg must be positive and at most "
                                       f"{MAX_LENGTH_M:.0f} m, not {length}")
            steps = max(1, math.ceil(length / SAMPLE_STEP_M))
            for k in range(steps):
                x += length / steps * math.cos(heading)
                y += length / steps * math.sin(heading)
                points.append((x, y))
                along.append(length * (k + 1) / steps)
        elif kind in ("lft", "rgt"):
            sign = 1.0 if kind == "lft" else -1.0
            length = 0.0
            for radius, arc in _turn_steps(segment, main, path):
                steps = max(1, math.ceil(arc * radius / SAMPLE_STEP_M))
                dtheta = arc / steps
                chord = 2.0 * radius * math.sin(dtheta / 2.0)  # exact on a circle
                for k in range(steps):
                    x += chord * math.cos(heading + sign * dtheta / 2.0)
                    y += chord * math.sin(heading + sign * dtheta / 2.0)
                    heading += sign * dtheta
                    points.append((x, y))
                    along.append(length + radius * arc * (k + 1) / steps)
                length += radius * arc
        else:
            raise TrackError(path, f"segment {segment.get('name')!r} has type {kind!r}; expected str, lft or rgt")
        travelled += length
        # TORCS's profile runs over the turn's nominal length, the arc at its mean radius
        nominal = length if kind == "str" else _number(segment, "arc", path) * (
            _number(segment, "radius", path) + _number(segment, "end radius", path,
                                                       default=_number(segment, "radius", path))) / 2.0
        heights_at = profile.segment(segment, nominal)
        if not heights:
            start_heights = tuple(float(z) for z in heights_at(0.0))
        left, right = heights_at(np.array(along) / length)
        heights.extend(zip(left, right))
    gap = math.hypot(x, y)
    turned = math.degrees(heading)
    turns = round(turned / 360.0)
    if gap > MAX_CLOSURE_GAP_M or abs(turned - 360.0 * turns) > MAX_CLOSURE_HEADING_DEG or abs(turns) > 1:
        raise TrackError(path, f"the segments do not close: they end {gap:.1f} m from the start line "
                               f"after turning {turned:.1f} degrees in all")
    centre = np.array(points[:-1])  # the last point is the start line again
    # a small closure error is spread along the lap, so the loop joins without a kink
    spread = np.linspace(0.0, 1.0, len(centre), endpoint=False)
    centre -= spread[:, None] * (np.array(points[-1]) - centre[0])
    edges = np.array([start_heights] + heights[:-1])
    closure = np.array(heights[-1]) - edges[0]
    if np.abs(closure).max() > MAX_CLOSURE_HEIGHT_M:
        raise TrackError(path, f"the segments do not close in height: they end {closure.mean():+.1f} m "
                               "from the start line's height")
    z_m = bank_deg = None
    if np.any(edges != 0.0):
        edges = edges - spread[:, None] * closure
        z_m = (edges[:, 0] + edges[:, 1]) / 2.0
        bank_deg = np.degrees(np.arctan2(edges[:, 0] - edges[:, 1], width_m))
    half = np.full(len(centre), width_m / 2.0)
    headers = [child for child in root.findall("section") if child.get("name") == "Header"]
    title = name if name is not None else (_text(headers[0], "name") if headers else None)
    return TrackSpec(name=title or path.stem, split=split,
                     provenance=f"imported from TORCS's {path.name} (GPL-2.0-or-later)",
                     centerline_m=centre, width_left_m=half, width_right_m=half.copy(), smoothing_m=0.0,
                     z_m=z_m, bank_deg=bank_deg)
