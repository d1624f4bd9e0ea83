"""The one training loop of the perception models; each model supplies its loss and its dev scores.

Read top to bottom: seed torch and the shuffling generator, load the splits (optionally a seeded
subset of train), then epochs of AdamW with a cosine learning rate over shuffled minibatches,
which the model's :class:`EpochTask` may mirror left–right with the same generator. After every
epoch the dev split is scored, the history written, and the best-on-dev weights saved; a NaN or
infinite loss stops the run with :class:`~racing.errors.TrainingDiverged`, naming the checkpoint kept.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Protocol, Sequence

import numpy as np
import torch
from tqdm import tqdm

from racing.atomic import atomic_write_text
from racing.configuration import non_negative, positive, require
from racing.errors import TrainingDiverged
from racing.perception.common import checkpoint
from racing.perception.common.dataset import DatasetError, PerceptionData, load_splits, random_subset, read_manifest
from racing.perception.common.encoder import count_parameters
from racing.perception.common.weighting import WEIGHTINGS, mean_steer_sensitivity, sample_weights


def check_training_fields(config) -> None:
    """The ranges of the fields every perception training config has (after ``check_fields``)."""
    require(config.weighting in WEIGHTINGS, "weighting",
            f"must be one of {', '.join(WEIGHTINGS)}, not {config.weighting!r}")
    positive(config, "epochs", "batch_size", "learning_rate", "torch_threads", "eval_batch_size", "max_range_m")
    non_negative(config, "max_train_frames", "weight_decay", "gradient_floor", "seed")


def seed_training(seed: int, threads: int) -> np.random.Generator:
    """Seed torch (the initial weights) and return the generator of the shuffles and mirrors."""
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    return np.random.default_rng(seed)


@dataclass(frozen=True)
class TrainingData:
    dirs: list[Path]
    manifests: list[dict]
    train: PerceptionData
    dev: PerceptionData
    test: PerceptionData | None  # None when the datasets hold no test shards
    train_available: int  # train frames before the subset


def load_training_data(data_dir: str | Path | Sequence[str | Path], max_train_frames: int,
                       seed: int) -> TrainingData:
    """One dataset or the aggregate of several (DAgger's rounds); train is a seeded random subset of
    ``max_train_frames`` (0: all), the same frames for every model of this seed."""
    dirs = [Path(data_dir)] if isinstance(data_dir, (str, Path)) else [Path(d) for d in data_dir]
    manifests = [read_manifest(d) for d in dirs]
    train, dev = load_splits(dirs, "train"), load_splits(dirs, "dev")
    available = len(train)
    train = random_subset(train, max_train_frames, seed)
    has_test = any(s["split"] == "test" for manifest in manifests for s in manifest["shards"])
    return TrainingData(dirs, manifests, train, dev, load_splits(dirs, "test") if has_test else None, available)


@dataclass(frozen=True)
class RayWeighting:
    """The ray loss's weighting of a dataset's samples (``racing.perception.common.weighting``)
    and the ray order of the mirror image (None: no mirroring)."""

    weighting: str
    angles_deg: tuple[float, ...]
    mean_steer_sensitivity: float | None  # ḡ of the train split, for the gradient weighting
    floor: float
    mirror: np.ndarray | None

    def weights(self, data: PerceptionData) -> np.ndarray:
        return sample_weights(self.weighting, self.angles_deg, data.action_grad, self.mean_steer_sensitivity,
                              self.floor)


def ray_weighting(config, data: TrainingData, mirror: bool) -> RayWeighting:
    """The weighting of ``config`` (its ``weighting`` and ``gradient_floor``) on the train split."""
    angles = data.train.ray_angles_deg
    try:
        g_bar = mean_steer_sensitivity(data.train.action_grad) if config.weighting == "gradient" else None
        return RayWeighting(config.weighting, tuple(angles), g_bar, config.gradient_floor,
                            mirror_index(angles) if mirror else None)
    except ValueError as err:
        raise DatasetError(f"{data.dirs[0]}: {err}") from None


def initial_model(architecture: str, config, init: str | Path | None) -> torch.nn.Module:
    """A model of ``config``: fresh (seeded) weights, or those of the checkpoint ``init``, whose
    model must be of ``config`` (the data's frames and rays)."""
    if init is None:
        return checkpoint.architecture(architecture).model(config)
    model, _ = checkpoint.load_perception(init, architecture)
    if model.config != config:
        raise DatasetError(f"--init {init}: {checkpoint.architecture(architecture).describes} of {model.config}, "
                           f"not the {config} this data needs")
    return model


def mirror_index(angles_deg) -> np.ndarray:
    """The ray order of the mirror image (angles must be symmetric about 0)."""
    angles = np.asarray(angles_deg)
    order = np.argsort(-angles)
    if not np.allclose(angles[order], -angles):
        raise ValueError(f"mirroring needs ray angles symmetric about 0, not {list(angles)}")
    return order


def draw_flips(rng: np.random.Generator, n: int) -> torch.Tensor:
    """Which of ``n`` samples to mirror left–right: each with probability 1/2."""
    return torch.from_numpy(rng.random(n) < 0.5)


def mirrored(flip: torch.Tensor, images: torch.Tensor) -> torch.Tensor:
    """Frames (N, C, H, W) or masks (N, H, W), flipped left–right where ``flip``."""
    return torch.where(flip.view(-1, *[1] * (images.dim() - 1)), images.flip(-1), images)


def mirrored_rays(flip: torch.Tensor, rays: torch.Tensor, order: np.ndarray) -> torch.Tensor:
    """Per-ray values (N, R), in the mirror image's ray order where ``flip``."""
    return torch.where(flip[:, None], rays[:, order], rays)


class EpochTask(Protocol):
    """What a model supplies to the loop."""

    def batch_loss(self, rows: np.ndarray, rng: np.random.Generator) -> torch.Tensor:
        """The training loss of the train rows ``rows`` (sorted), mirrored at random with ``rng``."""

    def score_dev(self) -> dict:
        """The dev scores; ``loss`` chooses the best epoch."""

    def history(self, score: dict) -> dict:
        """The history entry's fields of a dev score, beside the epoch and the losses."""

    def describe(self, score: dict) -> str:
        """The log line's words for a dev score."""

    def save(self, epoch: int, score: dict) -> None:
        """Write the checkpoint of the current weights, best so far on dev."""


@dataclass(frozen=True)
class TrainingResult:
    checkpoint: Path  # the best-on-dev weights
    best_epoch: int
    dev: dict  # its scores
    test: dict | None
    wall_time_s: float


class TrainingLoop:
    """Epochs of AdamW with a cosine learning rate to 0 over ``total_epochs``; the history and the best epoch."""

    def __init__(self, model: torch.nn.Module, config, n_train: int, total_epochs: int, out: Path,
                 rng: np.random.Generator, progress: bool, log: Callable[[str], None]) -> None:
        self.model, self.rng, self.progress, self.log = model, rng, progress, log
        self.n_train, self.batch_size, self.total_epochs = n_train, config.batch_size, total_epochs
        self.batches_per_epoch = math.ceil(n_train / config.batch_size)
        self.optimiser = torch.optim.AdamW(model.parameters(), lr=config.learning_rate,
                                           weight_decay=config.weight_decay)
        self.schedule = torch.optim.lr_scheduler.CosineAnnealingLR(self.optimiser,
                                                                   T_max=total_epochs * self.batches_per_epoch)
        self.out, self.checkpoint = out, out / "perception.safetensors"
        self.started = time.perf_counter()
        self.history: list[dict] = []
        self.best_loss, self.best_epoch, self.epoch = math.inf, 0, 0

    def kept(self) -> str:
        return f"{self.checkpoint} holds epoch {self.best_epoch}'s weights" if self.best_epoch else \
            "no checkpoint was written"

    def wall_time_s(self) -> float:
        return time.perf_counter() - self.started

    def run_epoch(self, task: EpochTask, candidate: bool = True, labels: dict | None = None) -> dict:
        """One pass over the train split, then the dev score; ``candidate``: this epoch's weights may
        be kept as the best; ``labels``: more fields of its history entry (a round)."""
        self.epoch += 1
        self.model.train()
        order = self.rng.permutation(self.n_train)
        total, seen = 0.0, 0
        bar = tqdm(range(self.batches_per_epoch), desc=f"epoch {self.epoch}/{self.total_epochs}", unit="batch",
                   disable=not self.progress, leave=False)
        for b in bar:
            rows = np.sort(order[b * self.batch_size:(b + 1) * self.batch_size])
            loss = task.batch_loss(rows, self.rng)
            if not torch.isfinite(loss):
                raise TrainingDiverged(f"the training loss became NaN or infinite in epoch {self.epoch}, "
                                       f"batch {b + 1}; {self.kept()}")
            self.optimiser.zero_grad(set_to_none=True)
            loss.backward()
            self.optimiser.step()
            self.schedule.step()
            total += float(loss.detach()) * len(rows)
            seen += len(rows)
            bar.set_postfix(loss=f"{total / seen:.5f}")
        bar.close()
        score = task.score_dev()
        entry = {"epoch": self.epoch, **(labels or {}), "train_loss": total / seen, "dev_loss": score["loss"],
                 **task.history(score), "wall_time_s": round(self.wall_time_s(), 1)}
        self.history.append(entry)
        if not math.isfinite(score["loss"]):
            raise TrainingDiverged(f"the dev loss became NaN or infinite after epoch {self.epoch}; {self.kept()}")
        improved = candidate and score["loss"] < self.best_loss
        if improved:
            self.best_loss, self.best_epoch = score["loss"], self.epoch
            task.save(self.epoch, score)
        self.log(f"epoch {self.epoch:>3}/{self.total_epochs}  train loss {entry['train_loss']:.5f}  "
                 f"dev loss {score['loss']:.5f}  {task.describe(score)}{'  (best)' if improved else ''}")
        atomic_write_text(self.out / "history.json", json.dumps(self.history, indent=1) + "\n")
        return score

    def write_metrics(self, dev: dict, test: dict | None) -> float:
        """``metrics.json`` of the best checkpoint's scores; the run's wall time."""
        wall = round(self.wall_time_s(), 1)
        metrics = {"best_epoch": self.best_epoch, "dev": dev, "test": test, "wall_time_s": wall,
                   "parameters": count_parameters(self.model)}
        atomic_write_text(self.out / "metrics.json", json.dumps(metrics, indent=1) + "\n")
        return wall
