"""Driving commands: ``evaluate`` (the paper's Table 1) and ``telemetry`` (every step of an episode)."""

from __future__ import annotations

from pathlib import Path

import torch
import typer

from racing.agents.sb3_zip import read_env_config
from racing.cli.options import (AGENT_HELP, PERCEPTION_HELP, RAY_HELP, agent_file, dir_out, fail, file_out, finite,
                                interrupt_note, perception_file, ray, reported, seed)
from racing.coupling.drivers import DRIVERS, DriverOptions, driver_factories, driver_from_spec, loaded_paths, \
    parse_weightings
from racing.perception.oracle.rays import RAY_CASTS
from racing.evaluation.report import format_table, plot_distances, side_by_side, summarise, write_json
from racing.evaluation.rollout import EpisodeCap
from racing.evaluation.rollout import evaluate as run_evaluation
from racing.evaluation.telemetry_runs import compare, record_tracks
from racing.evaluation.video import record_video
from racing.tracks.catalog import parse_tracks, resolve_source

DRIVER_HELP = "Who drives, comma-separated for side-by-side rows: " + "; ".join(
    f"{kind.name} ({kind.help})" for kind in DRIVERS.values()) + "."
AGENT_OPTION_HELP = (f"{AGENT_HELP} for every driver but coupled, instead of its default; for sonar also any "
                     "stable-baselines3 PPO/A2C zip (its env from --env-config).")
WEIGHTING_HELP = "ray-cnn: the shipped ray CNN of this loss weighting (uniform, heuristic, gradient; " \
                 "comma-separated or all, a row each)."
ENV_CONFIG_HELP = ("sonar with a plain stable-baselines3 zip: the env it was trained in, a TOML of TrackEnvConfig "
                   "keys (an [env] table or the top level); racing/Track-v0's defaults otherwise.")


RAY_CAST_HELP = ("pixels, oracle-truth: the Oracle's in-view rays, hard (the cut's first crossing, the default) "
                 "or soft (the differentiable cast's expected crossing).")


def ray_cast_option(value: str | None) -> str | None:
    if value is not None and value not in RAY_CASTS:
        fail(f"--ray-cast: {value!r} is not {' or '.join(RAY_CASTS)}")
    return value


def driver_options(agent: Path | None, perception: Path | None, weighting: str | None,
                   env_config: Path | None, ray_cast: str | None) -> DriverOptions:
    with reported():
        return DriverOptions(agent=agent, perception=perception, weightings=parse_weightings(weighting),
                             env_config=read_env_config(env_config) if env_config is not None else None,
                             ray_cast=ray_cast)


