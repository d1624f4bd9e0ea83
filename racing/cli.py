"""The ``racing`` command line."""

from __future__ import annotations

from pathlib import Path

import typer

from racing.tracks.catalog import resolve_track, shipped_tracks
from racing.tracks.errors import TrackError
from racing.tracks.generator import generate_track_spec
from racing.tracks.geometry import SPLITS, build_track, fit_widths_to_turns
from racing.tracks.io import read_racetrack_csv, write_track_spec

app = typer.Typer(help="A TORCS-style modular driving pipeline on a pybullet track simulator.", no_args_is_help=True)
tracks_app = typer.Typer(help="List, show, import and generate tracks.", no_args_is_help=True)
app.add_typer(tracks_app, name="tracks")


def _fail(message: str) -> None:
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code=2)


@tracks_app.command("list")
def tracks_list() -> None:
    """Name, split, length and direction of every shipped track."""
    try:
        tracks = shipped_tracks()
    except TrackError as err:
        _fail(str(err))
    typer.echo(f"{'name':<14} {'split':<6} {'length_m':>9}  {'width_m':>9}  direction")
    for track in sorted(tracks, key=lambda t: (SPLITS.index(t.split), t.name)):
        widths = track.width_left_m + track.width_right_m
        typer.echo(f"{track.name:<14} {track.split:<6} {track.length_m:>9.0f}  "
                   f"{widths.min():>4.1f}-{widths.max():<4.1f}  {track.direction}")


@tracks_app.command("show")
def tracks_show(
    track: str = typer.Argument(..., help="A shipped track's name, or a track file (.json or .csv)."),
    out: Path = typer.Option(..., "--out", help="Where to write the PNG."),
) -> None:
    """Plot a track with its start line and driving direction."""
    from racing.tracks.plot import plot_track

    try:
        loaded = resolve_track(track)
    except TrackError as err:
        _fail(str(err))
    plot_track(loaded, out)
    typer.echo(f"wrote {out}")


@tracks_app.command("import")
def tracks_import(
    csv_file: Path = typer.Argument(..., help="A racetrack-database CSV: # x_m,y_m,w_tr_right_m,w_tr_left_m"),
    out: Path = typer.Option(..., "--out", help="The track file to write (.json)."),
    split: str = typer.Option("test", help="train, dev or test."),
    name: str = typer.Option(None, help="Track name; the CSV's file name by default."),
) -> None:
    """Convert a racetrack-database CSV into the project's track format."""
    try:
        spec = read_racetrack_csv(csv_file, split=split, name=name)
        spec, narrowed = fit_widths_to_turns(spec, csv_file)
        track = build_track(spec, csv_file)
        write_track_spec(spec, out)
    except TrackError as err:
        _fail(str(err))
    if narrowed:
        typer.echo(f"narrowed the inner width at {narrowed} points where a turn is tighter than the road is wide")
    typer.echo(f"wrote {out}: {track.name}, {track.length_m:.0f} m, {track.direction}")


@tracks_app.command("generate")
def tracks_generate(
    seed: int = typer.Option(..., help="Same seed, same track."),
    out: Path = typer.Option(..., "--out", help="The track file to write (.json)."),
    split: str = typer.Option("train", help="train, dev or test."),
) -> None:
    """Write a procedurally generated track."""
    try:
        spec = generate_track_spec(seed, split=split)
        write_track_spec(spec, out)
        track = build_track(spec, out)
    except TrackError as err:
        _fail(str(err))
    typer.echo(f"wrote {out}: {track.name}, {track.length_m:.0f} m, {track.direction}")


@app.command()
def bench(
    steps: int = typer.Option(10_000, min=1000, help="Env steps per run and mode (resets included)."),
    repeats: int = typer.Option(3, min=1, help="Runs per mode; the median is reported."),
    track: str = typer.Option("sweepfield", help="Track to drive."),
    modes: str = typer.Option("sonar,camera", help="Comma-separated observation modes."),
    seed: int = typer.Option(0),
) -> None:
    """Env steps per second and real-time factor on one core, and where the time goes."""
    import datetime
    import platform

    from racing.bench import bench_mode, pinned_to_one_core

    mode_list = [m.strip() for m in modes.split(",") if m.strip()]
    for mode in mode_list:
        if mode not in ("sonar", "camera", "both"):
            _fail(f"--modes: unknown mode {mode!r}; use sonar, camera or both")
    with pinned_to_one_core() as core:
        typer.echo(f"racing bench, {datetime.date.today()}, {platform.machine()}, "
                   f"python {platform.python_version()}, pinned to core {core}")
        typer.echo(f"track {track}, {steps} steps x {repeats} runs per mode (median), centre-line driver, "
                   "600-step episodes")
        typer.echo(f"{'mode':<8} {'steps/s':>9} {'real-time':>10} {'resets':>7} | per step, us: "
                   f"{'physics':>8} {'rays':>7} {'camera':>7} {'rest':>7}")
        for mode in mode_list:
            r = bench_mode(mode, track, steps, seed, repeats)
            b = {k: v * 1e6 for k, v in r.breakdown_s.items()}
            typer.echo(f"{r.mode:<8} {r.steps_per_s:>9.0f} {r.real_time_factor:>9.0f}x {r.resets:>7} |"
                       f"               {b['physics']:>8.1f} {b['rays']:>7.1f} {b['camera']:>7.1f} {b['rest']:>7.1f}")
