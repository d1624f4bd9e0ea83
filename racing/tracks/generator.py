"""Seeded procedural tracks: same seed, same track, written in the track file format."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from racing.tracks.errors import TrackError
from racing.tracks.geometry import TrackSpec, build_track

MAX_ATTEMPTS = 200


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


def generate_track_spec(seed: int, split: str = "train", style: str = "flowing") -> TrackSpec:
    """A closed track of about 2–5 km and 10–15 m width, drawn from ``seed``.

    Control points sit at jittered angles around a centre with random radii (as in gymnasium's
    CarRacing); a periodic spline through them makes the centre line. Draws that fail the
    track checks (crossings, folds, overlaps) are redrawn from the same generator. ``style`` is
    ``"flowing"`` (sweeping turns) or ``"technical"`` (more and tighter turns, down to hairpins).
    """
    if style not in STYLES:
        raise TrackError(f"procedural-{seed}", f"unknown style {style!r}; styles are {', '.join(STYLES)}")
    p = STYLES[style]
    rng = np.random.default_rng(seed)
    for _ in range(MAX_ATTEMPTS):
        n = int(rng.integers(*p.points))
        base = 2.0 * np.pi * np.arange(n) / n
        angles = base + rng.uniform(-p.angle_jitter, p.angle_jitter, n) * (2.0 * np.pi / n)
        mean_radius = rng.uniform(*p.mean_radius_m)
        radii = mean_radius * rng.uniform(p.radius_spread, 1.0, n)
        points = np.stack([radii * np.cos(angles), radii * np.sin(angles)], axis=1)
        if rng.random() < 0.5:
            points = points[::-1]
        points = np.roll(points, -int(rng.integers(n)), axis=0)
        half_width = rng.uniform(5.0, 7.5)
        spec = TrackSpec(
            name=f"procedural-{seed}" if style == "flowing" else f"procedural-{style}-{seed}",
            split=split,
            provenance=f"procedural generator, seed {seed}",
            centerline_m=points,
            width_left_m=np.array(half_width),
            width_right_m=np.array(half_width),
            smoothing_m=0.0,
        )
        try:
            track = build_track(spec, spec.name)
        except TrackError:
            continue
        min_radius = 1.0 / float(np.abs(track.curvature).max())
        if 2000.0 <= track.length_m <= 5000.0 and min_radius >= p.min_turn_radius_widths * half_width:
            return spec
    raise TrackError(f"procedural-{seed}", f"no valid track after {MAX_ATTEMPTS} draws")
