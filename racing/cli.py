"""The ``racing`` command line."""

from __future__ import annotations

import math
from contextlib import contextmanager
from pathlib import Path
from typing import Callable

import typer

from racing.tracks.catalog import PROCEDURAL_SPLIT, report_tracks, resolve_source, resolve_track, shipped_tracks
from racing.tracks.errors import TrackError
from racing.tracks.generator import generate_track_spec
from racing.tracks.geometry import SPLITS, build_track, fit_widths_to_turns
from racing.tracks.io import read_racetrack_csv, write_track_spec
from racing.tracks.torcs import read_torcs_track

app = typer.Typer(help="A TORCS-style modular driving pipeline on a pybullet track simulator.", no_args_is_help=True)
tracks_app = typer.Typer(help="List, show, import and generate tracks.", no_args_is_help=True)
app.add_typer(tracks_app, name="tracks")


def _fail(message: str) -> None:
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code=2)


def _seed(param: typer.CallbackParam, value: int | None) -> int | None:
    """A seed option: at least 0 (numpy and gymnasium take no negative seeds)."""
    if value is not None and value < 0:
        _fail(f"{param.opts[0]}: a seed must be at least 0, not {value}")
    return value


def _finite(param: typer.CallbackParam, value: float | None) -> float | None:
    if value is not None and not math.isfinite(value):
        _fail(f"{param.opts[0]}: must be a finite number, not {value}")
    return value


def _split(param: typer.CallbackParam, value: str) -> str:
    if value not in SPLITS:
        _fail(f"{param.opts[0]}: unknown split {value!r}; splits are {', '.join(SPLITS)}")
    return value


def _check_output(path: Path, directory: bool) -> None:
    """Fail before any work if nothing can be written at ``path``: a directory where a file goes (or
    the reverse), or a file where one of the directories above it would be."""
    wanted, found = ("directory", "file") if directory else ("file", "directory")
    if path.exists() and path.is_dir() != directory:
        _fail(f"{path}: is a {found}; give a path for a {wanted}")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                _fail(f"{path}: {parent} is a file, so nothing can be written under it")
            break


def _file_out(value: Path | None) -> Path | None:
    if value is not None:
        _check_output(value, directory=False)
    return value


def _dir_out(value: Path | None) -> Path | None:
    if value is not None:
        _check_output(value, directory=True)
    return value


RAY_HELP = ("Run on Ray: auto (a new local instance, or the cluster in RAY_ADDRESS) or a cluster's address "
            "(needs the ray extra).")
PERCEPTION_HELP = "pixels: a segmenter or ray CNN checkpoint instead of the shipped segmenter."


def _rays(value: str) -> str:
    """--rays: true (the sonar) or oracle (the Oracle's rays, as the pixel pipeline measures them)."""
    if value not in ("true", "oracle"):
        _fail(f"--rays: {value!r} is not true or oracle")
    return value


def _ray(value: str | None) -> str | None:
    """--ray: fail before any work if it is empty or Ray is not installed."""
    if value is not None:
        from racing.distributed import RayError, check_installed

        if not value.strip():
            _fail("--ray: give auto or a Ray cluster's address")
        try:
            check_installed()
        except RayError as err:
            _fail(str(err))
    return value


@contextmanager
def _ray_errors():
    """A Ray cluster that cannot be reached, or a worker that keeps dying, as one line."""
    from racing.distributed import RayError

    try:
        yield
    except RayError as err:
        _fail(str(err))


@contextmanager
def _interrupt_note(note: Callable[[], str]):
    """On Ctrl-C, say what was kept (``note()``) and exit 130, as a shell does for SIGINT."""
    try:
        yield
    except KeyboardInterrupt:
        typer.secho(f"interrupted: {note()}", fg=typer.colors.YELLOW, err=True)
        raise typer.Exit(code=130) from None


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
    out: Path = typer.Option(..., "--out", help="Where to write the PNG.", callback=_file_out),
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
    source: Path = typer.Argument(..., help="A racetrack-database CSV (# x_m,y_m,w_tr_right_m,w_tr_left_m) "
                                             "or a TORCS track XML (tracks/road/NAME/NAME.xml of TORCS's data)."),
    out: Path = typer.Option(..., "--out", help="The track file to write (.json).", callback=_file_out),
    split: str = typer.Option("test", help="train, dev, val or test.", callback=_split),
    name: str = typer.Option(None, help="Track name; by default the CSV's file name or the TORCS track's own."),
) -> None:
    """Convert a racetrack-database CSV or a TORCS track into the project's track format."""
    try:
        if source.suffix.lower() == ".xml":
            spec = read_torcs_track(source, split=split, name=name)
        else:
            spec = read_racetrack_csv(source, split=split, name=name)
        spec, narrowed = fit_widths_to_turns(spec, source)
        track = build_track(spec, source)
        write_track_spec(spec, out)
    except TrackError as err:
        _fail(str(err))
    if narrowed:
        typer.echo(f"narrowed the inner width at {narrowed} points where a turn is tighter than the road is wide")
    typer.echo(f"wrote {out}: {track.name}, {track.length_m:.0f} m, {track.direction}")


@tracks_app.command("generate")
def tracks_generate(
    seed: int = typer.Option(..., help="Same seed, same track.", callback=_seed),
    out: Path = typer.Option(..., "--out", help="The track file to write (.json).", callback=_file_out),
    split: str = typer.Option("train", help="train, dev, val or test.", callback=_split),
    style: str = typer.Option("flowing", help="flowing, technical (hairpins, chicanes), circuit (straights "
                              "into corners down to hairpins, like a real circuit), tightening (circuit, its "
                              "hairpins entered through a bend), varying (circuit, its width varying along "
                              "the lap), hairpin (varying, long straights run on into hairpins of 140-180°) or "
                              "blind-hairpin (hairpin, each hairpin met out of a fast bend)."),
) -> None:
    """Write a procedurally generated track."""
    try:
        spec = generate_track_spec(seed, split=split, style=style)
        write_track_spec(spec, out)
        track = build_track(spec, out)
    except TrackError as err:
        _fail(str(err))
    typer.echo(f"wrote {out}: {track.name}, {track.length_m:.0f} m, {track.direction}")


@tracks_app.command("reference")
def tracks_reference(
    track: str = typer.Argument(..., help="A shipped track's name, a track file or procedural[:STYLE]:SEED."),
    line: str = typer.Option("centre", "--line", help="centre, or min-curvature (the line that bends least within "
                             "the road, the car's half width inside the edges)."),
    plot: Path = typer.Option(None, "--plot", help="Write a PNG of the speed profile along the lap.",
                              callback=_file_out),
    agent: Path = typer.Option(None, "--agent", help="A sonar agent checkpoint: drive it two laps from rest and "
                               "report (and plot) its lap times and speed against the reference."),
) -> None:
    """This car's reference lap: the fastest its grip, power, brakes and drag allow on a line."""
    import numpy as np

    from racing.agents.checkpoint import CheckpointError
    from racing.agents.policy import SonarAgent
    from racing.evaluation.reference import LINES, reference_lap
    from racing.evaluation.report import plot_reference
    from racing.evaluation.rollout import EpisodeCap, make_eval_env, run_episode
    from racing.sim.car import CarParams

    if line not in LINES:
        _fail(f"--line: unknown line {line!r}; choose from {', '.join(LINES)}")
    try:
        loaded = resolve_source(track).track
        driver = SonarAgent.load(agent) if agent is not None else None
    except (TrackError, CheckpointError) as err:
        _fail(str(err))
    try:
        reference = reference_lap(loaded, driver.env_config.car if driver is not None else CarParams(), line)
    except RuntimeError as err:  # a minimum-curvature line that does not converge
        _fail(f"{track}: {err}")
    typer.echo(f"{loaded.name}: {line} line {reference.length_m:.0f} m, reference lap {reference.lap_s:.1f} s "
               f"({reference.mean_speed_mps * 3.6:.1f} km/h), from rest {reference.standing_lap_s:.1f} s; "
               f"top speed {reference.top_speed_mps * 3.6:.0f} km/h")
    agent_laps = []
    if driver is not None:
        trace = []
        env = make_eval_env(driver, track, EpisodeCap(max_laps=2))
        try:
            result = run_episode(driver, env, 0, 0, on_step=lambda _, info: trace.append(
                (info["distance_m"], info["speed_mps"])))
        finally:
            env.close()
        distance, speed = np.array(trace).T
        lap_index = np.floor(distance / loaded.length_m).astype(int)
        driven = len(result.lap_times_s) + (result.end != "lap_limit")  # and the lap it ended in, if it did
        for k in range(driven):
            here = lap_index == k
            if k < len(result.lap_times_s):
                ref_s = reference.standing_lap_s if k == 0 else reference.lap_s
                label = f"agent lap {k + 1}, {result.lap_times_s[k]:.1f} s (pace {ref_s / result.lap_times_s[k]:.2f})"
            else:
                label = f"agent lap {k + 1}, not completed ({result.end})"
            typer.echo(label)
            agent_laps.append((label, distance[here] - k * loaded.length_m, speed[here]))
    if plot is not None:
        plot_reference(reference, plot, agent_laps)
        typer.echo(f"wrote {plot}")


