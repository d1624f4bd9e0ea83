"""Agent commands: ``train-agent``, ``select-agent``, ``sweep`` and ``bench`` (the env, or training)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import typer

from racing.agents.checkpoint import copy_checkpoint, read_metadata
from racing.agents.config import AgentConfig
from racing.agents.select import best_checkpoint, score_checkpoints, selection_record
from racing.agents.sweep import SweepRule, parse_seeds, run_sweep, summary
from racing.atomic import atomic_write_text
from racing.bench.env import report_env
from racing.bench.training import report_training
from racing.cli.options import (AGENT_HELP, RAY_HELP, SONAR_SOURCE_HELP, agent_file, dir_out, file_out,
                                interrupt_note, ray, reported, seed, sonar_source_option)
from racing.coupling.drivers import sonar_source
from racing.evaluation.rollout import EpisodeCap
from racing.tracks.catalog import selection_tracks


def bench(
    steps: int = typer.Option(None, min=1000, help="Env steps per run and mode (resets included; default 10,000); "
                              "with --train, training steps (default 131,072)."),
    repeats: int = typer.Option(3, min=1, help="Runs per mode; the median is reported."),
    track: str = typer.Option("sweepfield", help="Track to drive."),
    modes: str = typer.Option("sonar,camera", help="Comma-separated observation modes."),
    seed_value: int = typer.Option(0, "--seed", callback=seed),
    train: bool = typer.Option(False, "--train", help="Time PPO training instead: the --config recipe from step "
                               "0 (or --resume), split into setup, reset, step, policy, update and rest (all cores)."),
    config: Path = typer.Option(Path("pipelines/sonar_agent.toml"), "--config",
                                help="--train: the recipe (AgentConfig TOML); the shipped agent's by default."),
    source: str = typer.Option("true", "--sonar-source", help=f"--train: what the training envs' rays are, as for "
                               f"train-agent: {SONAR_SOURCE_HELP}.", callback=sonar_source_option),
    resume: Path = typer.Option(None, "--resume", help=f"--train: {AGENT_HELP} to train on from, as a fine-tune's "
                                "recipe runs (train-agent --resume).", callback=agent_file),
) -> None:
    """Env steps per second and real-time factor on one core, and where the time goes; with
    --train, training steps per second of a recipe."""
    with reported():
        if train:
            report_training(config, steps or 131_072, sonar_source(source), resume, log=typer.echo)
        else:
            report_env([m.strip() for m in modes.split(",") if m.strip()], track, steps or 10_000, repeats,
                       seed_value, log=typer.echo)


def train_agent(
    config: Path = typer.Option(None, "--config", help="A TOML file of AgentConfig keys (see pipelines/)."),
    out: Path = typer.Option(Path("runs/sonar-agent"), "--out", help="Directory for checkpoints and logs.",
                             callback=dir_out),
    algo: str = typer.Option(None, "--algo", help="ppo or a2c (overrides the config)."),
    steps: int = typer.Option(None, "--steps", min=1, help="Total env steps (overrides the config)."),
    seed_value: int = typer.Option(None, "--seed", help="Seed (overrides the config).", callback=seed),
    procedural: bool = typer.Option(None, "--procedural/--no-procedural",
                                    help="Also train on procedurally generated tracks (overrides the config)."),
    resume: Path = typer.Option(None, "--resume", help=f"{AGENT_HELP} to continue from up to the total steps.",
                                callback=agent_file),
    source: str = typer.Option("true", "--sonar-source", help=f"What the training envs' rays are: {SONAR_SOURCE_HELP}"
                               "; oracle and pixels render every step (pixels segments each process's envs in one "
                               "batch: set env_processes = 2 in the recipe for both cores).",
                               callback=sonar_source_option),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
) -> None:
    """Train a sonar agent (stable-baselines3 PPO or A2C) on the train tracks, headless."""
    overrides = {k: v for k, v in dict(algorithm=algo, total_steps=steps, seed=seed_value,
                                       procedural=procedural).items() if v is not None}

    def kept() -> str:
        last = out / "last.zip"
        if not last.is_file():
            return f"no checkpoint in {out} yet"
        return f"the last checkpoint is {last} ({read_metadata(last)['num_timesteps']:,} steps)"

    with reported():
        agent_config = dataclasses.replace(AgentConfig.from_toml(config) if config is not None else AgentConfig(),
                                           **overrides)
        with interrupt_note(kept):
            result = sonar_source(source).train(agent_config, out, resume=resume, progress=progress)
    best = "" if result.best_eval_mean_m is None else \
        f"; best eval-track mean {result.best_eval_mean_m:.0f} m in {result.best_path}"
    typer.echo(f"trained {result.num_timesteps:,} steps in {result.wall_time_s / 60:.1f} min; "
               f"last checkpoint {result.last_path}{best}")


def select_agent(
    checkpoints: list[Path] = typer.Argument(..., help="Agent checkpoints to compare, e.g. OUT/evaluated/*.zip."),
    tracks: str = typer.Option(..., "--tracks", help="Selection tracks (train, dev or val split, or procedural; "
                                                     "never test), comma-separated as for evaluate."),
    episodes: int = typer.Option(1, "--episodes", min=1, help="Episodes per track (seeded start jitter)."),
    seed_value: int = typer.Option(0, "--seed", help="Episode k of every track uses seed + k.", callback=seed),
    max_laps: int = typer.Option(1, "--max-laps", min=1, help="Episode cap in laps."),
    workers: int = typer.Option(None, "--workers", min=1, help="Processes; the number of cores by default."),
    out: Path = typer.Option(None, "--out", help="Copy the best checkpoint here (atomically).", callback=file_out),
    json_out: Path = typer.Option(None, "--json", help="Write every checkpoint's score as JSON.", callback=file_out),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
    ray_address: str = typer.Option(None, "--ray", help=RAY_HELP, callback=ray),
    source: str = typer.Option("true", "--sonar-source", help=f"The rays each checkpoint drives on while scored: "
                               f"{SONAR_SOURCE_HELP}; oracle and pixels drive as --driver pixels.",
                               callback=sonar_source_option),
) -> None:
    """Score agent checkpoints on selection tracks and keep the best (highest mean distance)."""
    with reported():
        sources = selection_tracks(tracks)
        with interrupt_note(lambda: "nothing was written"):
            scores = score_checkpoints([agent_file(c) for c in checkpoints], sources, episodes, seed_value,
                                       EpisodeCap(max_laps=max_laps), workers, progress, ray_address,
                                       sonar_source(source).make_driver)
    best = best_checkpoint(scores)
    typer.echo(f"{'checkpoint':<48} {'steps':>10} {'mean m':>8} {'min m':>8} {'lapped':>7}")
    for s in scores:
        mark = "  (best)" if s is best else ""
        typer.echo(f"{str(s.path):<48} {s.num_timesteps:>10,} {s.mean_m:>8.0f} {s.min_m:>8.0f} "
                   f"{s.tracks_lapped:>3}/{s.tracks:<3}{mark}")
    if json_out is not None:
        record = selection_record(scores, sources, episodes, seed_value, max_laps, source)
        atomic_write_text(json_out, json.dumps(record, indent=1) + "\n")
        typer.echo(f"wrote {json_out}")
    if out is not None:
        copy_checkpoint(best.path, out)
        typer.echo(f"copied {best.path} to {out}")


def sweep(
    config: Path = typer.Option(..., "--config", help="The recipe: a TOML file of AgentConfig keys (see pipelines/)."),
    seeds: str = typer.Option(..., "--seeds", help="Seeds to train: 1-8, 1,3,5 or both."),
    rule: Path = typer.Option(..., "--rule", help="The selection rule, a TOML file written before any score is seen "
                                                  "(racing/agents/sweep.py)."),
    out: Path = typer.Option(..., "--out", help="Directory of the trials, table.csv and winner.zip (resumed).",
                             callback=dir_out),
    ray_address: str = typer.Option(None, "--ray", help=RAY_HELP, callback=ray),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show the trials as they finish."),
    source: str = typer.Option("true", "--sonar-source", help=f"The rays the seeds train on and their checkpoints "
                               f"are scored on: {SONAR_SOURCE_HELP}; oracle and pixels, for the pixel pipeline's "
                               "agent, score them driving as --driver pixels.", callback=sonar_source_option),
    resume: Path = typer.Option(None, "--resume", help=f"{AGENT_HELP} every seed fine-tunes to the recipe's total "
                                "steps (as train-agent --resume).", callback=agent_file),
) -> None:
    """Train seeds of a recipe, score every kept checkpoint and choose the agent by a rule fixed first."""
    with reported():
        agent_config, sweep_rule = AgentConfig.from_toml(config), SweepRule.from_toml(rule)
        seed_list = parse_seeds(seeds)
        with interrupt_note(lambda: f"finished trials are kept in {out}; the same command resumes"):
            result = run_sweep(agent_config, seed_list, sweep_rule, out, ray_address, progress, sonar_source(source),
                               resume)
    typer.echo(summary(result, sweep_rule))
    typer.echo(f"wrote {out / 'table.csv'}" + (f" and {out / 'winner.zip'}" if result.winner is not None else ""))
