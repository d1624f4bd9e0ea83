"""Seeded procedural tracks: same seed, same track, written in the track file format."""

from __future__ import annotations

import numpy as np

from racing.tracks.errors import TrackError
from racing.tracks.geometry import TrackSpec, build_track

MAX_ATTEMPTS = 200


def generate_track_spec(seed: int, split: str = "train") -> TrackSpec:
    """A closed track of about 2–5 km and 10–15 m width, drawn from ``seed``.

    Control points sit at jittered angles around a centre with random radii (as in gymnasium's
    CarRacing); a periodic spline through them makes the centre line. Draws that fail the
    track checks (crossings, folds, overlaps) are redrawn from the same generator.
    """
    rng = np.random.default_rng(seed)
    for _ in range(MAX_ATTEMPTS):
        n = int(rng.integers(10, 17))
        base = 2.0 * np.pi * np.arange(n) / n
        angles = base + rng.uniform(-0.35, 0.35, n) * (2.0 * np.pi / n)
        mean_radius = rng.uniform(320.0, 700.0)
        radii = mean_radius * rng.uniform(0.45, 1.0, n)
        points = np.stack([radii * np.cos(angles), radii * np.sin(angles)], axis=1)
        if rng.random() < 0.5:
            points = points[::-1]
        points = np.roll(points, -int(rng.integers(n)), axis=0)
        half_width = rng.uniform(5.0, 7.5)
        spec = TrackSpec(
            name=f"procedural-{seed}",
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
        if 2000.0 <= track.length_m <= 5000.0 and min_radius >= 2.5 * half_width:
            return spec
    raise TrackError(f"procedural-{seed}", f"no valid track after {MAX_ATTEMPTS} draws")