@app.command()
def bench(
    steps: int = typer.Option(None, min=1000, help="Env steps per run and mode (resets included; default 10,000); "
                              "with --train, training steps from step 0 (default 131,072)."),
    repeats: int = typer.Option(3, min=1, help="Runs per mode; the median is reported."),
    track: str = typer.Option("sweepfield", help="Track to drive."),
    modes: str = typer.Option("sonar,camera", help="Comma-separated observation modes."),
    seed: int = typer.Option(0, callback=_seed),
    train: bool = typer.Option(False, "--train", help="Time PPO training instead: the --config recipe from step "
                               "0, split into setup, reset, step, policy, update and rest (all cores)."),
    config: Path = typer.Option(Path("pipelines/sonar_agent.toml"), "--config",
                                help="--train: the recipe (AgentConfig TOML); the shipped agent's by default."),
) -> None:
    """Env steps per second and real-time factor on one core, and where the time goes; with
    --train, training steps per second of a recipe."""
    import datetime
    import platform

    from racing.bench import bench_mode, pinned_to_one_core

    if train:
        _bench_training(config, steps or 131_072)
        return
    steps = steps or 10_000
    mode_list = [m.strip() for m in modes.split(",") if m.strip()]
    for mode in mode_list:
        if mode not in ("sonar", "camera", "both"):
            _fail(f"--modes: unknown mode {mode!r}; use sonar, camera or both")
    try:
        resolve_source(track)
    except TrackError as err:
        _fail(str(err))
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


DRIVERS = ("sonar", "pixels", "coupled", "oracle", "oracle-truth")


def parse_tracks(spec: str) -> list[str]:
    """``all`` (the train, dev and test tracks outside the circuit pools; the pools' circuits by
    ``split:train`` and ``split:val``), ``split:NAME``, shipped names, track files or
    ``procedural[:STYLE]:SEED``, comma-separated."""
    from racing.tracks.catalog import tracks_in_split

    sources: list[str] = []
    for item in (part.strip() for part in spec.split(",")):
        if not item:
            continue
        if item == "all":
            sources += [t.name for t in report_tracks()]
        elif item.startswith("split:"):
            split = item.split(":", 1)[1]
            if split not in SPLITS:
                raise TrackError(item, f"unknown split {split!r}; splits are {', '.join(SPLITS)}")
            sources += sorted(t.name for t in tracks_in_split(split))
        else:
            resolve_source(item)
            sources.append(item)
    if not sources:
        raise TrackError(spec, "no tracks selected")
    return list(dict.fromkeys(sources))


@app.command("train-agent")
def train_agent_command(
    config: Path = typer.Option(None, "--config", help="A TOML file of AgentConfig keys (see pipelines/)."),
    out: Path = typer.Option(Path("runs/sonar-agent"), "--out", help="Directory for checkpoints and logs.",
                             callback=_dir_out),
    algo: str = typer.Option(None, "--algo", help="ppo or a2c (overrides the config)."),
    steps: int = typer.Option(None, "--steps", min=1, help="Total env steps (overrides the config)."),
    seed: int = typer.Option(None, "--seed", help="Seed (overrides the config).", callback=_seed),
    procedural: bool = typer.Option(None, "--procedural/--no-procedural",
                                    help="Also train on procedurally generated tracks (overrides the config)."),
    resume: Path = typer.Option(None, "--resume", help="Continue from this checkpoint up to the total steps."),
    rays: str = typer.Option("true", "--rays", help="What the training envs' rays are: true (the sonar) or oracle "
                             "(measured by the Oracle on the camera's true segmentation, as the pixel pipeline "
                             "measures them; renders every step).", callback=_rays),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
) -> None:
    """Train a sonar agent (stable-baselines3 PPO or A2C) on the train tracks, headless."""
    import dataclasses

    from racing.agents.checkpoint import CheckpointError, read_metadata
    from racing.agents.config import AgentConfig, ConfigError
    from racing.agents.train import TrainingDiverged, train_agent
    from racing.coupling.oracle_training import train_on_oracle_rays


    overrides = {k: v for k, v in dict(algorithm=algo, total_steps=steps, seed=seed, procedural=procedural).items()
                 if v is not None}
    def kept() -> str:
        last = out / "last.zip"
        if not last.is_file():
            return f"no checkpoint in {out} yet"
        return f"the last checkpoint is {last} ({read_metadata(last)['num_timesteps']:,} steps)"

    try:
        base = AgentConfig.from_toml(config) if config is not None else AgentConfig()
        agent_config = dataclasses.replace(base, **overrides)
        with _interrupt_note(kept):
            train = train_agent if rays == "true" else train_on_oracle_rays
            result = train(agent_config, out, resume=resume, progress=progress)
    except (ConfigError, CheckpointError, TrackError, TrainingDiverged) as err:
        _fail(str(err))
    best = "" if result.best_eval_mean_m is None else f"; best eval-track mean {result.best_eval_mean_m:.0f} m in {result.best_path}"
    typer.echo(f"trained {result.num_timesteps:,} steps in {result.wall_time_s / 60:.1f} min; "
               f"last checkpoint {result.last_path}{best}")


def _bench_training(config: Path, steps: int) -> None:
    """``racing bench --train``: one training run of the recipe, its rate and the split of its time."""
    import datetime
    import platform

    import os

    import torch

    from racing.agents.bench import PARTS, bench_training
    from racing.agents.config import AgentConfig, ConfigError

    try:
        agent_config = AgentConfig.from_toml(config)
        typer.echo(f"racing bench --train, {datetime.date.today()}, {platform.machine()}, python "
                   f"{platform.python_version()}, torch {torch.__version__}, {len(os.sched_getaffinity(0))} cores")
        typer.echo(f"recipe {config}: {agent_config.n_envs} envs, seed {agent_config.seed}, {steps:,} steps from "
                   "step 0, no eval callback")
        r = bench_training(agent_config, steps)
    except (ConfigError, TrackError) as err:
        _fail(str(err))
    typer.echo(f"{r.steps:,} steps in {r.seconds:.1f} s: {r.steps_per_s:.0f} steps/s, {r.resets:,} resets")
    typer.echo("  ".join(f"{k} {r.breakdown_s[k]:.1f} s ({r.breakdown_s[k] / r.seconds:.0%})" for k in PARTS))


@app.command("select-agent")
def select_agent_command(
    checkpoints: list[Path] = typer.Argument(..., help="Agent checkpoints to compare, e.g. OUT/evaluated/*.zip."),
    tracks: str = typer.Option(..., "--tracks", help="Selection tracks (train, dev or val split, or procedural; "
                                                     "never test), comma-separated as for evaluate."),
    episodes: int = typer.Option(1, "--episodes", min=1, help="Episodes per track (seeded start jitter)."),
    seed: int = typer.Option(0, "--seed", help="Episode k of every track uses seed + k.", callback=_seed),
    max_laps: int = typer.Option(1, "--max-laps", min=1, help="Episode cap in laps."),
    workers: int = typer.Option(None, "--workers", min=1, help="Processes; the number of cores by default."),
    out: Path = typer.Option(None, "--out", help="Copy the best checkpoint here (atomically).", callback=_file_out),
    json_out: Path = typer.Option(None, "--json", help="Write every checkpoint's score as JSON.", callback=_file_out),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
    ray: str = typer.Option(None, "--ray", help=RAY_HELP, callback=_ray),
    rays: str = typer.Option("true", "--rays", help="The rays each checkpoint drives on while scored: true (the "
                             "sonar) or oracle (from pixels, as the pixel pipeline: the Oracle's rays on the "
                             "shipped segmenter's map).", callback=_rays),
) -> None:
    """Score agent checkpoints on selection tracks and keep the best (highest mean distance)."""
    import json

    from racing.agents.checkpoint import CheckpointError, copy_checkpoint
    from racing.agents.policy import SonarAgent
    from racing.agents.select import best_checkpoint, score_checkpoints
    from racing.atomic import atomic_write_text
    from racing.coupling.pixel_driver import load_pixel_pipeline_driver
    from racing.evaluation.rollout import EpisodeCap
    from racing.perception.common.checkpoint import PerceptionCheckpointError

    make_driver = SonarAgent.load if rays == "true" else load_pixel_pipeline_driver
    try:
        sources = parse_tracks(tracks)
        held_out = [s for s in sources if resolve_source(s).split == "test"]
        if held_out:
            raise TrackError(", ".join(held_out), "a test track cannot select a checkpoint (it must stay held out)")
        with _interrupt_note(lambda: "nothing was written"), _ray_errors():
            scores = score_checkpoints(checkpoints, sources, episodes, seed, EpisodeCap(max_laps=max_laps), workers,
                                       progress, ray, make_driver)
    except (TrackError, CheckpointError, PerceptionCheckpointError) as err:
        _fail(str(err))
    best = best_checkpoint(scores)
    typer.echo(f"{'checkpoint':<48} {'steps':>10} {'mean m':>8} {'min m':>8} {'lapped':>7}")
    for s in scores:
        mark = "  (best)" if s is best else ""
        typer.echo(f"{str(s.path):<48} {s.num_timesteps:>10,} {s.mean_m:>8.0f} {s.min_m:>8.0f} "
                   f"{s.tracks_lapped:>3}/{s.tracks:<3}{mark}")
    if json_out is not None:
        document = {"tracks": sources, "episodes": episodes, "seed": seed, "max_laps": max_laps, "rays": rays,
                    "best": str(best.path),
                    "checkpoints": [{"path": str(s.path), "num_timesteps": s.num_timesteps, "mean_m": s.mean_m,
                                     "min_m": s.min_m, "tracks_lapped": s.tracks_lapped,
                                     "track_means_m": list(s.track_means_m)} for s in scores]}
        atomic_write_text(json_out, json.dumps(document, indent=1) + "\n")
        typer.echo(f"wrote {json_out}")
    if out is not None:
        copy_checkpoint(best.path, out)
        typer.echo(f"copied {best.path} to {out}")


