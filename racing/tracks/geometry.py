"""From track data to track geometry: smoothing, resampling, edges, curvature and checks.

A :class:`TrackSpec` is what a track file holds: a closed centre line and its widths, and
optionally the road's height and banking at each point (a track in three dimensions).
:func:`build_track` smooths it with a periodic cubic spline, resamples it at an even arc-length
spacing and derives everything the simulator needs (a :class:`Track`). It rejects, with a
:class:`TrackError` naming the source, every input that would make a broken world: too few
points, NaN or inf, points far from the origin, widths outside 1-50 m, a loop that does not
close, edges that fold over in a turn too tight for its width, a centre line that crosses
itself (unless one pass is a bridge over the other), sections that overlap, a grade steeper than
:data:`MAX_GRADE` or banking beyond :data:`MAX_BANK_DEG`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.interpolate import splev, splprep
from scipy.spatial import cKDTree

from racing.tracks.errors import TrackError

SPLITS = ("train", "dev", "val", "test")
"""train: trained on; dev: watched while training; val: for choosing among trained agents, never
trained on; test: held out for the report."""
REPORT_SPLITS = ("train", "dev", "test")
"""The splits of ``--tracks all``: the project's tracks, as every model card reports them."""
MIN_POINTS = 4
RESOLUTION_M = 2.0
"""Arc-length spacing of the resampled centre line, in metres."""
MIN_LENGTH_M = 100.0
MAX_LENGTH_M = 50_000.0
MAX_COORDINATE_M = 25_000.0
"""Centre-line coordinates stay within this of the origin: far out, the simulator's 32-bit floats
lose the centimetres it drives by (a 50 km loop fits around the origin)."""
MIN_WIDTH_M = 1.0
MAX_WIDTH_M = 50.0
"""Each side's width, centre line to road edge: the car (1.9 m wide) fits, and the world stays bounded."""
MAX_CLOSING_GAP_RATIO = 3.0
"""A loop closes when its last point is at most this many median spacings from the first."""
MAX_HEIGHT_M = 1_000.0
"""Heights stay within this of zero."""
MAX_GRADE = 0.25
"""The steepest rise or fall between two points, as a fraction of the distance (25%)."""
MAX_BANK_DEG = 30.0
BRIDGE_CLEARANCE_M = 4.5
"""Where the centre line crosses itself, the two passes are at least this far apart in height: a
car (about 1.3 m high) fits under the bridge, and the sonar's edge walls of each pass, which stop
midway between the two, leave each pass's rays (0.5 m above its road) 2 m or more of room."""


@dataclass(frozen=True, eq=False)
class TrackSpec:
    """A track as stored: a closed centre line (metres) with widths to each side (metres)."""

    name: str
    split: str
    provenance: str
    centerline_m: np.ndarray  # (N, 2) x, y; the loop closes from the last point to the first
    width_left_m: np.ndarray  # (N,) from the centre line to the left road edge
    width_right_m: np.ndarray  # (N,) from the centre line to the right road edge
    smoothing_m: float = 0.0  # RMS distance the spline may pass from the points; 0 interpolates
    z_m: np.ndarray | None = None  # (N,) height of the centre line; None: flat (z = 0)
    bank_deg: np.ndarray | None = None  # (N,) or a scalar, positive raises the left edge; None: level


