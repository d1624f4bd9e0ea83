"""``racing train-perception``: fit SonarNet to a collected dataset with a chosen loss weighting.

The loop is the perception models' one (``racing.perception.common.training``); here is the ray
loss: the weighted squared error of each ray, on minibatches mirrored left–right at random (the
frames flip and the rays reverse). The best-on-dev weights are written as
``perception.safetensors`` with the config; at the end they are scored on the test split, and
the figures are drawn.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from racing.configuration import check_fields, to_dict
from racing.perception.common.checkpoint import load_perception, save_perception
from racing.perception.common.dataset import PerceptionData
from racing.perception.common.encoder import count_parameters
from racing.perception.common.training import (RayWeighting, TrainingLoop, TrainingResult, check_training_fields,
                                               draw_flips, initial_model, load_training_data, mirrored, mirrored_rays,
                                               ray_weighting, seed_training)
from racing.perception.common.weighting import STEER
from racing.perception.sonarnet.plots import plot_loss_curves, plot_ray_errors, plot_sample
from racing.perception.sonarnet.model import ARCHITECTURE, SonarNet, SonarNetConfig


@dataclass(frozen=True)
class PerceptionTrainConfig:
    weighting: str = "gradient"  # uniform, heuristic or gradient (see racing.perception.common.weighting)
    epochs: int = 10
    batch_size: int = 64
    learning_rate: float = 1e-3  # peak; cosine-annealed to 0 over the run
    weight_decay: float = 1e-4
    gradient_floor: float = 0.1  # the gradient weighting's floor f
    mirror: bool = True  # random left–right mirroring (needs symmetric ray angles)
    max_train_frames: int = 0  # 0: every train frame; else a seeded random subset of this many
    seed: int = 0
    torch_threads: int = 2
    eval_batch_size: int = 256
    max_range_m: float = 200.0  # a normalised reading of 1 is this far
    model: SonarNetConfig = field(default_factory=SonarNetConfig)

    def __post_init__(self) -> None:
        check_fields(self)
        check_training_fields(self)


def predict(model: SonarNet, frames: np.ndarray, batch_size: int = 256) -> np.ndarray:
    """Predicted rays (N, R) for stacked frames (N, 3, 64, 64), in batches, without gradients."""
    model.eval()
    outputs = []
    with torch.no_grad():
        for start in range(0, len(frames), batch_size):
            outputs.append(model(torch.from_numpy(frames[start:start + batch_size])).numpy())
    return np.concatenate(outputs) if outputs else np.zeros((0, model.config.n_rays), dtype=np.float32)


def score(predicted: np.ndarray, data: PerceptionData, weights: np.ndarray, max_range_m: float) -> dict:
    """The weighted loss, plain MSE and the mean absolute error in metres, overall and per ray."""
    error = predicted - data.sonar
    per_ray_mae_m = np.abs(error).mean(axis=0) * max_range_m
    return {
        "loss": float((weights * error**2).mean()),
        "mse": float((error**2).mean()),
        "mae_m": float(np.abs(error).mean() * max_range_m),
        "rmse_m": float(math.sqrt((error**2).mean()) * max_range_m),
        "per_ray_mae_m": [round(float(v), 3) for v in per_ray_mae_m],
        "samples": len(data),
    }


class _RayEpochs:
    """SonarNet's part of the loop: the weighted ray loss, and the dev scores."""

    def __init__(self, model: SonarNet, train: PerceptionData, dev: PerceptionData, rays: RayWeighting,
                 config: PerceptionTrainConfig, checkpoint: Path, metadata: dict) -> None:
        self.model, self.train, self.dev, self.rays, self.config = model, train, dev, rays, config
        self.checkpoint, self.metadata = checkpoint, metadata
        self.train_weights, self.dev_weights = rays.weights(train), rays.weights(dev)

    def batch_loss(self, rows: np.ndarray, rng: np.random.Generator) -> torch.Tensor:
        frames = torch.from_numpy(self.train.frames[rows])
        target = torch.from_numpy(self.train.sonar[rows])
        weight = torch.from_numpy(self.train_weights[rows])
        if self.rays.mirror is not None:
            flip = draw_flips(rng, len(rows))
            frames = mirrored(flip, frames)
            order = self.rays.mirror
            target, weight = mirrored_rays(flip, target, order), mirrored_rays(flip, weight, order)
        return (weight * (self.model(frames) - target) ** 2).mean()

    def score_dev(self) -> dict:
        return score(predict(self.model, self.dev.frames, self.config.eval_batch_size), self.dev, self.dev_weights,
                     self.config.max_range_m)

    def history(self, score: dict) -> dict:
        return {"dev_mse": score["mse"], "dev_mae_m": score["mae_m"]}

    def describe(self, score: dict) -> str:
        return f"dev |error| {score['mae_m']:.2f} m"

    def save(self, epoch: int, score: dict) -> None:
        save_perception(self.checkpoint, self.model, {**self.metadata, "epoch": epoch, "dev": score})


