"""``racing train-perception``: fit SonarNet to a collected dataset with a chosen loss weighting.

Read top to bottom: load the splits, weight the rays, then epochs of Adam with a cosine
learning rate over shuffled minibatches (mirrored left–right at random: the frames flip and
the rays reverse). After every epoch the dev split is scored, and the best-on-dev weights
are written as ``perception.safetensors`` with the config. At the end the best weights are
scored on the test split, and the figures are drawn.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from tqdm import tqdm

from racing.atomic import atomic_write_text
from racing.perception.common.checkpoint import load_perception, save_perception
from racing.perception.common.dataset import DatasetError, PerceptionData, load_splits, random_subset, read_manifest
from racing.perception.common.encoder import count_parameters
from racing.perception.sonarnet.model import SonarNet, SonarNetConfig
from racing.perception.plots import plot_loss_curves, plot_ray_errors, plot_sample
from racing.perception.common.weighting import WEIGHTINGS, STEER, mean_steer_sensitivity, sample_weights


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
        if self.weighting not in WEIGHTINGS:
            raise ValueError(f"weighting must be one of {', '.join(WEIGHTINGS)}, not {self.weighting!r}")
        if self.epochs < 1 or self.batch_size < 1 or self.max_train_frames < 0:
            raise ValueError("epochs and batch_size must be at least 1, max_train_frames at least 0")
        if not (math.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise ValueError(f"learning_rate must be a finite number > 0, not {self.learning_rate}")
        for name in ("weight_decay", "gradient_floor"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, not {getattr(self, name)}")

    def to_dict(self) -> dict:
        return asdict(self)


class TrainingDiverged(RuntimeError):
    """The loss became NaN or infinite: training stopped; the best checkpoint so far is kept."""


@dataclass(frozen=True)
class PerceptionResult:
    checkpoint: Path
    best_epoch: int
    dev: dict
    test: dict | None
    wall_time_s: float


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


def _mirror_index(angles_deg) -> np.ndarray:
    angles = np.asarray(angles_deg)
    order = np.argsort(-angles)
    if not np.allclose(angles[order], -angles):
        raise ValueError(f"mirroring needs ray angles symmetric about 0, not {list(angles)}")
    return order


def _kept(checkpoint: Path, best_epoch: int) -> str:
    return f"{checkpoint} holds epoch {best_epoch}'s weights" if best_epoch else "no checkpoint was written"


def train_perception(data_dir: str | Path | Sequence[str | Path], out_dir: str | Path, config: PerceptionTrainConfig,
                     progress: bool = True, log=print, init: str | Path | None = None) -> PerceptionResult:
    """Train on one dataset or the aggregate of several (DAgger's rounds), from fresh weights or
    from the checkpoint ``init``; the best-on-dev checkpoint goes to ``out_dir``."""
    data_dirs = [Path(data_dir)] if isinstance(data_dir, (str, Path)) else [Path(d) for d in data_dir]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    torch.set_num_threads(config.torch_threads)
    torch.manual_seed(config.seed)
    shuffle = np.random.default_rng(config.seed)

    # data and weights
    manifests = [read_manifest(d) for d in data_dirs]
    train, dev = load_splits(data_dirs, "train"), load_splits(data_dirs, "dev")
    train = random_subset(train, config.max_train_frames, config.seed)  # the same frames a segmenter of this seed sees
    has_test = any(s["split"] == "test" for manifest in manifests for s in manifest["shards"])
    test = load_splits(data_dirs, "test") if has_test else None
    angles = train.ray_angles_deg
    model_config = replace(config.model, n_rays=len(angles), n_frames=train.frames.shape[1],
                           image_px=train.frames.shape[2])

    def weights_of(data: PerceptionData) -> np.ndarray:
        return sample_weights(config.weighting, angles, data.action_grad, g_bar, config.gradient_floor)

    try:
        g_bar = mean_steer_sensitivity(train.action_grad) if config.weighting == "gradient" else None
        train_weights, dev_weights = weights_of(train), weights_of(dev)
        mirror = _mirror_index(angles) if config.mirror else None
    except ValueError as err:
        raise DatasetError(f"{data_dirs[0]}: {err}") from None

    # model and optimiser
    if init is None:
        model = SonarNet(model_config)
    else:
        model, _ = load_perception(init)
        if model.config != model_config:
            raise DatasetError(f"--init {init}: a CNN of {model.config}, not the {model_config} this data needs")
    optimiser = torch.optim.AdamW(model.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)
    batches_per_epoch = math.ceil(len(train) / config.batch_size)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, T_max=config.epochs * batches_per_epoch)
    log(f"SonarNet {count_parameters(model):,} parameters; {len(train):,} train, {len(dev):,} dev"
        f"{f', {len(test):,} test' if test is not None else ''} samples; {config.weighting} weighting")
    metadata = {"train": config.to_dict(), "weighting": config.weighting, "ray_angles_deg": list(angles),
                "mean_steer_sensitivity": g_bar, "init": None if init is None else str(init),
                "dataset": {"path": [str(d) for d in data_dirs], "teacher": manifests[0].get("teacher"),
                            "behaviour_perception": [m["config"].get("behaviour_perception") for m in manifests],
                            "train": len(train), "dev": len(dev)}}
    checkpoint = out / "perception.safetensors"
    history: list[dict] = []
    best = (math.inf, 0)
    for epoch in range(1, config.epochs + 1):
        model.train()
        order = shuffle.permutation(len(train))
        total, seen = 0.0, 0
        bar = tqdm(range(batches_per_epoch), desc=f"epoch {epoch}/{config.epochs}", unit="batch",
                   disable=not progress, leave=False)
        for b in bar:
            rows = np.sort(order[b * config.batch_size:(b + 1) * config.batch_size])
            frames = torch.from_numpy(train.frames[rows])
            target = torch.from_numpy(train.sonar[rows])
            weight = torch.from_numpy(train_weights[rows])
            if mirror is not None:
                flip = torch.from_numpy(shuffle.random(len(rows)) < 0.5)
                frames = torch.where(flip[:, None, None, None], frames.flip(-1), frames)
                target = torch.where(flip[:, None], target[:, mirror], target)
                weight = torch.where(flip[:, None], weight[:, mirror], weight)
            loss = (weight * (model(frames) - target) ** 2).mean()
            if not torch.isfinite(loss):
                raise TrainingDiverged(f"the training loss became NaN or infinite in epoch {epoch}, batch {b + 1}; "
                                       f"{_kept(checkpoint, best[1])}")
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            schedule.step()
            total += float(loss.detach()) * len(rows)
            seen += len(rows)
            bar.set_postfix(loss=f"{total / seen:.5f}")
        bar.close()
        dev_score = score(predict(model, dev.frames, config.eval_batch_size), dev, dev_weights, config.max_range_m)
        entry = {"epoch": epoch, "train_loss": total / seen, "dev_loss": dev_score["loss"], "dev_mse": dev_score["mse"],
                 "dev_mae_m": dev_score["mae_m"], "wall_time_s": round(time.perf_counter() - started, 1)}
        history.append(entry)
        if not math.isfinite(dev_score["loss"]):
            raise TrainingDiverged(f"the dev loss became NaN or infinite after epoch {epoch}; "
                                   f"{_kept(checkpoint, best[1])}")
        improved = dev_score["loss"] < best[0]
        if improved:
            best = (dev_score["loss"], epoch)
            save_perception(checkpoint, model, {**metadata, "epoch": epoch, "dev": dev_score})
        log(f"epoch {epoch:>3}/{config.epochs}  train loss {entry['train_loss']:.5f}  dev loss {dev_score['loss']:.5f}  "
            f"dev |error| {dev_score['mae_m']:.2f} m{'  (best)' if improved else ''}")
        atomic_write_text(out / "history.json", json.dumps(history, indent=1) + "\n")

    # the best checkpoint, scored on test, and the figures
    model, _ = load_perception(checkpoint)
    dev_score = score(predict(model, dev.frames, config.eval_batch_size), dev, dev_weights, config.max_range_m)
    test_score = None
    evaluated = dev
    if test is not None:
        test_score = score(predict(model, test.frames, config.eval_batch_size), test, weights_of(test),
                           config.max_range_m)
        evaluated = test
    wall = time.perf_counter() - started
    save_perception(checkpoint, model, {**metadata, "epoch": best[1], "dev": dev_score, "test": test_score,
                                        "wall_time_s": round(wall, 1)})
    plot_loss_curves(history, out / "loss_curves.png", config.weighting)
    final = test_score or dev_score
    plot_ray_errors(angles, {config.weighting: final["per_ray_mae_m"]}, out / "ray_error.png",
                    f"per-ray {evaluated.split} error ({config.weighting} weighting)")
    sample = int(np.random.default_rng(config.seed).integers(len(evaluated)))
    predicted = predict(model, evaluated.frames[sample:sample + 1])[0]
    plot_sample(evaluated.frames[sample], evaluated.sonar[sample], predicted,
                float(evaluated.teacher_action[sample, STEER]), angles, out / "sample.png", config.max_range_m,
                f"{evaluated.track[sample]} ({evaluated.split}), sample {sample}")
    metrics = {"best_epoch": best[1], "dev": dev_score, "test": test_score, "wall_time_s": round(wall, 1),
               "parameters": count_parameters(model)}
    atomic_write_text(out / "metrics.json", json.dumps(metrics, indent=1) + "\n")
    return PerceptionResult(checkpoint, best[1], dev_score, test_score, wall)