@dataclass(frozen=True, eq=False)
class Track:
    """A track resampled every :data:`RESOLUTION_M` metres along its smoothed centre line.

    Index 0 is the start line; points run in the driving direction. ``normal`` points left.
    ``curvature`` is signed, positive in a left turn (1/m). Lengths and arc positions are measured
    in plan (seen from above), as TORCS measures them. A flat track has ``z_m``, ``bank_rad`` and
    ``grade`` None, and every flat track takes the code paths it took before tracks had heights.
    """

    name: str
    split: str
    provenance: str
    source: str
    s_m: np.ndarray  # (n,) arc length of each point from the start line
    xy_m: np.ndarray  # (n, 2)
    tangent: np.ndarray  # (n, 2) unit
    normal: np.ndarray  # (n, 2) unit, pointing left
    curvature: np.ndarray  # (n,) 1/m
    width_left_m: np.ndarray  # (n,)
    width_right_m: np.ndarray  # (n,)
    length_m: float
    spec: TrackSpec = field(repr=False)
    u: np.ndarray = field(repr=False)  # (n,) spline parameter of each point
    z_m: np.ndarray | None = field(default=None, repr=False)  # (n,) centre-line height
    bank_rad: np.ndarray | None = field(default=None, repr=False)  # (n,) positive: the left edge higher
    grade: np.ndarray | None = field(default=None, repr=False)  # (n,) dz/ds along the centre line

    @property
    def n_points(self) -> int:
        return len(self.s_m)

    @property
    def elevated(self) -> bool:
        """Whether the track has heights or banking (a flat track has neither)."""
        return self.z_m is not None

    def climb_m(self) -> float:
        """The total height gained over a lap (0 on a flat track)."""
        if self.z_m is None:
            return 0.0
        rise = np.diff(np.append(self.z_m, self.z_m[0]))
        return float(rise[rise > 0].sum())

    @property
    def direction(self) -> str:
        """``anticlockwise`` or ``clockwise``, seen from above."""
        x, y = self.xy_m[:, 0], self.xy_m[:, 1]
        area2 = float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))
        return "anticlockwise" if area2 > 0 else "clockwise"

    def edges(self, extra_left_m: float | np.ndarray = 0.0, extra_right_m: float | np.ndarray = 0.0):
        """Left and right edge polylines, each (n, 2), optionally widened by extra metres."""
        left = self.xy_m + self.normal * (self.width_left_m + extra_left_m)[:, None]
        right = self.xy_m - self.normal * (self.width_right_m + extra_right_m)[:, None]
        return left, right


def build_track(spec: TrackSpec, source: str | Path) -> Track:
    """Validate a :class:`TrackSpec` and derive its geometry; raises :class:`TrackError`."""
    track, _ = _derive(spec, source)
    _check_centre_line_simple(track, source)
    _check_edges_do_not_fold(track, source)
    _check_sections_do_not_overlap(track, source)
    return track


def fit_widths_to_turns(spec: TrackSpec, source: str | Path, margin: float = 0.85) -> tuple[TrackSpec, int]:
    """Narrow the inner width wherever a turn is tighter than it, to ``margin`` times the radius.

    Real circuits have hairpins whose centre-line radius is smaller than the road's width
    there (the inside is a point). Imports use this; a hand-written track file that folds is an
    error. Returns the new spec and how many points were narrowed.
    """
    track, u_points = _derive(spec, source)
    u = track.u
    n_in = len(u_points)
    with np.errstate(divide="ignore"):
        limit = margin / np.abs(track.curvature)
    limit_left = np.where(track.curvature > 0, limit, np.inf)
    limit_right = np.where(track.curvature < 0, limit, np.inf)
    bounds = np.concatenate([[u_points[-1] - 1.0], u_points, [u_points[0] + 1.0]])
    wl = np.broadcast_to(np.asarray(spec.width_left_m, dtype=float), (n_in,)).copy()
    wr = np.broadcast_to(np.asarray(spec.width_right_m, dtype=float), (n_in,)).copy()
    narrowed = 0
    for k in range(n_in):
        lo, hi = bounds[k], bounds[k + 2]
        window = ((u >= lo) & (u <= hi)) | ((u - 1.0 >= lo) & (u - 1.0 <= hi)) | ((u + 1.0 >= lo) & (u + 1.0 <= hi))
        if not window.any():
            continue
        new_l = min(wl[k], float(limit_left[window].min()))
        new_r = min(wr[k], float(limit_right[window].min()))
        if new_l < wl[k] or new_r < wr[k]:
            narrowed += 1
        wl[k], wr[k] = new_l, new_r
    return replace(spec, width_left_m=wl, width_right_m=wr), narrowed


