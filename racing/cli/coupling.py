"""Commands on the pieces joined: ``train-coupled`` (agent and ray CNN or segmenter retrained together), and the
Oracle's ``evaluate-oracle`` and ``plot-oracle``."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
import typer

from racing.agents.learner import AgentUpdateConfig
from racing.agents.policy import SonarAgent
from racing.atomic import atomic_write_text
from racing.cli.options import (AGENT_HELP, agent_file, dir_out, fail, file_out, finite, given, interrupt_note,
                                perception_file, reported, seed, split)
from racing.configuration import ConfigError
from racing.coupling.coupled import CoupledConfig, train_coupled
from racing.coupling.oracle_eval import format_report, frame_maps, frame_rays, oracle_report
from racing.perception.common.dataset import load_split
from racing.perception.oracle.ipm import RayCastConfig
from racing.perception.oracle.plots import plot_oracle_report, plot_oracle_sample
from racing.perception.oracle.rays import OracleConfig
from racing.perception.common.checkpoint import read_perception_metadata
from racing.perception.segmentation.learner import SegmenterUpdateConfig
from racing.perception.segmentation.model import is_segmenter, load_segmenter
from racing.perception.sonarnet.learner import PerceptionUpdateConfig
from racing.shipped import PIXEL_PIPELINE_AGENT, RAY_CNN_AGENT, ray_cnn
from racing.tracks.catalog import parse_tracks, selection_tracks


COUPLED_OPTIONS = {"iterations": "--iterations", "n_envs": "--envs", "rollout_steps": "--rollout-steps",
                   "n_epochs": "--epochs", "batch_size": "--batch-size", "agent.learning_rate": "--agent-lr",
                   "perception.learning_rate": "--perception-lr", "perception.supervised_weight": "--supervised-weight",
                   "segmenter.learning_rate": "--perception-lr", "segmenter.supervised_weight": "--supervised-weight",
                   "eval_tracks": "--eval-tracks", "eval_max_sim_time_s": "--eval-seconds",
                   "eval_episodes": "--eval-episodes", "seed": "--seed", "torch_threads": "--threads"}
"""train-coupled's options that set a CoupledConfig key: key path → option."""


