"""Perception commands: ``collect``, ``train-perception``, ``evaluate-perception``, ``plot-weightings``
and ``bench-pixels``."""

from __future__ import annotations

import json
from dataclasses import replace
from functools import partial
from pathlib import Path

import numpy as np
import torch
import typer

from racing.agents.policy import SonarAgent
from racing.atomic import atomic_write_text
from racing.bench.pixels import report_pixels
from racing.cli.options import (AGENT_HELP, RAY_HELP, agent_file, dir_out, fail, file_out, finite,
                                interrupt_note, perception_file, ray, reported, seed, split)
from racing.coupling.drivers import DriverOptions, parse_weightings
from racing.perception.common.collect import CollectConfig
from racing.perception.common.collect import collect as run_collect
from racing.perception.common.dataset import load_split
from racing.perception.evaluate import evaluate_perception
from racing.perception.plots import plot_confusion, plot_segmentation_sample
from racing.perception.sonarnet.plots import plot_weightings
from racing.perception.segmentation.model import CLASSES
from racing.perception.segmentation.train import LearnedGroundConfig, SegmenterTrainConfig, train_segmenter
from racing.perception.segmentation.wasserstein import load_ground_matrix
from racing.perception.sonarnet.train import PerceptionTrainConfig, train_perception
from racing.shipped import RAY_CNN_AGENT
from racing.tracks.catalog import parse_tracks, tracks_in_split


def _track_list(spec: str | None, split_name: str) -> tuple[str, ...]:
    if spec is None:
        return tuple(sorted(t.name for t in tracks_in_split(split_name)))
    with reported():
        return tuple(parse_tracks(spec))


