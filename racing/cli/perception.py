"""Perception commands: ``collect``, ``train-perception``, ``evaluate-perception``, ``plot-weightings``
and ``bench-pixels``."""

from __future__ import annotations

import json
from functools import partial
from pathlib import Path

import numpy as np
import torch
import typer

from racing.agents.policy import SonarAgent
from racing.atomic import atomic_write_text
from racing.bench.pixels import report_pixels
from racing.cli.options import (AGENT_HELP, RAY_HELP, agent_file, dir_out, fail, file_out, given, interrupt_note,
                                perception_file, ray, reported, seed, split)
from racing.coupling.drivers import DriverOptions, parse_weightings
from racing.perception.common.collect import CollectConfig
from racing.perception.common.collect import collect as run_collect
from racing.perception.common.dataset import load_split
from racing.perception.evaluate import evaluate_perception
from racing.perception.recipes import training_config
from racing.perception.plots import plot_confusion, plot_segmentation_sample
from racing.perception.sonarnet.plots import plot_weightings
from racing.perception.segmentation.model import CLASSES
from racing.perception.segmentation.train import LearnedGroundConfig, SegmenterTrainConfig, train_segmenter
from racing.perception.segmentation.wasserstein import load_ground_matrix
from racing.perception.sonarnet.train import PerceptionTrainConfig, train_perception
from racing.shipped import RAY_CNN_AGENT
from racing.tracks.catalog import parse_tracks


COLLECT_OPTIONS = {"train_frames": "--train-frames", "dev_frames": "--dev-frames", "test_frames": "--test-frames",
                   "train_tracks": "--train-tracks", "dev_tracks": "--dev-tracks", "test_tracks": "--test-tracks",
                   "procedural_tracks": "--procedural-tracks", "procedural_styles": "--procedural-style",
                   "shard_rows": "--shard-rows", "behaviour_perception": "--behaviour-perception", "seed": "--seed"}
"""collect's options that set a CollectConfig key: key path → option."""
RECIPE_HELP = "A recipe: a TOML file of {} keys (see pipelines/); the options given beside it override its keys."


def _track_list(spec: str | None) -> tuple[str, ...] | None:
    if spec is None:
        return None
    with reported():
        return tuple(parse_tracks(spec))


