"""``racing telemetry``'s two runs: record drivers on tracks and draw them, and overlay two drivers.

They sit above both :mod:`racing.evaluation.telemetry` (the recording and its file) and
:mod:`racing.evaluation.telemetry_plots` (the figures, which read the recording's type), so
neither of those imports the other.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from racing.evaluation.rollout import Driver, EpisodeCap
from racing.evaluation.telemetry import Telemetry, TelemetryError, load, record, save, slug
from racing.evaluation.telemetry_plots import plot_compare, plot_end, plot_map, plot_speed


def record_tracks(drivers: dict[str, Driver], tracks: list[str], seed: int, cap: EpisodeCap, out: str | Path,
                  log: Callable[[str], None] = print, episode: int = 0) -> None:
    """Record every driver on every track in evaluate's episode ``episode``: ``out/<track>/<driver>.npz``
    (``out/<track>/episode-K/`` for an episode K past 0), the track's ``map.png`` and ``speed.png``
    (all its drivers), and ``<driver>_end.png`` where a driver that sees the camera ended the
    episode itself (the frames and rays of its last seconds)."""
    for track in tracks:
        recorded = []
        for label, driver in drivers.items():
            telemetry, result = record(driver, label, track, seed, cap, episode)
            folder = Path(out) / slug(telemetry.track) / (f"episode-{episode}" if episode else "")
            path = folder / f"{slug(label)}.npz"
            save(telemetry, path)
            recorded.append(telemetry)
            log(f"wrote {path}: {label} on {telemetry.track}, {result.distance_m:.0f} m, ended by {result.end} "
                f"after {result.sim_time_s:.1f} s")
            if telemetry.terminated and telemetry.end_frames is not None:
                plot_end(telemetry, folder / f"{slug(label)}_end.png")
                log(f"wrote {folder / f'{slug(label)}_end.png'}")
        plot_map(recorded, folder / "map.png")
        plot_speed(recorded, folder / "speed.png")
        log(f"wrote {folder / 'map.png'} and {folder / 'speed.png'}")


def compare(specs: tuple[str, str], make_driver: Callable[[str], tuple[str, Driver]], track: str | None, seed: int,
            cap: EpisodeCap, out: str | Path) -> tuple[Telemetry, Telemetry]:
    """Overlay two drivers in one figure at ``out``: each spec a telemetry file (.npz), or a
    driver that ``make_driver`` builds from it and that is recorded on ``track`` with ``seed``."""
    sides = []
    for spec in specs:
        if spec.endswith(".npz"):
            sides.append(load(spec))
        elif track is None:
            raise TelemetryError(spec, "a driver to record needs --track (or give a telemetry .npz)")
        else:
            label, driver = make_driver(spec)
            sides.append(record(driver, label, track, seed, cap)[0])
    a, b = sides
    if a.track != b.track or abs(a.track_length_m - b.track_length_m) > 1.0:
        raise TelemetryError(specs[1], f"recorded on {b.track}, not on {a.track} as {specs[0]}; compare drivers "
                                       "on one track")
    plot_compare(a, b, out)
    return a, b