def train_coupled_command(
    recipe: Path = typer.Option(None, "--config", help="A recipe: a TOML file of CoupledConfig keys (see "
                                "pipelines/coupled.toml); the options given beside it override its keys."),
    agent: Path = typer.Option(None, "--agent", help=f"{AGENT_HELP} to start from; the ray CNNs' agent by default, "
                               "the pixel pipeline's with a segmenter.", callback=agent_file),
    perception: Path = typer.Option(None, "--perception", help="Start CNN (a checkpoint or model folder): a ray CNN, "
                                    "or a segmenter, retrained through the soft Oracle; the shipped default ray CNN "
                                    "by default.", callback=perception_file),
    out: Path = typer.Option(Path("runs/coupled"), "--out", help="Output directory (best pair at the top, last/).",
                             callback=dir_out),
    iterations: int = typer.Option(None, "--iterations",
                                   help=f"Rollout-and-update iterations (default {CoupledConfig.iterations})."),
    n_envs: int = typer.Option(None, "--envs", help="Rollout envs, on the agent's training tracks (default "
                               f"{CoupledConfig.n_envs})."),
    rollout_steps: int = typer.Option(None, "--rollout-steps", help="Steps per env and iteration (default "
                                      f"{CoupledConfig.rollout_steps:,})."),
    epochs: int = typer.Option(None, "--epochs", help=f"Passes over each rollout (default {CoupledConfig.n_epochs})."),
    batch_size: int = typer.Option(None, "--batch-size", help=f"Minibatch size (default {CoupledConfig.batch_size})."),
    agent_lr: float = typer.Option(None, "--agent-lr", help="The agent's learning rate (default "
                                   f"{AgentUpdateConfig.learning_rate:g})."),
    perception_lr: float = typer.Option(None, "--perception-lr", help="The CNN's learning rate (default "
                                        f"{PerceptionUpdateConfig.learning_rate:g}; a segmenter's "
                                        f"{SegmenterUpdateConfig.learning_rate:g})."),
    supervised_weight: float = typer.Option(
        None, "--supervised-weight", help="Weight of the CNN's L2 loss to the true rays on the rollout frames, beside "
        f"dL/dŷ (default {PerceptionUpdateConfig.supervised_weight:g}: Eq. 2 alone); a segmenter's cross-entropy to "
        f"the true masks (default {SegmenterUpdateConfig.supervised_weight:g})."),
    eval_tracks: str = typer.Option(None, "--eval-tracks", help="Tracks the pair is scored on after every iteration, "
                                    f"not dev or test (default {','.join(CoupledConfig.eval_tracks)})."),
    eval_seconds: float = typer.Option(None, "--eval-seconds", help="Cap of each scoring episode in simulated "
                                       f"seconds, and 1 lap (default {CoupledConfig.eval_max_sim_time_s:g})."),
    eval_episodes: int = typer.Option(None, "--eval-episodes", help="Scoring episodes per track, start poses "
                                      f"jittered by seed (default {CoupledConfig.eval_episodes})."),
    seed_value: int = typer.Option(None, "--seed", help="Seed of the rollouts and minibatches (default "
                                   f"{CoupledConfig.seed})."),
    threads: int = typer.Option(None, "--threads", help=f"Torch threads (default {CoupledConfig.torch_threads})."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
) -> None:
    """Retrain agent and CNN together from pixels: the CNN learns from the agent's dL/dŷ (paper §3.4); a
    segmenter learns it through the soft Oracle's rays, beside its cross-entropy to the true masks."""
    with reported():
        scored_on = None if eval_tracks is None else \
            tuple(selection_tracks(eval_tracks, ("dev", "val", "test"), "score the coupled pair"))
        segmenter = perception is not None and is_segmenter(read_perception_metadata(perception))
    side = "segmenter" if segmenter else "perception"  # the CoupledConfig table of the CNN's own settings
    overrides = {"iterations": iterations, "n_envs": n_envs, "rollout_steps": rollout_steps, "n_epochs": epochs,
                 "batch_size": batch_size, "agent.learning_rate": agent_lr, f"{side}.learning_rate": perception_lr,
                 f"{side}.supervised_weight": supervised_weight, "eval_tracks": scored_on,
                 "eval_max_sim_time_s": eval_seconds, "eval_episodes": eval_episodes, "seed": seed_value,
                 "torch_threads": threads}
    with reported(options=given(overrides, COUPLED_OPTIONS)):
        config = CoupledConfig.from_toml(recipe, overrides)
    with reported(), interrupt_note(lambda: f"the best pair so far is in {out}, the last in {out / 'last'}"
                                    if (out / "agent.zip").is_file() else "no pair was written"):
        result = train_coupled(agent or (PIXEL_PIPELINE_AGENT if segmenter else RAY_CNN_AGENT), perception or ray_cnn(),
                               out, config, progress, log=typer.echo)
    best = result.history[result.best_iteration]
    typer.echo(f"best iteration {result.best_iteration} (eval mean {best['eval_mean_m']:.0f} m): {result.agent_path}, "
               f"{result.perception_path} ({result.wall_time_s / 60:.1f} min)")


def _oracle_config(mode: str, t: float, cut: float, smoothing: float,
                   soft_temperature: float = RayCastConfig.soft_temperature) -> OracleConfig:
    """The OracleConfig of evaluate-oracle's and plot-oracle's options, or one line and exit 2."""
    try:
        return replace(OracleConfig(), mode=mode, t=t, smoothing_sigma_px=smoothing,
                       rays=RayCastConfig(cut=cut, soft_temperature=soft_temperature))
    except ConfigError as err:
        flag = err.key.replace('smoothing_sigma_px', 'smoothing').replace('rays.', '').replace('_', '-')
        fail(f"--{flag}: {err.problem}")


MODE_HELP = "Reduce mode: threshold or weighted."
T_HELP = "The threshold mode's confidence t."
SMOOTHING_HELP = "Gaussian smoothing sigma in pixels (0: none)."


def evaluate_oracle_command(
    data: Path = typer.Option(Path("data/perception"), "--data", help="A dataset from `racing collect`."),
    split_name: str = typer.Option("test", "--split", help="train, dev or test.", callback=split),
    segmenter: Path = typer.Option(None, "--segmenter", help="Also score this segmenter's maps (a checkpoint or "
                                   "model folder; the true segmentation's one-hot, the upper bound, is always "
                                   "scored).", callback=perception_file),
    sonarnet: Path = typer.Option(None, "--sonarnet", help="The ray CNN beside it; by default the shipped one, where it was "
                                  "trained for the data's ray angles.",
                                  callback=perception_file),
    mode: str = typer.Option("threshold", "--mode", help=MODE_HELP),
    t: float = typer.Option(0.5, "--t", help=T_HELP, callback=finite),
    cut: float = typer.Option(0.5, "--cut", help="A pixel scoring at least this is drivable for the rays.",
                              callback=finite),
    smoothing: float = typer.Option(1.0, "--smoothing", help=SMOOTHING_HELP, callback=finite),
    soft_temperature: float = typer.Option(RayCastConfig.soft_temperature, "--soft-temperature",
                                           help="The soft cast's sigmoid width around the cut, for its rays "
                                           "beside the hard ones.", callback=finite),
    online_tracks: str = typer.Option("split:test", "--online-tracks", help="Tracks the out-of-view sources are "
                                      "driven on (the teacher on the true rays); '' to skip."),
    online_steps: int = typer.Option(300, "--online-steps", min=1, help="Steps driven per online track."),
    json_out: Path = typer.Option(None, "--json", help="Write the report as JSON.", callback=file_out),
    plot: Path = typer.Option(None, "--plot", help="Draw the threshold sweep and the ray error per angle (PNG).",
                              callback=file_out),
    seed_value: int = typer.Option(0, "--seed", help="Seed of the online drives.", callback=seed),
    threads: int = typer.Option(2, "--threads", min=1, help="Torch threads."),
) -> None:
    """The Oracle scored: drivable-area IoU of its maps in both reduce modes and a threshold sweep,
    and the rays measured on them, per angle, beside SonarNet's on the same frames; the rays out of
    the camera's view from each source (memory, head, parallel), driven; and the soft
    (differentiable) cast's rays against the hard ones."""
    config = _oracle_config(mode, t, cut, smoothing, soft_temperature)
    torch.set_num_threads(threads)
    with reported():
        tracks = parse_tracks(online_tracks) if online_tracks.strip() else []
        camera = SonarAgent.load(RAY_CNN_AGENT).env_config.camera  # the pixel pipeline's (and the data's)
        report = oracle_report(data, split_name, config, camera, sonarnet, segmenter, tracks,
                               online_steps, RAY_CNN_AGENT, seed_value)
    typer.echo(format_report(report))
    if json_out is not None:
        atomic_write_text(json_out, json.dumps(report, indent=1) + "\n")
        typer.echo(f"wrote {json_out}")
    if plot is not None:
        plot_oracle_report(report, plot)
        typer.echo(f"wrote {plot}")


def plot_oracle_command(
    data: Path = typer.Option(Path("data/perception"), "--data", help="A dataset from `racing collect`."),
    out: Path = typer.Option(..., "--out", help="The figure (PNG).", callback=file_out),
    split_name: str = typer.Option("test", "--split", help="train, dev or test.", callback=split),
    segmenter: Path = typer.Option(None, "--segmenter", help="A segmenter checkpoint or model folder; by default "
                                   "the true segmentation's one-hot (the upper bound).", callback=perception_file),
    index: int = typer.Option(None, "--index", min=0, help="The frame; by default one drawn with --seed."),
    seed_value: int = typer.Option(0, "--seed", help="Draws the frame (the same frame for every segmenter).",
                                   callback=seed),
    mode: str = typer.Option("threshold", "--mode", help="Reduce mode the rays are measured in."),
    t: float = typer.Option(0.5, "--t", help=T_HELP, callback=finite),
    cut: float = typer.Option(0.5, "--cut", help="A pixel scoring at least this is drivable.", callback=finite),
    smoothing: float = typer.Option(1.0, "--smoothing", help=SMOOTHING_HELP, callback=finite),
) -> None:
    """One stored frame through the Oracle: the frame, its true classes, the drivability map in both
    reduce modes and smoothed, and the map from above with the rays measured on it and the true rays."""
    config = _oracle_config(mode, t, cut, smoothing)
    with reported():
        loaded = load_split(data, split_name)
        model = load_segmenter(segmenter)[0] if segmenter is not None else None
    n = len(loaded)
    if index is not None and index >= n:
        fail(f"--index: {index} is past the {n:,} frames of the {split_name} split")
    k = index if index is not None else int(np.random.default_rng(seed_value).integers(n))
    camera = SonarAgent.load(RAY_CNN_AGENT).env_config.camera  # the pixel pipeline's (and the data's)
    maps, used = frame_maps(loaded, k, config, model)
    oracle_m, measured = frame_rays(loaded, camera, maps, used, config)
    plot_oracle_sample(loaded.frames[k][-1], loaded.segmentation[k], maps, used, loaded.ray_angles_deg, oracle_m,
                       measured, loaded.sonar[k] * 200.0, camera, out,
                       f"{loaded.track[k]} ({split_name}), frame {k}: "
                       + (f"segmenter {segmenter}" if segmenter is not None else "true segmentation as probabilities"))
    typer.echo(f"wrote {out}: frame {k} of {split_name}, {loaded.track[k]}")