def collect(
    recipe: Path = typer.Option(None, "--config", help=RECIPE_HELP.format("CollectConfig")),
    out: Path = typer.Option(Path("data/perception"), "--out", help="Dataset directory (resumed if it exists).",
                             callback=dir_out),
    agent: Path = typer.Option(None, "--agent", help=f"{AGENT_HELP}: the teacher, whose rays the CNN learns; by "
                               "default the ray CNNs' agent (uniform rays).", callback=agent_file),
    train_frames: int = typer.Option(None, "--train-frames",
                                     help=f"Frames from the train tracks (default {CollectConfig.train_frames:,})."),
    dev_frames: int = typer.Option(None, "--dev-frames",
                                   help=f"Frames from the dev tracks (default {CollectConfig.dev_frames:,})."),
    test_frames: int = typer.Option(None, "--test-frames",
                                    help=f"Frames from the test tracks (default {CollectConfig.test_frames:,})."),
    train_tracks: str = typer.Option(None, "--train-tracks", help="Train tracks (default: the train split)."),
    dev_tracks: str = typer.Option(None, "--dev-tracks", help="Dev tracks (default: the dev split)."),
    test_tracks: str = typer.Option(None, "--test-tracks", help="Test tracks (default: the test split)."),
    procedural_tracks: int = typer.Option(None, "--procedural-tracks",
                                          help="Also train frames from this many procedural tracks, split among "
                                               f"the styles (default {CollectConfig.procedural_tracks})."),
    procedural_style: str = typer.Option(None, "--procedural-style",
                                         help="Styles of the procedural tracks, joined by '+' (default "
                                              f"{'+'.join(CollectConfig.procedural_styles)})."),
    shard_rows: int = typer.Option(None, "--shard-rows",
                                   help=f"Frames per shard file (default {CollectConfig.shard_rows:,})."),
    behaviour_perception: Path = typer.Option(None, "--behaviour-perception",
                                              help="DAgger: the teacher drives on this CNN's rays (a checkpoint or "
                                                   "model folder), so the frames come from the states the pixel "
                                                   "pipeline reaches.", callback=perception_file),
    seed_value: int = typer.Option(None, "--seed", help="Seed of every episode, perturbation and start pose "
                                   f"(default {CollectConfig.seed})."),
    workers: int = typer.Option(None, "--workers", min=1, help="Processes; the number of cores by default."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
    ray_address: str = typer.Option(None, "--ray", help=RAY_HELP, callback=ray),
) -> None:
    """Record stacked camera frames with the true sonar, masks and the agent's gradients (perturbed driving)."""
    overrides = {"train_frames": train_frames, "dev_frames": dev_frames, "test_frames": test_frames,
                 "train_tracks": _track_list(train_tracks), "dev_tracks": _track_list(dev_tracks),
                 "test_tracks": _track_list(test_tracks), "procedural_tracks": procedural_tracks,
                 "procedural_styles": None if procedural_style is None else tuple(procedural_style.split("+")),
                 "shard_rows": shard_rows, "seed": seed_value,
                 "behaviour_perception": None if behaviour_perception is None else str(behaviour_perception)}
    agent_path = agent or RAY_CNN_AGENT
    with reported(options=given(overrides, COLLECT_OPTIONS)):
        config = CollectConfig.from_toml(recipe, overrides)
    with reported():
        teacher = SonarAgent.load(agent_path)
    info = {"path": str(agent_path), "num_timesteps": teacher.metadata.get("num_timesteps"),
            "seed": teacher.metadata.get("seed")}
    with reported(), interrupt_note(lambda: f"the shards finished so far are in {out}; the same command resumes"):
        manifest = run_collect(partial(SonarAgent.load, agent_path), config, out, info, workers, progress,
                               ray_address)
    counts = {s: sum(shard["rows"] for shard in manifest["shards"] if shard["split"] == s)
              for s in ("train", "dev", "test")}
    typer.echo(f"{out}: " + ", ".join(f"{n:,} {s}" for s, n in counts.items()) +
               f" frames in {len(manifest['shards'])} shards")


def plot_weightings_command(
    data: Path = typer.Option(Path("data/perception"), "--data", help="A dataset from `racing collect`."),
    out: Path = typer.Option(Path("weightings.png"), "--out", help="PNG to write.", callback=file_out),
    split_name: str = typer.Option("train", "--split", help="Whose gradients to draw."),
) -> None:
    """Draw the uniform, heuristic and gradient loss weightings over the ray angles (the paper's Fig. 4)."""
    with reported(ValueError):
        dataset = load_split(data, split_name)
        plot_weightings(dataset.ray_angles_deg, dataset.action_grad, out)
    typer.echo(f"wrote {out}")


TRAINING_OPTIONS = {"task": "--task", "weighting": "--weighting", "epochs": "--epochs", "batch_size": "--batch-size",
                    "learning_rate": "--lr", "seed": "--seed", "torch_threads": "--threads",
                    "max_train_frames": "--max-train-frames"}
"""train-perception's options that set a key of either training config: key path → option."""
SEGMENTER_OPTIONS = {"loss": "--loss", "learned.rounds": "--rounds", "learned.rl_steps": "--rl-steps"}
"""Those that set a SegmenterTrainConfig key alone."""


def train_perception_command(
    recipe: Path = typer.Option(None, "--config", help=RECIPE_HELP.format("[sonarnet] or [segnet]")),
    data: list[Path] = typer.Option([Path("data/perception")], "--data",
                                    help="A dataset from `racing collect`; repeat it to train on several (DAgger)."),
    init: Path = typer.Option(None, "--init", help="Start from this CNN checkpoint's (or model folder's) weights "
                              "(a DAgger round).", callback=perception_file),
    out: Path = typer.Option(None, "--out", help="Output directory (default runs/perception-WEIGHTING, or "
                             "runs/segmenter-TASK-LOSS).", callback=dir_out),
    weighting: str = typer.Option(None, "--weighting", help="uniform, heuristic or gradient (default "
                                  f"{PerceptionTrainConfig.weighting})."),
    epochs: int = typer.Option(None, "--epochs",
                               help=f"Passes over the training split (default {PerceptionTrainConfig.epochs})."),
    batch_size: int = typer.Option(None, "--batch-size",
                                   help=f"Minibatch size (default {PerceptionTrainConfig.batch_size})."),
    learning_rate: float = typer.Option(None, "--lr", help="Peak learning rate, cosine schedule (default "
                                        f"{PerceptionTrainConfig.learning_rate:g})."),
    seed_value: int = typer.Option(None, "--seed", help="Seed of the initial weights, shuffling and mirroring "
                                   f"(default {PerceptionTrainConfig.seed})."),
    threads: int = typer.Option(None, "--threads",
                                help=f"Torch threads (default {PerceptionTrainConfig.torch_threads})."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
    task: str = typer.Option(None, "--task", help="rays (SonarNet), segmentation (SegNet masks), joint "
                             "(masks and rays, shared trunk) or oracle-rays (masks, and the soft Oracle's rays on "
                             "them); default rays, or the recipe's table."),
    loss: str = typer.Option(None, "--loss", help="segmentation/joint: ce, wasserstein (hand-set D, --ground-matrix) "
                             "or wasserstein-learned (D learned with an actor-critic); default "
                             f"{SegmenterTrainConfig.loss}."),
    ground_matrix: Path = typer.Option(None, "--ground-matrix", help="wasserstein: the ground matrix D (.toml or "
                                       ".json); wasserstein-learned: the hand-set D to draw the learned one beside."),
    max_train_frames: int = typer.Option(None, "--max-train-frames",
                                         help="A seeded random subset of the train split (default "
                                              f"{PerceptionTrainConfig.max_train_frames}: all)."),
    rounds: int = typer.Option(None, "--rounds", help="wasserstein-learned: rounds of D update, actor-critic "
                               f"and --epochs segmenter epochs (default {LearnedGroundConfig.rounds})."),
    rl_steps: int = typer.Option(None, "--rl-steps", help="wasserstein-learned: actor-critic env steps a round "
                                 f"(default {LearnedGroundConfig.rl_steps:,})."),
) -> None:
    """Train the SonarNet CNN (3 frames → 19 rays), or with --task a SegNet segmenter; keeps the
    best-on-dev checkpoint and draws the figures."""
    overrides = {"weighting": weighting, "epochs": epochs, "batch_size": batch_size, "learning_rate": learning_rate,
                 "seed": seed_value, "torch_threads": threads, "max_train_frames": max_train_frames}
    segmenter_overrides = {"loss": loss, "learned.rounds": rounds, "learned.rl_steps": rl_steps}
    options = given({"task": task, **overrides, **segmenter_overrides}, {**TRAINING_OPTIONS, **SEGMENTER_OPTIONS})
    with reported(options=options):
        config = training_config(recipe, task, overrides)
        rays = isinstance(config, PerceptionTrainConfig)
        if not rays:  # then the segmenter's own keys, which a ray CNN's config has not
            config = training_config(recipe, task, {**overrides, **segmenter_overrides})
    segmenter_only = [option for key, option in options.items() if key in SEGMENTER_OPTIONS]
    segmenter_only += ["--ground-matrix"] if ground_matrix is not None else []
    if rays and segmenter_only:
        fail(f"{', '.join(segmenter_only)}: for segmenters only (--task segmentation, joint or oracle-rays, or a [segnet] recipe)")
    if not rays and ground_matrix is None and config.loss == "wasserstein":
        loss_input = "--loss" if loss is not None else f"{recipe}: segnet.loss"
        fail(f"{loss_input} wasserstein: give the ground matrix D with --ground-matrix FILE (.toml or .json)")
    if not rays and ground_matrix is not None and config.loss == "ce":
        fail("--ground-matrix: the ce loss has no ground matrix")
    with reported():
        ground = None if ground_matrix is None else load_ground_matrix(ground_matrix)
    out = dir_out(out or Path(f"runs/perception-{config.weighting}" if rays
                              else f"runs/segmenter-{config.task}-{config.loss}"))
    checkpoint = out / "perception.safetensors"
    with reported(), interrupt_note(lambda: f"the best checkpoint so far is {checkpoint}" if checkpoint.is_file()
                                    else "no checkpoint was written"):
        if rays:
            result = train_perception(data, out, config, progress, log=typer.echo, init=init)
        else:
            result = train_segmenter(data, out, config, ground if config.loss == "wasserstein" else None, progress,
                                     log=typer.echo, init=init, reference_ground=ground)
    final = result.test or result.dev
    scored = "test" if result.test else "dev"
    if rays:
        typer.echo(f"best epoch {result.best_epoch}: {scored} |error| {final['mae_m']:.2f} m, rmse "
                   f"{final['rmse_m']:.2f} m; {result.checkpoint} ({result.wall_time_s / 60:.1f} min)")
        return
    rays_error = f", rays |error| {final['ray_mae_m']:.2f} m" if "ray_mae_m" in final else ""
    typer.echo(f"best epoch {result.best_epoch}: {scored} mIoU {final['miou']:.4f}, pixel accuracy "
               f"{final['pixel_accuracy']:.4f}, severe-error rate {final['severe_error_rate']:.5f}{rays_error}; "
               f"{result.checkpoint} ({result.wall_time_s / 60:.1f} min)")


def _score(value) -> str:
    return f"{value:.4f}" if value is not None else "-"


def evaluate_perception_command(
    perception: Path = typer.Option(..., "--perception", help="A perception checkpoint (segmenter or ray CNN) or "
                                    "its model folder.", callback=perception_file),
    data: list[Path] = typer.Option([Path("data/perception")], "--data", help="A dataset from `racing collect`; "
                                    "repeat it to score on several."),
    split_name: str = typer.Option("test", "--split", help="train, dev or test.", callback=split),
    json_out: Path = typer.Option(None, "--json", help="Write the scores as JSON here.", callback=file_out),
    plot: Path = typer.Option(None, "--plot", help="Segmenters: draw the confusion matrix here (PNG).",
                              callback=file_out),
    sample: Path = typer.Option(None, "--sample", help="Segmenters: draw a frame, its true and predicted mask "
                                "and the error map here (PNG).", callback=file_out),
    seed_value: int = typer.Option(0, "--seed", help="Picks the sample frame (the same frame for every model).",
                                   callback=seed),
    threads: int = typer.Option(2, "--threads", min=1, help="Torch threads."),
) -> None:
    """Score a perception checkpoint on stored frames: per-class IoU, recall and precision, mIoU,
    pixel accuracy, confusion matrix, severe-error rate (grass/barrier read as road/marking/kerb),
    and the ray error in metres where rays are predicted."""
    torch.set_num_threads(threads)
    with reported():
        evaluation = evaluate_perception(perception, data, split_name)
    report = evaluation.report
    if (plot or sample) and evaluation.masks is None:
        fail(f"--plot/--sample: {perception} is a ray CNN; it predicts no masks")
    n = len(evaluation.data)
    typer.echo(f"{perception} on {', '.join(map(str, data))} ({split_name}, {n:,} frames)")
    if "miou" in report:
        typer.echo(f"{'class':>8} {'IoU':>7} {'recall':>7} {'precision':>9}")
        for name in CLASSES:
            c = report["classes"][name]
            typer.echo(f"{name:>8} {_score(c['iou']):>7} {_score(c['recall']):>7} {_score(c['precision']):>9}")
        severe = report["severe_error_rate"]
        typer.echo(f"mIoU {_score(report['miou'])}, pixel accuracy {_score(report['pixel_accuracy'])}, "
                   f"severe-error rate {severe if severe is not None else '-'}")
    if "ray_mae_m" in report:
        typer.echo(f"ray mean absolute error {report['ray_mae_m']:.3f} m")
    if json_out is not None:
        atomic_write_text(json_out, json.dumps(report, indent=1) + "\n")
        typer.echo(f"wrote {json_out}")
    if plot is not None:
        plot_confusion(np.asarray(report["confusion"]), CLASSES, plot,
                       f"{perception.parent.name} ({split_name}, {n:,} frames)")
        typer.echo(f"wrote {plot}")
    if sample is not None:
        k = int(np.random.default_rng(seed_value).integers(n))
        d = evaluation.data
        plot_segmentation_sample(d.frames[k], d.segmentation[k], evaluation.masks[k], sample,
                                 f"{perception.parent.name}: {d.track[k]} ({split_name}), frame {k}")
        typer.echo(f"wrote {sample}")


def bench_pixels(
    agent: Path = typer.Option(None, "--agent", help=f"{AGENT_HELP} for every pipeline, instead of each one's "
                               "default.", callback=agent_file),
    perception: Path = typer.Option(None, "--perception", help="pixels: a segmenter checkpoint or model folder "
                                    "instead of the shipped one.", callback=perception_file),
    weighting: str = typer.Option(None, "--weighting", help="ray-cnn: the shipped ray CNN of this loss weighting "
                                  "(gradient by default)."),
    steps: int = typer.Option(3_000, "--steps", min=100, help="Pixel-pipeline env steps (resets included)."),
    repeats: int = typer.Option(200, "--repeats", min=3, help="Timed forward passes per batch size (median)."),
    track: str = typer.Option("meadow", "--track", help="Track to drive."),
    json_out: Path = typer.Option(None, "--json", help="Also time every module of the ray-cnn and pixels paths "
                                  "(each in a fresh process, for its own peak memory) and the oracle-truth "
                                  "pipeline; write it all as JSON.", callback=file_out),
) -> None:
    """The ray CNN's and the segmenter's inference ms per frame (batch 1 and 64) and peak memory, and
    the ray-cnn and pixels drivers' env steps/s, on one core."""
    with reported():
        options = DriverOptions(agent=agent, perception=perception, weightings=parse_weightings(weighting))
        report_pixels(options, track, steps, repeats, json_out, log=typer.echo)