@app.command()
def sweep(
    config: Path = typer.Option(..., "--config", help="The recipe: a TOML file of AgentConfig keys (see pipelines/)."),
    seeds: str = typer.Option(..., "--seeds", help="Seeds to train: 1-8, 1,3,5 or both."),
    rule: Path = typer.Option(..., "--rule", help="The selection rule, a TOML file written before any score is seen "
                                                  "(racing/agents/sweep.py)."),
    out: Path = typer.Option(..., "--out", help="Directory of the trials, table.csv and winner.zip (resumed).",
                             callback=_dir_out),
    ray: str = typer.Option(None, "--ray", help=RAY_HELP, callback=_ray),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show the trials as they finish."),
    rays: str = typer.Option("true", "--rays", help="true: train and score on the sonar; oracle: train on the "
                             "Oracle's rays (as train-agent --rays oracle) and score driving from pixels (as "
                             "select-agent --rays oracle), for the pixel pipeline's agent.", callback=_rays),
    resume: Path = typer.Option(None, "--resume", help="Every seed fine-tunes this checkpoint to the recipe's "
                                                       "total steps (as train-agent --resume)."),
) -> None:
    """Train seeds of a recipe, score every kept checkpoint and choose the agent by a rule fixed first."""
    from racing.agents.checkpoint import CheckpointError
    from racing.agents.config import AgentConfig, ConfigError
    from racing.agents.sweep import TRUE_SONAR, SweepError, SweepRule, parse_seeds, run_sweep, summary
    from racing.agents.train import TrainingDiverged
    from racing.coupling.oracle_training import PIXEL_SWEEP
    from racing.perception.common.checkpoint import PerceptionCheckpointError

    try:
        agent_config, sweep_rule = AgentConfig.from_toml(config), SweepRule.from_toml(rule)
        seed_list = parse_seeds(seeds)
        with _interrupt_note(lambda: f"finished trials are kept in {out}; the same command resumes"), _ray_errors():
            result = run_sweep(agent_config, seed_list, sweep_rule, out, ray, progress,
                               TRUE_SONAR if rays == "true" else PIXEL_SWEEP, resume)
    except (ConfigError, SweepError, CheckpointError, PerceptionCheckpointError, TrackError,
            TrainingDiverged) as err:
        _fail(str(err))
    typer.echo(summary(result, sweep_rule))
    typer.echo(f"wrote {out / 'table.csv'}" + (f" and {out / 'winner.zip'}" if result.winner is not None else ""))


def _driver_factories(drivers: str, agent: Path | None, perception: Path | None, weighting: str | None,
                      segmenter: Path | None = None) -> dict:
    """label → a picklable factory of the driver, for each ``--driver`` (and each pixels weighting).

    Without ``agent``: sonar is the shipped agent; pixels is the shipped pixel pipeline (the
    shipped agent on the Oracle's rays from the shipped segmenter), or with ``perception`` that
    checkpoint's default agent (a ray CNN's is the agent it was trained for), or with
    ``weighting`` the shipped ray CNNs with their agent; oracle is the pixel pipeline's agent on
    ``segmenter`` (or the shipped one), oracle-truth on the true segmentation (a diagnostic, not a
    pixel driver)."""
    from functools import partial

    from racing.agents.policy import SHIPPED_AGENT, SonarAgent
    from racing.coupling.coupled import SHIPPED_COUPLED
    from racing.coupling.oracle_driver import OracleDriver, shipped_segmenter
    from racing.coupling.pixel_driver import (PIXEL_PIPELINE_AGENT, PIXEL_PIPELINE_PERCEPTION, RAY_CNN_AGENT,
                                              PixelDriver, load_pixel_driver)
    from racing.perception.common.checkpoint import shipped_perception
    from racing.perception.common.weighting import WEIGHTINGS

    names = [d.strip() for d in drivers.split(",") if d.strip()]
    unknown = [d for d in names if d not in DRIVERS]
    if unknown or not names:
        _fail(f"--driver: unknown driver {', '.join(map(repr, unknown)) or repr(drivers)}; "
              f"choose from {', '.join(DRIVERS)}")
    if perception is not None and weighting is not None:
        _fail("--perception and --weighting both choose the CNN; give one")
    weightings = []
    if weighting == "all":
        weightings = list(WEIGHTINGS)
    elif weighting is not None:
        weightings = [w.strip() for w in weighting.split(",") if w.strip()]
        bad = [w for w in weightings if w not in WEIGHTINGS]
        if bad or not weightings:
            _fail(f"--weighting: unknown weighting {', '.join(map(repr, bad)) or repr(weighting)}; choose from "
                  f"{', '.join(WEIGHTINGS)} or all")
    factories = {}
    for name in dict.fromkeys(names):
        if name == "sonar":
            factories["sonar"] = partial(SonarAgent.load, agent or SHIPPED_AGENT)
        elif name == "coupled":
            factories["coupled"] = partial(PixelDriver.load, SHIPPED_COUPLED / "agent.zip",
                                           SHIPPED_COUPLED / "perception.safetensors")
        elif name in ("oracle", "oracle-truth"):
            factories[name] = partial(OracleDriver.load, agent or PIXEL_PIPELINE_AGENT,
                                      (segmenter or shipped_segmenter()) if name == "oracle" else None)
        elif weightings:
            for w in weightings:
                factories[f"pixels:{w}"] = partial(PixelDriver.load, agent or RAY_CNN_AGENT, shipped_perception(w))
        else:
            factories["pixels"] = partial(load_pixel_driver, agent, perception or PIXEL_PIPELINE_PERCEPTION)
    return factories