def evaluate(
    driver: str = typer.Option("sonar", "--driver", help=DRIVER_HELP),
    agent: Path = typer.Option(None, "--agent", help=AGENT_OPTION_HELP, callback=agent_file),
    perception: Path = typer.Option(None, "--perception", help=PERCEPTION_HELP, callback=perception_file),
    weighting: str = typer.Option(None, "--weighting", help=WEIGHTING_HELP),
    env_config: Path = typer.Option(None, "--env-config", help=ENV_CONFIG_HELP),
    ray_cast: str = typer.Option(None, "--ray-cast", help=RAY_CAST_HELP, callback=ray_cast_option),
    tracks: str = typer.Option("split:dev,split:test", "--tracks",
                               help="all (the train, dev and test tracks, not the circuit pools), "
                                    "split:train|dev|val|test, track names or files, comma-separated."),
    episodes: int = typer.Option(5, "--episodes", min=1, help="Episodes per track (seeded start jitter)."),
    seed_value: int = typer.Option(0, "--seed", help="Episode k of every track uses seed + k.", callback=seed),
    max_laps: int = typer.Option(3, "--max-laps", min=1, help="Episode cap in laps."),
    max_seconds: float = typer.Option(1200.0, "--max-seconds", min=1.0, help="Episode cap in simulated seconds.",
                                      callback=finite),
    workers: int = typer.Option(None, "--workers", min=1, help="Processes; the number of cores by default."),
    json_out: Path = typer.Option(None, "--json", help="Write the table and every episode as JSON.",
                                  callback=file_out),
    plot: Path = typer.Option(None, "--plot", help="Write a PNG of the distances and pace per track (and km per "
                                                   "off-track event with --drive-on).", callback=file_out),
    video: Path = typer.Option(None, "--video", help="Record the first driver's first episode on the first track.",
                               callback=file_out),
    drive_on: bool = typer.Option(False, "--drive-on", help="Leaving the road does not end an episode, a barrier "
                                  "does; the table adds the share driven and km per off-track event and barrier "
                                  "contact."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
    ray_address: str = typer.Option(None, "--ray", help=RAY_HELP, callback=ray),
) -> None:
    """Roll-out distance of drivers on tracks, like the paper's Table 1 (held-out tracks by default), with lap
    times against the car's reference lap (pace)."""
    options = driver_options(agent, perception, weighting, env_config, ray_cast)
    with reported():
        factories = driver_factories(driver, options)
        sources = parse_tracks(tracks)
        for factory in factories.values():
            factory()
    cap = EpisodeCap(max_laps=max_laps, max_sim_time_s=max_seconds, drive_on=drive_on)
    # one torch thread, as each pool worker has: a batch-1 CNN gains nothing from more, and the
    # video and a --workers 1 run drive in this process
    torch.set_num_threads(1)
    results = {}
    with interrupt_note(lambda: "nothing was written"), reported():
        for label, factory in factories.items():
            if len(factories) > 1:
                typer.echo(f"driver {label}")
            results[label] = run_evaluation(factory, sources, episodes, seed_value, cap, workers, progress,
                                            ray_address)
    rows = side_by_side([row for label, found in results.items() for row in summarise(found, label, cap)])
    typer.echo(format_table(rows, cap))
    if json_out is not None:
        meta = {"drivers": list(factories), "seed": seed_value,
                "loaded": {label: loaded_paths(factory) for label, factory in factories.items()}}
        write_json(json_out, rows, results, cap, meta)
        typer.echo(f"wrote {json_out}")
    if plot is not None:
        plot_distances(rows, plot, cap)
        typer.echo(f"wrote {plot}")
    if video is not None:
        label, factory = next(iter(factories.items()))
        result = record_video(factory(), sources[0], seed_value, video, cap)
        typer.echo(f"wrote {video}: {label} on {result.track}, {result.distance_m:.0f} m, ended by {result.end}")


telemetry_app = typer.Typer(help="Record every step of an episode and draw where and why it ended.")


@telemetry_app.callback(invoke_without_command=True)
def telemetry(
    ctx: typer.Context,
    driver: str = typer.Option("sonar", "--driver", help=DRIVER_HELP),
    agent: Path = typer.Option(None, "--agent", help=AGENT_OPTION_HELP, callback=agent_file),
    perception: Path = typer.Option(None, "--perception", help=PERCEPTION_HELP, callback=perception_file),
    weighting: str = typer.Option(None, "--weighting", help=WEIGHTING_HELP),
    env_config: Path = typer.Option(None, "--env-config", help=ENV_CONFIG_HELP),
    ray_cast: str = typer.Option(None, "--ray-cast", help=RAY_CAST_HELP, callback=ray_cast_option),
    tracks: str = typer.Option(None, "--tracks", help="Tracks as for evaluate: names, files, split:NAME, all."),
    seed_value: int = typer.Option(0, "--seed", help="evaluate's --seed.", callback=seed),
    episode: int = typer.Option(0, "--episode", min=0, help="Which of evaluate's episodes (its seed is --seed + "
                                "EPISODE)."),
    max_laps: int = typer.Option(3, "--max-laps", min=1, help="Episode cap in laps, as evaluate's."),
    max_seconds: float = typer.Option(1200.0, "--max-seconds", min=1.0, help="Episode cap in simulated seconds.",
                                      callback=finite),
    drive_on: bool = typer.Option(False, "--drive-on", help="As evaluate's: leaving the road does not end the "
                                  "episode, a barrier does."),
    out: Path = typer.Option(None, "--out", help="Directory for <track>/<driver>.npz and the figures.",
                             callback=dir_out),
) -> None:
    """Drive one of evaluate's episodes on each track, with its caps, and keep every step:
    OUT/<track>/<driver>.npz (schema in racing/evaluation/telemetry.py), map.png (the line by speed,
    where and why it ended), speed.png, and <driver>_end.png for a pixel driver that left the road.
    `racing telemetry compare A B` overlays two."""
    if ctx.invoked_subcommand is not None:
        return
    if tracks is None or out is None:
        fail(f"{'--tracks' if tracks is None else '--out'}: required (racing telemetry --tracks T --out DIR)")
    options = driver_options(agent, perception, weighting, env_config, ray_cast)
    with reported():
        factories = driver_factories(driver, options)
        sources = parse_tracks(tracks)
        drivers = {label: factory() for label, factory in factories.items()}
    torch.set_num_threads(1)  # one episode at a time: a batch-1 CNN call runs slower on more threads
    with interrupt_note(lambda: f"the files written under {out} are complete"):
        record_tracks(drivers, sources, seed_value,
                      EpisodeCap(max_laps=max_laps, max_sim_time_s=max_seconds, drive_on=drive_on), out,
                      log=typer.echo, episode=episode)


@telemetry_app.command("compare")
def telemetry_compare(
    a: str = typer.Argument(..., help="A telemetry .npz, or a driver: a --driver name (ray-cnn:WEIGHTING for one "
                                      "weighting), an agent .zip, or a perception checkpoint or model folder "
                                      "(driven as pixels)."),
    b: str = typer.Argument(..., help="The same, for the driver to set against A."),
    out: Path = typer.Option(..., "--out", help="The PNG to write.", callback=file_out),
    track: str = typer.Option(None, "--track", help="The track to record drivers on (not needed for two files)."),
    seed_value: int = typer.Option(0, "--seed", help="The seed to record drivers with.", callback=seed),
    max_laps: int = typer.Option(1, "--max-laps", min=1, help="Episode cap in laps."),
    max_seconds: float = typer.Option(1200.0, "--max-seconds", min=1.0, help="Episode cap in simulated seconds.",
                                      callback=finite),
    agent: Path = typer.Option(None, "--agent", help=AGENT_OPTION_HELP, callback=agent_file),
    perception: Path = typer.Option(None, "--perception", help=PERCEPTION_HELP, callback=perception_file),
) -> None:
    """Overlay two drivers on one track: their lines on the map, speed and pedals against distance,
    and the time B is behind A; sonar against pixels, or two checkpoints."""
    options = DriverOptions(agent=agent, perception=perception)
    torch.set_num_threads(1)
    with reported():
        if track is not None:
            resolve_source(track)
        found = compare((a, b), lambda spec: driver_from_spec(spec, options), track, seed_value,
                        EpisodeCap(max_laps=max_laps, max_sim_time_s=max_seconds), out)
    for side in found:
        typer.echo(f"{side.driver} on {side.track}: {side.distance_m[-1]:.0f} m in {side.t_s[-1]:.1f} s, "
                   f"ended by {side.end}")
    typer.echo(f"wrote {out}")