def _derive(spec: TrackSpec, source) -> tuple[Track, np.ndarray]:
    xy, wl, wr, z, bank = _validated_points(spec, source)
    tck, u_points = _fit_spline(xy, spec.smoothing_m, source)
    length = _spline_length(tck)
    n = max(int(round(length / RESOLUTION_M)), 8)
    u = _u_at_even_arc_length(tck, n)
    x, y = splev(u, tck)
    dx, dy = splev(u, tck, der=1)
    ddx, ddy = splev(u, tck, der=2)
    speed = np.hypot(dx, dy)
    if not np.all(speed > 1e-9):
        raise TrackError(source, "the smoothed centre line has a cusp (points double back on themselves)")
    tangent = np.stack([dx, dy], axis=1) / speed[:, None]
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    curvature = (dx * ddy - dy * ddx) / speed**3
    xy_n = np.stack([x, y], axis=1)
    seg = np.linalg.norm(np.roll(xy_n, -1, axis=0) - xy_n, axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg[:-1])])
    width_left = _periodic_interp(u, u_points, wl)
    width_right = _periodic_interp(u, u_points, wr)
    track = Track(
        name=spec.name,
        split=spec.split,
        provenance=spec.provenance,
        source=str(source),
        s_m=s,
        xy_m=xy_n,
        tangent=tangent,
        normal=normal,
        curvature=curvature,
        width_left_m=width_left,
        width_right_m=width_right,
        length_m=float(seg.sum()),
        spec=spec,
        u=u,
    )
    if z is not None:
        z_n = _periodic_interp(u, u_points, z)
        ahead, behind = np.roll(z_n, -1) - z_n, z_n - np.roll(z_n, 1)
        track = replace(track, z_m=z_n, bank_rad=np.radians(_periodic_interp(u, u_points, bank)),
                        grade=(ahead / seg + behind / np.roll(seg, 1)) / 2.0)
    return track, u_points