def collect(
    out: Path = typer.Option(Path("data/perception"), "--out", help="Dataset directory (resumed if it exists).",
                             callback=dir_out),
    agent: Path = typer.Option(None, "--agent", help=f"{AGENT_HELP}: the teacher, whose rays the CNN learns; by "
                               "default the ray CNNs' agent (uniform rays).", callback=agent_file),
    train_frames: int = typer.Option(30_000, "--train-frames", min=0, help="Frames from the train tracks."),
    dev_frames: int = typer.Option(3_000, "--dev-frames", min=0, help="Frames from the dev tracks."),
    test_frames: int = typer.Option(3_000, "--test-frames", min=0, help="Frames from the test tracks."),
    train_tracks: str = typer.Option(None, "--train-tracks", help="Train tracks (default: the train split)."),
    dev_tracks: str = typer.Option(None, "--dev-tracks", help="Dev tracks (default: the dev split)."),
    test_tracks: str = typer.Option(None, "--test-tracks", help="Test tracks (default: the test split)."),
    procedural_tracks: int = typer.Option(100, "--procedural-tracks", min=0,
                                          help="Also train frames from this many procedural tracks, split among "
                                               "the styles."),
    procedural_style: str = typer.Option("flowing+technical", "--procedural-style",
                                         help="Styles of the procedural tracks, joined by '+'."),
    shard_rows: int = typer.Option(1_000, "--shard-rows", min=1, help="Frames per shard file."),
    behaviour_perception: Path = typer.Option(None, "--behaviour-perception",
                                              help="DAgger: the teacher drives on this CNN's rays (a checkpoint or "
                                                   "model folder), so the frames come from the states the pixel "
                                                   "pipeline reaches.", callback=perception_file),
    seed_value: int = typer.Option(0, "--seed", help="Seed of every episode, perturbation and start pose.",
                                   callback=seed),
    workers: int = typer.Option(None, "--workers", min=1, help="Processes; the number of cores by default."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
    ray_address: str = typer.Option(None, "--ray", help=RAY_HELP, callback=ray),
) -> None:
    """Record stacked camera frames with the true sonar, masks and the agent's gradients (perturbed driving)."""
    agent_path = agent or RAY_CNN_AGENT
    with reported():
        teacher = SonarAgent.load(agent_path)
    try:
        config = CollectConfig(train_tracks=_track_list(train_tracks, "train"),
                               dev_tracks=_track_list(dev_tracks, "dev"), test_tracks=_track_list(test_tracks, "test"),
                               procedural_tracks=procedural_tracks, procedural_styles=tuple(procedural_style.split("+")),
                               train_frames=train_frames, dev_frames=dev_frames, test_frames=test_frames,
                               shard_rows=shard_rows, seed=seed_value,
                               behaviour_perception=None if behaviour_perception is None else str(behaviour_perception))
    except ValueError as err:
        fail(f"--procedural-style {procedural_style!r}: {err}")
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


def train_perception_command(
    data: list[Path] = typer.Option([Path("data/perception")], "--data",
                                    help="A dataset from `racing collect`; repeat it to train on several (DAgger)."),
    init: Path = typer.Option(None, "--init", help="Start from this CNN checkpoint's (or model folder's) weights "
                              "(a DAgger round).", callback=perception_file),
    out: Path = typer.Option(None, "--out", help="Output directory (default runs/perception-WEIGHTING).",
                             callback=dir_out),
    weighting: str = typer.Option("gradient", "--weighting", help="uniform, heuristic or gradient."),
    epochs: int = typer.Option(10, "--epochs", min=1, help="Passes over the training split."),
    batch_size: int = typer.Option(64, "--batch-size", min=1, help="Minibatch size."),
    learning_rate: float = typer.Option(1e-3, "--lr", min=0.0, help="Peak learning rate (cosine schedule).",
                                        callback=finite),
    seed_value: int = typer.Option(0, "--seed", help="Seed of the initial weights, shuffling and mirroring.",
                                   callback=seed),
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
    if task == "rays" and (loss is not None or ground_matrix is not None):
        fail("--loss and --ground-matrix are for --task segmentation or joint")
    loss = loss or "ce"
    try:
        if task == "rays":
            config = PerceptionTrainConfig(weighting=weighting, epochs=epochs, batch_size=batch_size,
                                           learning_rate=learning_rate, seed=seed_value, torch_threads=threads,
                                           max_train_frames=max_train_frames)
        else:
            config = SegmenterTrainConfig(task=task, loss=loss, weighting=weighting, epochs=epochs,
                                          batch_size=batch_size, learning_rate=learning_rate, seed=seed_value,
                                          torch_threads=threads, max_train_frames=max_train_frames,
                                          learned=replace(LearnedGroundConfig(), rounds=rounds, rl_steps=rl_steps))
    except ValueError as err:
        fail(f"{'--weighting/--lr/--epochs' if task == 'rays' else '--task/--loss/--weighting/--lr'}: {err}")
    if task != "rays" and loss == "wasserstein" and ground_matrix is None:
        fail("--loss wasserstein: give the ground matrix D with --ground-matrix FILE (.toml or .json)")
    if task != "rays" and loss == "ce" and ground_matrix is not None:
        fail("--ground-matrix: the ce loss has no ground matrix")
    with reported():
        ground = None if ground_matrix is None else load_ground_matrix(ground_matrix)
    out = dir_out(out or Path(f"runs/perception-{weighting}" if task == "rays" else f"runs/segmenter-{task}-{loss}"))
    checkpoint = out / "perception.safetensors"
    with reported(), interrupt_note(lambda: f"the best checkpoint so far is {checkpoint}" if checkpoint.is_file()
                                    else "no checkpoint was written"):
        if task == "rays":
            result = train_perception(data, out, config, progress, log=typer.echo, init=init)
        else:
            result = train_segmenter(data, out, config, ground if loss == "wasserstein" else None, progress,
                                     log=typer.echo, init=init, reference_ground=ground)
    final = result.test or result.dev
    scored = "test" if result.test else "dev"
    if task == "rays":
        typer.echo(f"best epoch {result.best_epoch}: {scored} |error| {final['mae_m']:.2f} m, rmse "
                   f"{final['rmse_m']:.2f} m; {result.checkpoint} ({result.wall_time_s / 60:.1f} min)")
        return
    rays = f", rays |error| {final['ray_mae_m']:.2f} m" if "ray_mae_m" in final else ""
    typer.echo(f"best epoch {result.best_epoch}: {scored} mIoU {final['miou']:.4f}, pixel accuracy "
               f"{final['pixel_accuracy']:.4f}, severe-error rate {final['severe_error_rate']:.5f}{rays}; "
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

