"""``racing tracks``: list, show, import, generate a track, and a track's reference lap."""

from __future__ import annotations

from pathlib import Path

import typer

from racing.agents.policy import SonarAgent
from racing.cli.options import AGENT_HELP, agent_file, fail, file_out, reported, seed, split
from racing.evaluation.reference import LINES, driven_laps, reference_lap
from racing.evaluation.report import plot_reference
from racing.evaluation.rollout import EpisodeCap, trace_episode
from racing.sim.car import CarParams
from racing.tracks.catalog import resolve_source, resolve_track, shipped_tracks
from racing.tracks.generator import generate_track_spec
from racing.tracks.geometry import SPLITS, build_track, fit_widths_to_turns
from racing.tracks.io import read_racetrack_csv, write_track_spec
from racing.tracks.plot import plot_track
from racing.tracks.torcs import read_torcs_track

app = typer.Typer(help="List, show, import and generate tracks.", no_args_is_help=True)


@app.command("list")
def tracks_list() -> None:
    """Name, split, length and direction of every shipped track."""
    with reported():
        tracks = shipped_tracks()
    typer.echo(f"{'name':<14} {'split':<6} {'length_m':>9}  {'width_m':>9}  direction")
    for track in sorted(tracks, key=lambda t: (SPLITS.index(t.split), t.name)):
        widths = track.width_left_m + track.width_right_m
        typer.echo(f"{track.name:<14} {track.split:<6} {track.length_m:>9.0f}  "
                   f"{widths.min():>4.1f}-{widths.max():<4.1f}  {track.direction}")


@app.command("show")
def tracks_show(
    track: str = typer.Argument(..., help="A shipped track's name, or a track file (.json or .csv)."),
    out: Path = typer.Option(..., "--out", help="Where to write the PNG.", callback=file_out),
) -> None:
    """Plot a track with its start line and driving direction."""
    with reported():
        loaded = resolve_track(track)
    plot_track(loaded, out)
    typer.echo(f"wrote {out}")


@app.command("import")
def tracks_import(
    source: Path = typer.Argument(..., help="A racetrack-database CSV (# x_m,y_m,w_tr_right_m,w_tr_left_m) "
                                             "or a TORCS track XML (tracks/road/NAME/NAME.xml of TORCS's data)."),
    out: Path = typer.Option(..., "--out", help="The track file to write (.json).", callback=file_out),
    split_name: str = typer.Option("test", "--split", help="train, dev, val or test.", callback=split),
    name: str = typer.Option(None, help="Track name; by default the CSV's file name or the TORCS track's own."),
) -> None:
    """Convert a racetrack-database CSV or a TORCS track into the project's track format."""
    read = read_torcs_track if source.suffix.lower() == ".xml" else read_racetrack_csv
    with reported():
        spec, narrowed = fit_widths_to_turns(read(source, split=split_name, name=name), source)
        track = build_track(spec, source)
        write_track_spec(spec, out)
    if narrowed:
        typer.echo(f"narrowed the inner width at {narrowed} points where a turn is tighter than the road is wide")
    typer.echo(f"wrote {out}: {track.name}, {track.length_m:.0f} m, {track.direction}")


@app.command("generate")
def tracks_generate(
    seed_value: int = typer.Option(..., "--seed", help="Same seed, same track.", callback=seed),
    out: Path = typer.Option(..., "--out", help="The track file to write (.json).", callback=file_out),
    split_name: str = typer.Option("train", "--split", help="train, dev, val or test.", callback=split),
    style: str = typer.Option("flowing", help="flowing, technical (hairpins, chicanes), circuit (straights "
                              "into corners down to hairpins, like a real circuit), tightening (circuit, its "
                              "hairpins entered through a bend), varying (circuit, its width varying along "
                              "the lap), hairpin (varying, long straights run on into hairpins of 140-180°) or "
                              "blind-hairpin (hairpin, each hairpin met out of a fast bend)."),
) -> None:
    """Write a procedurally generated track."""
    with reported():
        spec = generate_track_spec(seed_value, split=split_name, style=style)
        write_track_spec(spec, out)
        track = build_track(spec, out)
    typer.echo(f"wrote {out}: {track.name}, {track.length_m:.0f} m, {track.direction}")


@app.command("reference")
def tracks_reference(
    track: str = typer.Argument(..., help="A shipped track's name, a track file or procedural[:STYLE]:SEED."),
    line: str = typer.Option("centre", "--line", help="centre, or min-curvature (the line that bends least within "
                             "the road, the car's half width inside the edges)."),
    plot: Path = typer.Option(None, "--plot", help="Write a PNG of the speed profile along the lap.",
                              callback=file_out),
    agent: Path = typer.Option(None, "--agent", help=f"{AGENT_HELP} on the sonar: drive it two laps from rest "
                               "and report (and plot) its lap times and speed against the reference.",
                               callback=agent_file),
) -> None:
    """This car's reference lap: the fastest its grip, power, brakes and drag allow on a line."""
    if line not in LINES:
        fail(f"--line: unknown line {line!r}; choose from {', '.join(LINES)}")
    with reported():
        loaded = resolve_source(track).track
        driver = SonarAgent.load(agent) if agent is not None else None
    try:
        reference = reference_lap(loaded, driver.env_config.car if driver is not None else CarParams(), line)
    except RuntimeError as err:  # a minimum-curvature line that does not converge
        fail(f"{track}: {err}")
    typer.echo(f"{loaded.name}: {line} line {reference.length_m:.0f} m, reference lap {reference.lap_s:.1f} s "
               f"({reference.mean_speed_mps * 3.6:.1f} km/h), from rest {reference.standing_lap_s:.1f} s; "
               f"top speed {reference.top_speed_mps * 3.6:.0f} km/h")
    laps = []
    if driver is not None:
        result, trace = trace_episode(driver, track, EpisodeCap(max_laps=2))
        laps = driven_laps(reference, loaded.length_m, trace[:, 0], trace[:, 1], result.lap_times_s, result.end)
        for lap in laps:
            typer.echo(lap.label)
    if plot is not None:
        plot_reference(reference, plot, laps)
        typer.echo(f"wrote {plot}")