def _validated_points(spec: TrackSpec, source):
    """The distinct points of ``spec``: x, y, widths, and heights and banking (None when flat)."""
    if spec.split not in SPLITS:
        raise TrackError(source, f"split must be one of {', '.join(SPLITS)}, not {spec.split!r}")
    if not spec.name:
        raise TrackError(source, "the track has no name")
    xy = np.asarray(spec.centerline_m, dtype=float)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise TrackError(source, f"the centre line must be a list of [x, y] points, got shape {xy.shape}")
    n = len(xy)
    if n < MIN_POINTS:
        raise TrackError(source, f"a track needs at least {MIN_POINTS} distinct points, this one has {n}")
    wl = np.broadcast_to(np.asarray(spec.width_left_m, dtype=float), (n,)).copy()
    wr = np.broadcast_to(np.asarray(spec.width_right_m, dtype=float), (n,)).copy()
    elevated = spec.z_m is not None or spec.bank_deg is not None
    z = np.broadcast_to(np.asarray(0.0 if spec.z_m is None else spec.z_m, dtype=float), (n,)).copy()
    bank = np.broadcast_to(np.asarray(0.0 if spec.bank_deg is None else spec.bank_deg, dtype=float), (n,)).copy()
    for label, values in (("centre line", xy), ("left width", wl), ("right width", wr), ("z_m", z),
                          ("bank_deg", bank)):
        bad = ~np.isfinite(values)
        if bad.any():
            row = int(np.argwhere(bad)[0][0])
            raise TrackError(source, f"the {label} has a NaN or infinite value at point {row}")
    far = np.abs(xy).max(axis=1) > MAX_COORDINATE_M
    if far.any():
        row = int(np.argmax(far))
        raise TrackError(source, f"point {row} ({xy[row, 0]:g}, {xy[row, 1]:g}) m is more than "
                                 f"{MAX_COORDINATE_M:.0f} m from the origin; move the track nearer to it")
    for label, values in (("left width", wl), ("right width", wr)):
        bad = (values < MIN_WIDTH_M) | (values > MAX_WIDTH_M)
        if bad.any():
            row = int(np.argmax(bad))
            raise TrackError(source, f"the {label} must be {MIN_WIDTH_M:g} to {MAX_WIDTH_M:g} m, "
                                     f"but is {values[row]:g} m at point {row}")
    high = np.abs(z) > MAX_HEIGHT_M
    if high.any():
        row = int(np.argmax(high))
        raise TrackError(source, f"z_m[{row}] is {z[row]:g} m; heights must be within ±{MAX_HEIGHT_M:.0f} m")
    steep = np.abs(bank) > MAX_BANK_DEG
    if steep.any():
        row = int(np.argmax(steep))
        raise TrackError(source, f"bank_deg[{row}] is {bank[row]:g} degrees; banking must be within "
                                 f"±{MAX_BANK_DEG:g} degrees")
    if not (np.isfinite(spec.smoothing_m) and spec.smoothing_m >= 0):
        raise TrackError(source, f"smoothing_m must be a finite number >= 0, not {spec.smoothing_m!r}")
    step = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    keep = np.concatenate([[True], step > 1e-6])
    xy, wl, wr, z, bank = xy[keep], wl[keep], wr[keep], z[keep], bank[keep]
    if len(xy) > 1 and np.linalg.norm(xy[-1] - xy[0]) <= 1e-6:
        xy, wl, wr, z, bank = xy[:-1], wl[:-1], wr[:-1], z[:-1], bank[:-1]
    if len(xy) < MIN_POINTS:
        raise TrackError(source, f"a track needs at least {MIN_POINTS} distinct points, this one has {len(xy)}")
    spacing = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    gap = float(np.linalg.norm(xy[-1] - xy[0]))
    loop_m = float(spacing.sum()) + gap
    if not MIN_LENGTH_M <= loop_m <= MAX_LENGTH_M:
        raise TrackError(
            source, f"the loop is {loop_m:.0f} m long; tracks must be {MIN_LENGTH_M:.0f} to {MAX_LENGTH_M:.0f} m"
        )
    median = float(np.median(spacing))
    if gap > MAX_CLOSING_GAP_RATIO * median:
        raise TrackError(
            source,
            f"the loop does not close: its last point is {gap:.1f} m from its first, "
            f"while points are {median:.1f} m apart (median)",
        )
    if not elevated:
        return xy, wl, wr, None, None
    run = np.linalg.norm(np.roll(xy, -1, axis=0) - xy, axis=1)
    grade = np.abs(np.roll(z, -1) - z) / run
    if grade.max() > MAX_GRADE:
        k = int(np.argmax(grade))
        raise TrackError(source, f"z_m: the grade from point {k} to point {(k + 1) % len(xy)} is "
                                 f"{grade[k]:.0%}; at most {MAX_GRADE:.0%} is drivable")
    return xy, wl, wr, z, bank


def _fit_spline(xy: np.ndarray, smoothing_m: float, source):
    closed = np.vstack([xy, xy[:1]])
    s = len(xy) * smoothing_m**2
    try:
        tck, u = splprep([closed[:, 0], closed[:, 1]], s=s, per=1, k=3, quiet=1)
    except (ValueError, TypeError) as err:
        raise TrackError(source, f"the centre line cannot be smoothed into a closed curve ({err})") from None
    return tck, u[:-1]


def _spline_length(tck) -> float:
    u = np.linspace(0.0, 1.0, 20001)
    x, y = splev(u, tck)
    return float(np.hypot(np.diff(x), np.diff(y)).sum())


def _u_at_even_arc_length(tck, n: int) -> np.ndarray:
    u_fine = np.linspace(0.0, 1.0, max(20 * n, 20001))
    x, y = splev(u_fine, tck)
    s_fine = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    targets = np.arange(n) * (s_fine[-1] / n)
    return np.interp(targets, s_fine, u_fine)


def _periodic_interp(u: np.ndarray, u_points: np.ndarray, values: np.ndarray) -> np.ndarray:
    return np.interp(u, u_points, values, period=1.0)