def train_perception(data_dir: str | Path | Sequence[str | Path], out_dir: str | Path, config: PerceptionTrainConfig,
                     progress: bool = True, log=print, init: str | Path | None = None) -> TrainingResult:
    """Train on one dataset or the aggregate of several (DAgger's rounds), from fresh weights or
    from the checkpoint ``init``; the best-on-dev checkpoint goes to ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = seed_training(config.seed, config.torch_threads)
    data = load_training_data(data_dir, config.max_train_frames, config.seed)
    train, dev, test = data.train, data.dev, data.test
    angles = train.ray_angles_deg
    model_config = replace(config.model, n_rays=len(angles), n_frames=train.frames.shape[1],
                           image_px=train.frames.shape[2])
    rays = ray_weighting(config, data, config.mirror)
    model = initial_model(ARCHITECTURE, model_config, init)
    log(f"SonarNet {count_parameters(model):,} parameters; {len(train):,} train, {len(dev):,} dev"
        f"{f', {len(test):,} test' if test is not None else ''} samples; {config.weighting} weighting")
    metadata = {"train": to_dict(config), "weighting": config.weighting, "ray_angles_deg": list(angles),
                "mean_steer_sensitivity": rays.mean_steer_sensitivity, "init": None if init is None else str(init),
                "dataset": {"path": [str(d) for d in data.dirs], "teacher": data.manifests[0].get("teacher"),
                            "behaviour_perception": [m["config"].get("behaviour_perception") for m in data.manifests],
                            "train": len(train), "dev": len(dev)}}
    loop = TrainingLoop(model, config, len(train), config.epochs, out, rng, progress, log)
    task = _RayEpochs(model, train, dev, rays, config, loop.checkpoint, metadata)
    for _ in range(config.epochs):
        loop.run_epoch(task)

    # the best checkpoint, scored on test, and the figures
    model, _ = load_perception(loop.checkpoint)
    task.model = model
    dev_score = task.score_dev()
    test_score = None
    evaluated = dev
    if test is not None:
        test_score = score(predict(model, test.frames, config.eval_batch_size), test, rays.weights(test),
                           config.max_range_m)
        evaluated = test
    save_perception(loop.checkpoint, model, {**metadata, "epoch": loop.best_epoch, "dev": dev_score,
                                             "test": test_score, "wall_time_s": round(loop.wall_time_s(), 1)})
    plot_loss_curves(loop.history, out / "loss_curves.png", config.weighting)
    final = test_score or dev_score
    plot_ray_errors(angles, {config.weighting: final["per_ray_mae_m"]}, out / "ray_error.png",
                    f"per-ray {evaluated.split} error ({config.weighting} weighting)")
    sample = int(np.random.default_rng(config.seed).integers(len(evaluated)))
    predicted = predict(model, evaluated.frames[sample:sample + 1])[0]
    plot_sample(evaluated.frames[sample], evaluated.sonar[sample], predicted,
                float(evaluated.teacher_action[sample, STEER]), angles, out / "sample.png", config.max_range_m,
                f"{evaluated.track[sample]} ({evaluated.split}), sample {sample}")
    wall = loop.write_metrics(dev_score, test_score)
    return TrainingResult(loop.checkpoint, loop.best_epoch, dev_score, test_score, wall)