@app.command()
def evaluate(
    driver: str = typer.Option("sonar", "--driver",
                               help=f"Who drives, comma-separated for side-by-side rows: {', '.join(DRIVERS)}."),
    agent: Path = typer.Option(None, "--agent", help="An agent checkpoint for every driver but coupled; by "
                                                     "default the shipped agent (a ray CNN's: the agent it was "
                                                     "trained for)."),
    perception: Path = typer.Option(None, "--perception", help="pixels: a segmenter (driven through the Oracle) or "
                                    "a ray CNN checkpoint instead of the shipped segmenter."),
    weighting: str = typer.Option(None, "--weighting",
                                  help="pixels: the shipped ray CNN of this loss weighting (uniform, heuristic, "
                                       "gradient; comma-separated or all), with its agent."),
    segmenter: Path = typer.Option(None, "--segmenter", help="oracle: a segmenter (SegNet) checkpoint; by default "
                                   "models/segmenter-ce."),
    tracks: str = typer.Option("split:dev,split:test", "--tracks",
                               help="all (the train, dev and test tracks, not the circuit pools), "
                                    "split:train|dev|val|test, track names or files, comma-separated."),
    episodes: int = typer.Option(5, "--episodes", min=1, help="Episodes per track (seeded start jitter)."),
    seed: int = typer.Option(0, "--seed", help="Episode k of every track uses seed + k.", callback=_seed),
    max_laps: int = typer.Option(3, "--max-laps", min=1, help="Episode cap in laps."),
    max_seconds: float = typer.Option(1200.0, "--max-seconds", min=1.0, help="Episode cap in simulated seconds.",
                                      callback=_finite),
    workers: int = typer.Option(None, "--workers", min=1, help="Processes; the number of cores by default."),
    json_out: Path = typer.Option(None, "--json", help="Write the table and every episode as JSON.",
                                  callback=_file_out),
    plot: Path = typer.Option(None, "--plot", help="Write a PNG of the distances and pace per track (and km per "
                                                   "off-track event with --drive-on).", callback=_file_out),
    video: Path = typer.Option(None, "--video", help="Record the first driver's first episode on the first track.",
                               callback=_file_out),
    drive_on: bool = typer.Option(False, "--drive-on", help="Leaving the road does not end an episode, a barrier "
                                  "does; the table adds the share driven and km per off-track event and barrier "
                                  "contact."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
    ray: str = typer.Option(None, "--ray", help=RAY_HELP, callback=_ray),
) -> None:
    """Roll-out distance of drivers on tracks, like the paper's Table 1 (held-out tracks by default), with lap
    times against the car's reference lap (pace)."""
    import torch

    from racing.agents.checkpoint import CheckpointError
    from racing.evaluation.report import format_table, plot_distances, side_by_side, summarise, write_json
    from racing.evaluation.rollout import EpisodeCap
    from racing.evaluation.rollout import evaluate as run_evaluation
    from racing.evaluation.video import record_video
    from racing.perception.common.checkpoint import PerceptionCheckpointError

    factories = _driver_factories(driver, agent, perception, weighting, segmenter)
    try:
        sources = parse_tracks(tracks)
        for factory in factories.values():
            factory()
    except (TrackError, CheckpointError, PerceptionCheckpointError) as err:
        _fail(str(err))
    cap = EpisodeCap(max_laps=max_laps, max_sim_time_s=max_seconds, drive_on=drive_on)
    # one torch thread, as each pool worker has: a batch-1 CNN gains nothing from more, and the
    # video and a --workers 1 run drive in this process
    torch.set_num_threads(1)
    results = {}
    with _interrupt_note(lambda: "nothing was written"), _ray_errors():
        for label, factory in factories.items():
            if len(factories) > 1:
                typer.echo(f"driver {label}")
            results[label] = run_evaluation(factory, sources, episodes, seed, cap, workers, progress, ray)
    rows = side_by_side([row for label, found in results.items() for row in summarise(found, label, cap)])
    typer.echo(format_table(rows, cap))
    if json_out is not None:
        meta = {"drivers": list(factories), "seed": seed,
                "loaded": {label: [str(a) for a in factory.args if a is not None] for label, factory in factories.items()}}
        if "oracle" in factories:
            from racing.coupling.oracle_driver import shipped_segmenter

            meta["segmenter"] = str(segmenter or shipped_segmenter())
        write_json(json_out, rows, results, cap, meta)
        typer.echo(f"wrote {json_out}")
    if plot is not None:
        plot_distances(rows, plot, cap)
        typer.echo(f"wrote {plot}")
    if video is not None:
        label, factory = next(iter(factories.items()))
        result = record_video(factory(), sources[0], seed, video, cap)
        typer.echo(f"wrote {video}: {label} on {result.track}, {result.distance_m:.0f} m, ended by {result.end}")


telemetry_app = typer.Typer(help="Record every step of an episode and draw where and why it ended.")
app.add_typer(telemetry_app, name="telemetry")


def _telemetry_errors() -> tuple:
    from racing.agents.checkpoint import CheckpointError
    from racing.evaluation.telemetry import TelemetryError
    from racing.perception.common.checkpoint import PerceptionCheckpointError

    return TrackError, CheckpointError, PerceptionCheckpointError, TelemetryError


@telemetry_app.callback(invoke_without_command=True)
def telemetry(
    ctx: typer.Context,
    driver: str = typer.Option("sonar", "--driver", help=f"Who drives, comma-separated: {', '.join(DRIVERS)}."),
    agent: Path = typer.Option(None, "--agent", help="An agent checkpoint for sonar and pixels (as for evaluate)."),
    perception: Path = typer.Option(None, "--perception", help=PERCEPTION_HELP),
    weighting: str = typer.Option(None, "--weighting", help="pixels: the shipped CNN of this loss weighting "
                                                            "(uniform, heuristic, gradient; comma-separated or all)."),
    tracks: str = typer.Option(None, "--tracks", help="Tracks as for evaluate: names, files, split:NAME, all."),
    seed: int = typer.Option(0, "--seed", help="The seed of evaluate's episode 0.", callback=_seed),
    max_laps: int = typer.Option(1, "--max-laps", min=1, help="Episode cap in laps."),
    max_seconds: float = typer.Option(1200.0, "--max-seconds", min=1.0, help="Episode cap in simulated seconds.",
                                      callback=_finite),
    out: Path = typer.Option(None, "--out", help="Directory for <track>/<driver>.npz and the figures.",
                             callback=_dir_out),
) -> None:
    """Drive evaluate's episode 0 on each track and keep every step: OUT/<track>/<driver>.npz (schema in
    racing/evaluation/telemetry.py), map.png (the line by speed, where and why it ended), speed.png, and
    <driver>_end.png for a pixel driver that left the road. `racing telemetry compare A B` overlays two."""
    import torch

    from racing.evaluation.rollout import EpisodeCap
    from racing.evaluation.telemetry import record_tracks

    if ctx.invoked_subcommand is not None:
        return
    if tracks is None or out is None:
        _fail(f"{'--tracks' if tracks is None else '--out'}: required (racing telemetry --tracks T --out DIR)")
    factories = _driver_factories(driver, agent, perception, weighting)
    try:
        sources = parse_tracks(tracks)
        drivers = {label: factory() for label, factory in factories.items()}
    except _telemetry_errors() as err:
        _fail(str(err))
    torch.set_num_threads(1)  # one episode at a time: a batch-1 CNN call runs slower on more threads
    with _interrupt_note(lambda: f"the files written under {out} are complete"):
        record_tracks(drivers, sources, seed, EpisodeCap(max_laps=max_laps, max_sim_time_s=max_seconds), out,
                      log=typer.echo)


@telemetry_app.command("compare")
def telemetry_compare(
    a: str = typer.Argument(..., help="A telemetry .npz, or a driver: sonar, pixels[:WEIGHTING], coupled, an agent "
                                      ".zip or a perception .safetensors (driven by --agent or its default agent)."),
    b: str = typer.Argument(..., help="The same, for the driver to set against A."),
    out: Path = typer.Option(..., "--out", help="The PNG to write.", callback=_file_out),
    track: str = typer.Option(None, "--track", help="The track to record drivers on (not needed for two files)."),
    seed: int = typer.Option(0, "--seed", help="The seed to record drivers with.", callback=_seed),
    max_laps: int = typer.Option(1, "--max-laps", min=1, help="Episode cap in laps."),
    max_seconds: float = typer.Option(1200.0, "--max-seconds", min=1.0, help="Episode cap in simulated seconds.",
                                      callback=_finite),
    agent: Path = typer.Option(None, "--agent", help="An agent checkpoint for sonar and pixels (as for evaluate)."),
    perception: Path = typer.Option(None, "--perception", help=PERCEPTION_HELP),
) -> None:
    """Overlay two drivers on one track: their lines on the map, speed and pedals against distance,
    and the time B is behind A; sonar against pixels, or two checkpoints."""
    import torch

    from racing.agents.policy import SonarAgent
    from racing.coupling.pixel_driver import load_pixel_driver
    from racing.evaluation.rollout import EpisodeCap
    from racing.evaluation.telemetry import compare

    def make_driver(spec: str):
        if spec.endswith(".zip"):
            return spec, SonarAgent.load(spec)
        if spec.endswith(".safetensors"):
            return spec, load_pixel_driver(agent, spec)
        name, _, weighting = spec.partition(":")
        if weighting and name != "pixels":
            _fail(f"{spec}: only pixels takes a :WEIGHTING")
        (label, factory), *more = _driver_factories(name, agent, perception, weighting or None).items()
        if more:
            _fail(f"{spec}: names {len(more) + 1} drivers; give one")
        return label, factory()

    torch.set_num_threads(1)
    try:
        if track is not None:
            resolve_source(track)
        found = compare((a, b), make_driver, track, seed, EpisodeCap(max_laps=max_laps, max_sim_time_s=max_seconds),
                        out)
    except _telemetry_errors() as err:
        _fail(str(err))
    for side in found:
        typer.echo(f"{side.driver} on {side.track}: {side.distance_m[-1]:.0f} m in {side.t_s[-1]:.1f} s, "
                   f"ended by {side.end}")
    typer.echo(f"wrote {out}")


def _track_list(spec: str | None, split: str) -> tuple[str, ...]:
    from racing.tracks.catalog import tracks_in_split

    if spec is None:
        return tuple(sorted(t.name for t in tracks_in_split(split)))
    try:
        return tuple(parse_tracks(spec))
    except TrackError as err:
        _fail(str(err))


@app.command()
def collect(
    out: Path = typer.Option(Path("data/perception"), "--out", help="Dataset directory (resumed if it exists).",
                             callback=_dir_out),
    agent: Path = typer.Option(None, "--agent", help="The teacher, whose rays the CNN learns; by default the "
                                                     "pixel pipeline's agent (uniform rays)."),
    train_frames: int = typer.Option(30_000, "--train-frames", min=0, help="Frames from the train tracks."),
    dev_frames: int = typer.Option(3_000, "--dev-frames", min=0, help="Frames from the dev tracks."),
    test_frames: int = typer.Option(3_000, "--test-frames", min=0, help="Frames from the test tracks."),
    train_tracks: str = typer.Option(None, "--train-tracks", help="Train tracks (default: the train split)."),
    dev_tracks: str = typer.Option(None, "--dev-tracks", help="Dev tracks (default: the dev split)."),
    test_tracks: str = typer.Option(None, "--test-tracks", help="Test tracks (default: the test split)."),
    procedural_tracks: int = typer.Option(100, "--procedural-tracks", min=0,
                                   help="Also train frames from this many procedural tracks, split among the styles."),
    procedural_style: str = typer.Option("flowing+technical", "--procedural-style",
                                         help="Styles of the procedural tracks, joined by '+'."),
    shard_rows: int = typer.Option(1_000, "--shard-rows", min=1, help="Frames per shard file."),
    behaviour_perception: Path = typer.Option(None, "--behaviour-perception",
                                              help="DAgger: the teacher drives on this CNN's rays, so the frames "
                                                   "come from the states the pixel pipeline reaches."),
    seed: int = typer.Option(0, "--seed", help="Seed of every episode, perturbation and start pose.", callback=_seed),
    workers: int = typer.Option(None, "--workers", min=1, help="Processes; the number of cores by default."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
    ray: str = typer.Option(None, "--ray", help=RAY_HELP, callback=_ray),
) -> None:
    """Record stacked camera frames with the true sonar, masks and the agent's gradients (perturbed driving)."""
    from functools import partial

    from racing.agents.checkpoint import CheckpointError
    from racing.agents.policy import SonarAgent
    from racing.coupling.pixel_driver import RAY_CNN_AGENT
    from racing.perception.common.collect import CollectConfig
    from racing.perception.common.checkpoint import PerceptionCheckpointError
    from racing.perception.common.collect import collect as run_collect
    from racing.perception.common.dataset import DatasetError

    agent_path = agent or RAY_CNN_AGENT
    try:
        teacher = SonarAgent.load(agent_path)
    except CheckpointError as err:
        _fail(str(err))
    try:
        config = CollectConfig(train_tracks=_track_list(train_tracks, "train"), dev_tracks=_track_list(dev_tracks, "dev"),
                               test_tracks=_track_list(test_tracks, "test"), procedural_tracks=procedural_tracks,
                               procedural_styles=tuple(procedural_style.split("+")),
                               train_frames=train_frames, dev_frames=dev_frames, test_frames=test_frames,
                               shard_rows=shard_rows, seed=seed,
                               behaviour_perception=None if behaviour_perception is None else str(behaviour_perception))
    except ValueError as err:
        _fail(f"--procedural-style {procedural_style!r}: {err}")
    info = {"path": str(agent_path), "num_timesteps": teacher.metadata.get("num_timesteps"),
            "seed": teacher.metadata.get("seed")}
    try:
        with _interrupt_note(lambda: f"the shards finished so far are in {out}; the same command resumes"), \
                _ray_errors():
            manifest = run_collect(partial(SonarAgent.load, agent_path), config, out, info, workers, progress, ray)
    except (DatasetError, PerceptionCheckpointError) as err:
        _fail(str(err))
    counts = {split: sum(s["rows"] for s in manifest["shards"] if s["split"] == split) for split in ("train", "dev", "test")}
    typer.echo(f"{out}: " + ", ".join(f"{n:,} {split}" for split, n in counts.items()) +
               f" frames in {len(manifest['shards'])} shards")


@app.command("plot-weightings")
def plot_weightings_command(
    data: Path = typer.Option(Path("data/perception"), "--data", help="A dataset from `racing collect`."),
    out: Path = typer.Option(Path("weightings.png"), "--out", help="PNG to write.", callback=_file_out),
    split: str = typer.Option("train", "--split", help="Whose gradients to draw."),
) -> None:
    """Draw the uniform, heuristic and gradient loss weightings over the ray angles (the paper's Fig. 4)."""
    from racing.perception.common.dataset import DatasetError, load_split
    from racing.perception.plots import plot_weightings

    try:
        dataset = load_split(data, split)
        plot_weightings(dataset.ray_angles_deg, dataset.action_grad, out)
    except (DatasetError, ValueError) as err:
        _fail(str(err))
    typer.echo(f"wrote {out}")


@app.command("train-perception")
def train_perception_command(
    data: list[Path] = typer.Option([Path("data/perception")], "--data",
                                    help="A dataset from `racing collect`; repeat it to train on several (DAgger)."),
    init: Path = typer.Option(None, "--init", help="Start from this CNN checkpoint's weights (a DAgger round)."),
    out: Path = typer.Option(None, "--out", help="Output directory (default runs/perception-WEIGHTING).",
                             callback=_dir_out),
    weighting: str = typer.Option("gradient", "--weighting", help="uniform, heuristic or gradient."),
    epochs: int = typer.Option(10, "--epochs", min=1, help="Passes over the training split."),
    batch_size: int = typer.Option(64, "--batch-size", min=1, help="Minibatch size."),
    learning_rate: float = typer.Option(1e-3, "--lr", min=0.0, help="Peak learning rate (cosine schedule).",
                                        callback=_finite),
    seed: int = typer.Option(0, "--seed", help="Seed of the initial weights, shuffling and mirroring.",
                             callback=_seed),
    threads: int = typer.Option(2, "--threads", min=1, help="Torch threads."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
    task: str = typer.Option("rays", "--task", help="rays (SonarNet), segmentation (SegNet masks) or joint "
                             "(masks and rays, shared trunk)."),
    loss: str = typer.Option(None, "--loss", help="segmentation/joint: ce (default), wasserstein (hand-set D, "
                             "--ground-matrix) or wasserstein-learned (D learned with an actor-critic)."),
    ground_matrix: Path = typer.Option(None, "--ground-matrix", help="wasserstein: the ground matrix D (.toml or "
                                       ".json); wasserstein-learned: the hand-set D to draw the learned one beside."),
    max_train_frames: int = typer.Option(0, "--max-train-frames", min=0,
                                         help="A seeded random subset of the train split (0: all)."),
    rounds: int = typer.Option(4, "--rounds", min=1, help="wasserstein-learned: rounds of D update, actor-critic "
                               "and --epochs segmenter epochs."),
    rl_steps: int = typer.Option(2000, "--rl-steps", min=0, help="wasserstein-learned: actor-critic env steps a round."),
) -> None:
    """Train the SonarNet CNN (3 frames → 19 rays), or with --task a SegNet segmenter; keeps the
    best-on-dev checkpoint and draws the figures."""
    from racing.perception.common.checkpoint import PerceptionCheckpointError
    from racing.perception.common.dataset import DatasetError
    from racing.perception.sonarnet.train import PerceptionTrainConfig, TrainingDiverged, train_perception

    if task != "rays":
        return _train_segmenter(data, init, out, task, loss or "ce", ground_matrix, weighting, epochs, batch_size,
                                learning_rate, seed, threads, progress, max_train_frames, rounds, rl_steps)
    if loss is not None or ground_matrix is not None:
        _fail("--loss and --ground-matrix are for --task segmentation or joint")
    try:
        config = PerceptionTrainConfig(weighting=weighting, epochs=epochs, batch_size=batch_size,
                                       learning_rate=learning_rate, seed=seed, torch_threads=threads,
                                       max_train_frames=max_train_frames)
    except ValueError as err:
        _fail(f"--weighting/--lr/--epochs: {err}")
    out = _dir_out(out or Path(f"runs/perception-{weighting}"))
    checkpoint = out / "perception.safetensors"
    try:
        with _interrupt_note(lambda: f"the best checkpoint so far is {checkpoint}" if checkpoint.is_file()
                             else "no checkpoint was written"):
            result = train_perception(data, out, config, progress, log=typer.echo, init=init)
    except (DatasetError, PerceptionCheckpointError, TrainingDiverged) as err:
        _fail(str(err))
    final = result.test or result.dev
    typer.echo(f"best epoch {result.best_epoch}: {'test' if result.test else 'dev'} |error| {final['mae_m']:.2f} m, "
               f"rmse {final['rmse_m']:.2f} m; {result.checkpoint} ({result.wall_time_s / 60:.1f} min)")


def _train_segmenter(data, init, out, task, loss, ground_matrix, weighting, epochs, batch_size, learning_rate, seed,
                     threads, progress, max_train_frames, rounds, rl_steps) -> None:
    """train-perception --task segmentation|joint (racing.perception.segmentation.train)."""
    from dataclasses import replace as dc_replace

    from racing.perception.common.checkpoint import PerceptionCheckpointError
    from racing.perception.common.dataset import DatasetError
    from racing.perception.sonarnet.train import TrainingDiverged
    from racing.perception.segmentation.train import LearnedGroundConfig, SegmenterTrainConfig, train_segmenter
    from racing.perception.segmentation.wasserstein import GroundMatrixError, load_ground_matrix

    try:
        config = SegmenterTrainConfig(task=task, loss=loss, weighting=weighting, epochs=epochs, batch_size=batch_size,
                                      learning_rate=learning_rate, seed=seed, torch_threads=threads,
                                      max_train_frames=max_train_frames,
                                      learned=dc_replace(LearnedGroundConfig(), rounds=rounds, rl_steps=rl_steps))
    except ValueError as err:
        _fail(f"--task/--loss/--weighting/--lr: {err}")
    if loss == "wasserstein" and ground_matrix is None:
        _fail("--loss wasserstein: give the ground matrix D with --ground-matrix FILE (.toml or .json)")
    if loss == "ce" and ground_matrix is not None:
        _fail("--ground-matrix: the ce loss has no ground matrix")
    try:
        ground = None if ground_matrix is None else load_ground_matrix(ground_matrix)
    except GroundMatrixError as err:
        _fail(str(err))
    out = _dir_out(out or Path(f"runs/segmenter-{task}-{loss}"))
    checkpoint = out / "perception.safetensors"
    try:
        with _interrupt_note(lambda: f"the best checkpoint so far is {checkpoint}" if checkpoint.is_file()
                             else "no checkpoint was written"):
            result = train_segmenter(data, out, config, ground if loss == "wasserstein" else None, progress,
                                     log=typer.echo, init=init, reference_ground=ground)
    except (DatasetError, PerceptionCheckpointError, TrainingDiverged) as err:
        _fail(str(err))
    final = result.test or result.dev
    rays = f", rays |error| {final['ray_mae_m']:.2f} m" if "ray_mae_m" in final else ""
    typer.echo(f"best epoch {result.best_epoch}: {'test' if result.test else 'dev'} mIoU {final['miou']:.4f}, "
               f"pixel accuracy {final['pixel_accuracy']:.4f}, severe-error rate {final['severe_error_rate']:.5f}"
               f"{rays}; {result.checkpoint} ({result.wall_time_s / 60:.1f} min)")


@app.command("evaluate-perception")
def evaluate_perception_command(
    perception: Path = typer.Option(..., "--perception", help="A perception checkpoint (segmenter or ray CNN)."),
    data: list[Path] = typer.Option([Path("data/perception")], "--data", help="A dataset from `racing collect`; "
                                    "repeat it to score on several."),
    split: str = typer.Option("test", "--split", help="train, dev or test.", callback=_split),
    json_out: Path = typer.Option(None, "--json", help="Write the scores as JSON here.", callback=_file_out),
    plot: Path = typer.Option(None, "--plot", help="Segmenters: draw the confusion matrix here (PNG).",
                              callback=_file_out),
    sample: Path = typer.Option(None, "--sample", help="Segmenters: draw a frame, its true and predicted mask "
                                "and the error map here (PNG).", callback=_file_out),
    seed: int = typer.Option(0, "--seed", help="Picks the sample frame (the same frame for every model).",
                             callback=_seed),
    threads: int = typer.Option(2, "--threads", min=1, help="Torch threads."),
) -> None:
    """Score a perception checkpoint on stored frames: per-class IoU, recall and precision, mIoU,
    pixel accuracy, confusion matrix, severe-error rate (grass/barrier read as road/marking/kerb),
    and the ray error in metres where rays are predicted."""
    import json as json_module

    import numpy as np
    import torch

    from racing.perception.common.checkpoint import PerceptionCheckpointError
    from racing.perception.common.dataset import DatasetError
    from racing.perception.evaluate import evaluate_perception
    from racing.perception.segmentation.model import CLASSES
    from racing.atomic import atomic_write_text

    torch.set_num_threads(threads)
    try:
        evaluation = evaluate_perception(perception, data, split)
    except (DatasetError, PerceptionCheckpointError) as err:
        _fail(str(err))
    report = evaluation.report
    if (plot or sample) and evaluation.masks is None:
        _fail(f"--plot/--sample: {perception} is a ray CNN; it predicts no masks")
    n = len(evaluation.data)
    typer.echo(f"{perception} on {', '.join(map(str, data))} ({split}, {n:,} frames)")
    if "miou" in report:
        typer.echo(f"{'class':>8} {'IoU':>7} {'recall':>7} {'precision':>9}")
        fmt = lambda v: f"{v:.4f}" if v is not None else "-"  # noqa: E731
        for name in CLASSES:
            c = report["classes"][name]
            typer.echo(f"{name:>8} {fmt(c['iou']):>7} {fmt(c['recall']):>7} {fmt(c['precision']):>9}")
        typer.echo(f"mIoU {fmt(report['miou'])}, pixel accuracy {fmt(report['pixel_accuracy'])}, severe-error rate "
                   f"{report['severe_error_rate'] if report['severe_error_rate'] is not None else '-'}")
    if "ray_mae_m" in report:
        typer.echo(f"ray mean absolute error {report['ray_mae_m']:.3f} m")
    if json_out is not None:
        atomic_write_text(json_out, json_module.dumps(report, indent=1) + "\n")
        typer.echo(f"wrote {json_out}")
    if plot is not None:
        from racing.perception.plots import plot_confusion

        plot_confusion(np.asarray(report["confusion"]), CLASSES, plot,
                       f"{perception.parent.name} ({split}, {n:,} frames)")
        typer.echo(f"wrote {plot}")
    if sample is not None:
        from racing.perception.plots import plot_segmentation_sample

        k = int(np.random.default_rng(seed).integers(n))
        d = evaluation.data
        plot_segmentation_sample(d.frames[k], d.segmentation[k], evaluation.masks[k], sample,
                                 f"{perception.parent.name}: {d.track[k]} ({split}), frame {k}")
        typer.echo(f"wrote {sample}")


@app.command("bench-pixels")
def bench_pixels(
    perception: Path = typer.Option(None, "--perception", help="A CNN checkpoint; the shipped default by default."),
    agent: Path = typer.Option(None, "--agent", help="An agent checkpoint; the shipped CNNs' agent by default."),
    steps: int = typer.Option(3_000, "--steps", min=100, help="Pixel-pipeline env steps (resets included)."),
    repeats: int = typer.Option(200, "--repeats", min=3, help="Timed forward passes per batch size (median)."),
    track: str = typer.Option("meadow", "--track", help="Track to drive."),
    segmenter: Path = typer.Option(None, "--segmenter", help="Also time this segmenter (SegNet) checkpoint; "
                                   "models/segmenter-ce by default when it is there."),
    json_out: Path = typer.Option(None, "--json", help="Also time every module of the pixel and Oracle paths "
                                  "(each in a fresh process, for its own peak memory) and the Oracle pipeline; "
                                  "write it all as JSON.", callback=_file_out),
) -> None:
    """CNN and segmenter inference ms per frame (batch 1 and 64), peak memory, and the pixel pipeline's
    env steps/s, on one core."""
    import datetime
    import platform

    import torch

    from racing.agents.checkpoint import CheckpointError
    from racing.bench import peak_rss_mb, pinned_to_one_core
    from racing.coupling.bench import bench_inference, bench_pipeline
    from racing.coupling.oracle_driver import OracleDriver
    from racing.coupling.pixel_driver import PIXEL_PIPELINE_AGENT, RAY_CNN_AGENT, PixelDriver
    from racing.perception.common.checkpoint import DEFAULT_WEIGHTING, PerceptionCheckpointError, shipped_perception

    before_mb = peak_rss_mb()
    perception = perception or shipped_perception(DEFAULT_WEIGHTING)
    try:
        driver = PixelDriver.load(agent or RAY_CNN_AGENT, perception)
        resolve_source(track)
        segmenter_model = _bench_segmenter_model(segmenter)
    except (CheckpointError, PerceptionCheckpointError, TrackError) as err:
        _fail(str(err))
    torch.set_num_threads(1)
    with pinned_to_one_core() as core:
        typer.echo(f"racing bench-pixels, {datetime.date.today()}, {platform.machine()}, python "
                   f"{platform.python_version()}, torch {torch.__version__}, 1 thread pinned to core {core}")
        typer.echo(f"CNN {perception}")
        typer.echo(f"{'batch':>6} {'ms/batch':>9} {'ms/frame':>9} {'peak RSS MB':>12}")
        for batch in (1, 64):
            r = bench_inference(driver, batch, repeats)
            typer.echo(f"{r.batch:>6} {r.ms_per_batch:>9.2f} {r.ms_per_frame:>9.3f} {r.peak_rss_mb:>12.0f}")
        typer.echo(f"(peak RSS before loading the models: {before_mb:.0f} MB)")
        _bench_segmenter(segmenter_model, repeats)
        p = bench_pipeline(driver, track, steps)
        _echo_pipeline("ray-CNN pipeline", track, p)
        oracle = None
        if segmenter_model is not None:  # the shipped pixel pipeline's path: the segmenter and the Oracle
            oracle = bench_pipeline(OracleDriver.load(agent or PIXEL_PIPELINE_AGENT, segmenter_model[1]), track, steps)
            _echo_pipeline("pixel pipeline (segmenter + Oracle)", track, oracle)
        if json_out is not None:
            _bench_pixels_json(json_out, agent or RAY_CNN_AGENT, perception,
                               segmenter_model[1] if segmenter_model else None, track, steps, repeats, p, oracle, core)


def _echo_pipeline(label: str, track: str, p) -> None:
    ms = p.per_step_ms
    typer.echo(f"{label} on {track}: {p.steps_per_s:.0f} env steps/s ({p.real_time_factor:.1f}x real time), "
               f"{p.steps} steps, {p.resets} resets; per step ms: camera {ms['camera']:.2f}, "
               f"perception {ms['perception']:.2f}"
               + (f" (segmenter {ms['segmenter']:.2f}, oracle {ms['oracle']:.2f})" if "oracle" in ms else "")
               + f", agent {ms['agent']:.2f}, rest {ms['rest']:.2f}")


def _bench_segmenter_model(path: Path | None):
    """The segmenter bench-pixels times (and its path): ``path``, else the shipped CE one if there."""
    from racing.perception.common.checkpoint import SHIPPED_DIR
    from racing.perception.sonarnet.model import fused_for_inference
    from racing.perception.segmentation.model import load_segmenter

    default = SHIPPED_DIR / "segmenter-ce" / "perception.safetensors"
    if path is None and not default.is_file():
        return None
    return fused_for_inference(load_segmenter(path or default)[0]), path or default  # as it drives


def _bench_segmenter(loaded, repeats: int) -> None:
    """bench-pixels' segmenter lines: ms per frame at batch 1 and 64 and peak RSS."""
    from racing.perception.evaluate import bench_segmenter

    if loaded is None:
        return
    model, path = loaded
    typer.echo(f"segmenter {path}")
    typer.echo(f"{'batch':>6} {'ms/batch':>9} {'ms/frame':>9} {'peak RSS MB':>12}")
    for batch in (1, 64):
        r = bench_segmenter(model, batch, repeats)
        typer.echo(f"{r.batch:>6} {r.ms_per_batch:>9.2f} {r.ms_per_frame:>9.3f} {r.peak_rss_mb:>12.0f}")


@app.command("train-coupled")
def train_coupled_command(
    agent: Path = typer.Option(None, "--agent", help="Start agent; the shipped CNNs' agent by default."),
    perception: Path = typer.Option(None, "--perception", help="Start CNN; the shipped default CNN by default."),
    out: Path = typer.Option(Path("runs/coupled"), "--out", help="Output directory (best pair at the top, last/).",
                             callback=_dir_out),
    iterations: int = typer.Option(10, "--iterations", min=1, help="Rollout-and-update iterations."),
    n_envs: int = typer.Option(8, "--envs", min=1, help="Rollout envs (the agent's training tracks)."),
    rollout_steps: int = typer.Option(1024, "--rollout-steps", min=1, help="Steps per env and iteration."),
    epochs: int = typer.Option(2, "--epochs", min=1, help="Passes over each rollout."),
    batch_size: int = typer.Option(256, "--batch-size", min=1, help="Minibatch size."),
    agent_lr: float = typer.Option(1e-4, "--agent-lr", min=0.0, help="The agent's learning rate.", callback=_finite),
    perception_lr: float = typer.Option(1e-5, "--perception-lr", min=0.0, help="The CNN's learning rate.",
                                        callback=_finite),
    supervised_weight: float = typer.Option(
        0.0, "--supervised-weight", min=0.0, callback=_finite,
        help="Weight of the CNN's L2 loss to the true rays on the rollout frames, beside dL/dŷ (0: Eq. 2 alone)."),
    eval_tracks: str = typer.Option("sweepfield,procedural:1000000,procedural:technical:1000000", "--eval-tracks",
                                    help="Tracks the pair is scored on after every iteration (not dev or test)."),
    eval_seconds: float = typer.Option(1200.0, "--eval-seconds", min=1.0, callback=_finite,
                                       help="Cap of each scoring episode in simulated seconds (and 1 lap)."),
    eval_episodes: int = typer.Option(1, "--eval-episodes", min=1,
                                      help="Scoring episodes per track (start poses jittered by seed)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the rollouts and minibatches.", callback=_seed),
    threads: int = typer.Option(2, "--threads", min=1, help="Torch threads."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
) -> None:
    """Retrain agent and CNN together from pixels: the CNN learns from the agent's dL/dŷ (paper §3.4)."""
    from dataclasses import replace as dc_replace

    import torch

    from racing.agents.checkpoint import CheckpointError
    from racing.agents.learner import AgentUpdateConfig
    from racing.coupling.coupled import CoupledConfig, train_coupled
    from racing.coupling.pixel_driver import RAY_CNN_AGENT
    from racing.perception.common.checkpoint import DEFAULT_WEIGHTING, PerceptionCheckpointError, shipped_perception
    from racing.perception.sonarnet.learner import PerceptionUpdateConfig

    torch.set_num_threads(threads)
    try:
        scored_on = tuple(parse_tracks(eval_tracks))
        for source in scored_on:
            split = resolve_source(source).split
            if split not in ("train", PROCEDURAL_SPLIT):
                _fail(f"--eval-tracks: {source!r} is a {split} track; score the pair on "
                      "train or procedural tracks, and keep dev and test held out")
    except (TrackError, ValueError) as err:
        _fail(str(err))
    config = CoupledConfig(iterations=iterations, n_envs=n_envs, rollout_steps=rollout_steps, n_epochs=epochs,
                           batch_size=batch_size, seed=seed, eval_tracks=scored_on, eval_max_sim_time_s=eval_seconds,
                           eval_episodes=eval_episodes, agent=dc_replace(AgentUpdateConfig(), learning_rate=agent_lr),
                           perception=dc_replace(PerceptionUpdateConfig(), learning_rate=perception_lr,
                                                 supervised_weight=supervised_weight))
    try:
        with _interrupt_note(lambda: f"the best pair so far is in {out}, the last in {out / 'last'}"
                             if (out / "agent.zip").is_file() else "no pair was written"):
            result = train_coupled(agent or RAY_CNN_AGENT, perception or shipped_perception(DEFAULT_WEIGHTING),
                                   out, config, progress, log=typer.echo)
    except (CheckpointError, PerceptionCheckpointError) as err:
        _fail(str(err))
    best = result.history[result.best_iteration]
    typer.echo(f"best iteration {result.best_iteration} (eval mean {best['eval_mean_m']:.0f} m): {result.agent_path}, "
               f"{result.perception_path} ({result.wall_time_s / 60:.1f} min)")


def _oracle_config(mode: str, t: float, cut: float, smoothing: float):
    """The OracleConfig of evaluate-oracle's and plot-oracle's options, or one line and exit 2."""
    from dataclasses import replace as dc_replace

    from racing.configuration import ConfigError
    from racing.perception.oracle.ipm import RayCastConfig
    from racing.perception.oracle.rays import OracleConfig

    try:
        return dc_replace(OracleConfig(), mode=mode, t=t, smoothing_sigma_px=smoothing, rays=RayCastConfig(cut=cut))
    except ConfigError as err:
        _fail(f"--{err.key.replace('smoothing_sigma_px', 'smoothing').replace('rays.', '')}: {err.problem}")


@app.command("evaluate-oracle")
def evaluate_oracle_command(
    data: Path = typer.Option(Path("data/perception"), "--data", help="A dataset from `racing collect`."),
    split: str = typer.Option("test", "--split", help="train, dev or test.", callback=_split),
    segmenter: Path = typer.Option(None, "--segmenter", help="Also score this segmenter's maps (the true "
                                   "segmentation's one-hot, the upper bound, is always scored)."),
    sonarnet: Path = typer.Option(None, "--sonarnet", help="The ray CNN beside it; the shipped default by default."),
    mode: str = typer.Option("threshold", "--mode", help="Reduce mode: threshold or weighted."),
    t: float = typer.Option(0.5, "--t", help="The threshold mode's confidence t.", callback=_finite),
    cut: float = typer.Option(0.5, "--cut", help="A pixel scoring at least this is drivable for the rays.",
                              callback=_finite),
    smoothing: float = typer.Option(1.0, "--smoothing", help="Gaussian smoothing sigma in pixels (0: none).",
                                    callback=_finite),
    online_tracks: str = typer.Option("split:test", "--online-tracks", help="Tracks the out-of-view sources are "
                                      "driven on (the teacher on the true rays); '' to skip."),
    online_steps: int = typer.Option(300, "--online-steps", min=1, help="Steps driven per online track."),
    json_out: Path = typer.Option(None, "--json", help="Write the report as JSON.", callback=_file_out),
    plot: Path = typer.Option(None, "--plot", help="Draw the threshold sweep and the ray error per angle (PNG).",
                              callback=_file_out),
    seed: int = typer.Option(0, "--seed", help="Seed of the online drives.", callback=_seed),
    threads: int = typer.Option(2, "--threads", min=1, help="Torch threads."),
) -> None:
    """The Oracle scored: drivable-area IoU of its maps in both reduce modes and a threshold sweep,
    and the rays measured on them, per angle, beside SonarNet's on the same frames; the rays out of
    the camera's view from each source (memory, head, parallel), driven."""
    import json as json_module

    import torch

    from racing.agents.policy import SonarAgent
    from racing.coupling.pixel_driver import RAY_CNN_AGENT
    from racing.perception.common.checkpoint import DEFAULT_WEIGHTING, PerceptionCheckpointError, shipped_perception
    from racing.perception.common.dataset import DatasetError
    from racing.coupling.oracle_eval import format_report, oracle_report
    from racing.atomic import atomic_write_text

    config = _oracle_config(mode, t, cut, smoothing)
    torch.set_num_threads(threads)
    try:
        tracks = parse_tracks(online_tracks) if online_tracks.strip() else []
        camera = SonarAgent.load(RAY_CNN_AGENT).env_config.camera  # the pixel pipeline's (and the data's)
        report = oracle_report(data, split, config, camera, sonarnet or shipped_perception(DEFAULT_WEIGHTING),
                               segmenter, tracks, online_steps, RAY_CNN_AGENT, seed)
    except (TrackError, DatasetError, PerceptionCheckpointError) as err:
        _fail(str(err))
    typer.echo(format_report(report))
    if json_out is not None:
        atomic_write_text(json_out, json_module.dumps(report, indent=1) + "\n")
        typer.echo(f"wrote {json_out}")
    if plot is not None:
        from racing.perception.oracle.plots import plot_oracle_report

        plot_oracle_report(report, plot)
        typer.echo(f"wrote {plot}")


@app.command("plot-oracle")
def plot_oracle_command(
    data: Path = typer.Option(Path("data/perception"), "--data", help="A dataset from `racing collect`."),
    out: Path = typer.Option(..., "--out", help="The figure (PNG).", callback=_file_out),
    split: str = typer.Option("test", "--split", help="train, dev or test.", callback=_split),
    segmenter: Path = typer.Option(None, "--segmenter", help="A segmenter checkpoint; by default the true "
                                   "segmentation's one-hot (the upper bound)."),
    index: int = typer.Option(None, "--index", min=0, help="The frame; by default one drawn with --seed."),
    seed: int = typer.Option(0, "--seed", help="Draws the frame (the same frame for every segmenter).",
                             callback=_seed),
    mode: str = typer.Option("threshold", "--mode", help="Reduce mode the rays are measured in."),
    t: float = typer.Option(0.5, "--t", help="The threshold mode's confidence t.", callback=_finite),
    cut: float = typer.Option(0.5, "--cut", help="A pixel scoring at least this is drivable.", callback=_finite),
    smoothing: float = typer.Option(1.0, "--smoothing", help="Gaussian smoothing sigma in pixels (0: none).",
                                    callback=_finite),
) -> None:
    """One stored frame through the Oracle: the frame, its true classes, the drivability map in both
    reduce modes and smoothed, and the map from above with the rays measured on it and the true rays."""
    import numpy as np

    from racing.agents.policy import SonarAgent
    from racing.coupling.pixel_driver import RAY_CNN_AGENT
    from racing.perception.common.checkpoint import PerceptionCheckpointError
    from racing.perception.common.dataset import DatasetError, load_split
    from racing.perception.oracle.ipm import RayCaster
    from racing.coupling.oracle_eval import frame_maps
    from racing.perception.oracle.plots import plot_oracle_sample
    from racing.perception.segmentation.model import load_segmenter

    config = _oracle_config(mode, t, cut, smoothing)
    try:
        loaded = load_split(data, split)
        model = load_segmenter(segmenter)[0] if segmenter is not None else None
    except (DatasetError, PerceptionCheckpointError) as err:
        _fail(str(err))
    n = len(loaded)
    if index is not None and index >= n:
        _fail(f"--index: {index} is past the {n:,} frames of the {split} split")
    k = index if index is not None else int(np.random.default_rng(seed).integers(n))
    camera = SonarAgent.load(RAY_CNN_AGENT).env_config.camera  # the pixel pipeline's (and the data's)
    maps, used = frame_maps(loaded, k, config, model)
    cast = RayCaster(camera, loaded.ray_angles_deg, 200.0, config.rays).cast(maps[used][None])
    measured = ~cast.open[0]
    oracle_m = np.where(cast.clear[0], 200.0, cast.range_m[0])
    plot_oracle_sample(loaded.frames[k][-1], loaded.segmentation[k], maps, used, loaded.ray_angles_deg, oracle_m,
                       measured, loaded.sonar[k] * 200.0, camera, out,
                       f"{loaded.track[k]} ({split}), frame {k}: "
                       + (f"segmenter {segmenter}" if segmenter is not None else "true segmentation as probabilities"))
    typer.echo(f"wrote {out}: frame {k} of {split}, {loaded.track[k]}")


def _bench_pixels_json(path: Path, agent: Path, perception: Path, segmenter: Path | None, track: str, steps: int,
                       repeats: int, pixels, oracle, core) -> None:
    """bench-pixels --json: every module alone, the Oracle pipelines' env steps/s, and the file."""
    import datetime
    import json as json_module
    import platform

    import torch

    from racing.coupling.bench import MODULES, MODULES_ARE, PER_STEP_MS, bench_pipeline, module_bench, module_setup
    from racing.coupling.oracle_driver import OracleDriver
    from racing.atomic import atomic_write_text

    setup = module_setup(agent, segmenter, perception, track)
    modules, absent = {}, "no segmenter checkpoint has shipped (models/segmenter-ce); give one with --segmenter"
    typer.echo(f"{'module':>10} {'ms/frame b1':>12} {'ms/frame b64':>13} {'peak RSS MB':>12} {'base MB':>8}")
    for name in MODULES:
        if name in ("segmenter_eager", "segmenter", "drivability") and segmenter is None:
            modules[name] = {"absent": absent}
            typer.echo(f"{name:>10} {'-':>12} {'-':>13} {'-':>12} {'-':>8}  ({absent})")
            continue
        r = module_bench(name, setup, repeats)
        modules[name] = r
        typer.echo(f"{name:>10} {r['ms_batch1']:>12.3f} {r['ms_batch64']:>13.3f} {r['peak_mb']:>12.0f} "
                   f"{r['base_mb']:>8.0f}")
    rates = {"pixels": pixels.steps_per_s}
    truth = bench_pipeline(OracleDriver.load(agent, None), track, steps)
    rates["oracle_truth"] = truth.steps_per_s  # the diagnostic: the true segmentation, no segmenter
    if oracle is not None:
        rates["oracle"] = oracle.steps_per_s
    else:
        rates["oracle"], rates["oracle_absent"] = None, absent
    for label, rate in rates.items():
        if isinstance(rate, float):
            typer.echo(f"{label} pipeline on {track}: {rate:.0f} env steps/s")
    report = {"date": str(datetime.date.today()), "machine": platform.machine(), "python": platform.python_version(),
              "torch": torch.__version__, "core": core, "torch_threads": 1, "track": track, "steps": steps,
              "agent": str(agent), "sonarnet": str(perception), "segmenter": str(segmenter) if segmenter else None,
              "peak_mb_is": "the peak resident memory of a fresh process that ran only that module (base_mb: "
                            "that process, imports done, before building it)",
              "modules": modules, "modules_are": MODULES_ARE, "pipeline_steps_per_s": rates,
              "pipelines_are": {"pixels": "the ray CNN (sonarnet) and its agent", "oracle": "the segmenter and the "
                                "Oracle with the shipped pixel pipeline's agent (the shipped pixel pipeline)",
                                "oracle_truth": "the Oracle on the true segmentation (no segmenter)"},
              "pipeline_per_step_ms_is": PER_STEP_MS,
              "pipeline_per_step_ms": {"pixels": pixels.per_step_ms, "oracle_truth": truth.per_step_ms,
                                       **({"oracle": oracle.per_step_ms} if oracle is not None else {})}}
    atomic_write_text(path, json_module.dumps(report, indent=1) + "\n")
    typer.echo(f"wrote {path}")