def _segment_crossings(starts: np.ndarray, ends: np.ndarray, skip_pair) -> list[tuple[int, int, np.ndarray]]:
    """Pairs of segments that properly cross, found through a k-d tree of segment midpoints."""
    mid = 0.5 * (starts + ends)
    half = 0.5 * np.linalg.norm(ends - starts, axis=1)
    tree = cKDTree(mid)
    pairs = np.array(sorted(tree.query_pairs(r=2.0 * float(half.max()) + 1e-9)), dtype=int).reshape(-1, 2)
    if len(pairs) == 0:
        return []
    i, j = pairs[:, 0], pairs[:, 1]
    p, r = starts[i], ends[i] - starts[i]
    q, t = starts[j], ends[j] - starts[j]
    denom = r[:, 0] * t[:, 1] - r[:, 1] * t[:, 0]
    qp = q - p
    with np.errstate(divide="ignore", invalid="ignore"):
        a = (qp[:, 0] * t[:, 1] - qp[:, 1] * t[:, 0]) / denom
        b = (qp[:, 0] * r[:, 1] - qp[:, 1] * r[:, 0]) / denom
    hit = (np.abs(denom) > 1e-12) & (a > 0) & (a < 1) & (b > 0) & (b < 1)
    found = []
    for k in np.flatnonzero(hit):
        if not skip_pair(int(i[k]), int(j[k]), float(a[k]), float(b[k])):
            found.append((int(i[k]), int(j[k]), p[k] + a[k] * r[k]))
    return found


def _bridged(track: Track, i: int, j: int, a: float, b: float) -> bool:
    """Whether segment ``i`` (at fraction ``a``) passes over or under segment ``j`` (at ``b``)
    with at least :data:`BRIDGE_CLEARANCE_M` between them."""
    if track.z_m is None:
        return False
    n = track.n_points
    z = track.z_m
    zi = z[i % n] + a * (z[(i + 1) % n] - z[i % n])
    zj = z[j % n] + b * (z[(j + 1) % n] - z[j % n])
    return abs(zi - zj) >= BRIDGE_CLEARANCE_M


def _check_centre_line_simple(track: Track, source) -> None:
    n = track.n_points
    starts, ends = track.xy_m, np.roll(track.xy_m, -1, axis=0)

    def allowed(i: int, j: int, a: float, b: float) -> bool:
        return min((i - j) % n, (j - i) % n) <= 1 or _bridged(track, i, j, a, b)

    crossings = _segment_crossings(starts, ends, allowed)
    if crossings:
        i, j, point = crossings[0]
        where = (f"the centre line crosses itself at ({point[0]:.0f}, {point[1]:.0f}) m, "
                 f"{track.s_m[i]:.0f} m and {track.s_m[j]:.0f} m from the start; ")
        if track.z_m is None:
            raise TrackError(source, where + "a flat world cannot hold a figure-eight")
        raise TrackError(source, where + f"a bridge needs its passes at least {BRIDGE_CLEARANCE_M:g} m apart "
                                         "in height (z_m)")


def _check_edges_do_not_fold(track: Track, source) -> None:
    inner_width = np.where(track.curvature > 0, track.width_left_m, track.width_right_m)
    fold = np.abs(track.curvature) * inner_width >= 1.0
    if fold.any():
        k = int(np.argmax(np.abs(track.curvature) * inner_width))
        radius = 1.0 / abs(track.curvature[k])
        raise TrackError(
            source,
            f"the edges fold over themselves {track.s_m[k]:.0f} m from the start: the turn's radius "
            f"({radius:.1f} m) is tighter than the track's width on its inner side ({inner_width[k]:.1f} m)",
        )


def _check_sections_do_not_overlap(track: Track, source) -> None:
    n = track.n_points
    left, right = track.edges()
    starts = np.vstack([left, right])
    ends = np.vstack([np.roll(left, -1, axis=0), np.roll(right, -1, axis=0)])

    def allowed(i: int, j: int, a: float, b: float) -> bool:
        if _bridged(track, i, j, a, b):
            return True
        if (i < n) != (j < n):
            return False
        i, j = i % n, j % n
        return min((i - j) % n, (j - i) % n) <= 1

    crossings = _segment_crossings(starts, ends, allowed)
    if crossings:
        i, _, point = crossings[0]
        raise TrackError(
            source,
            f"the track's edges cross at ({point[0]:.0f}, {point[1]:.0f}) m, "
            f"{track.s_m[i % n]:.0f} m from the start: two sections overlap or a turn is too tight for its width",
        )
