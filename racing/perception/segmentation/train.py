"""``racing train-perception --task segmentation|joint|oracle-rays``: fit SegNet to the collected masks.

The loop is the perception models' one (``racing.perception.common.training``); here are the
segmenter's loss, on minibatches mirrored left–right at random (frames and masks flip, rays
reverse), and its dev scores (loss, mIoU, severe-error rate, ray error). The best-on-dev weights
by the training loss are written as ``perception.safetensors``, then scored on test, and the
figures drawn.

Losses: ``ce`` (cross-entropy per pixel); ``wasserstein`` (the closed-form expected ground
distance under a hand-set D, ``racing.perception.segmentation.wasserstein``), which the paper fine-tunes
from a CE model (``init``); ``wasserstein-learned``: rounds of (B) D from the segmenter's class
feature distances, then (A) an actor-critic driver on the segmenter's bottleneck
(``racing.perception.segmentation.ground_learning``) and segmenter epochs under that D. In the joint task a
SonarNet ray head shares the trunk and adds ``ray_weight`` × its weighted L2 loss. In the
oracle-rays task the rays are the soft Oracle's instead (:mod:`racing.perception.oracle.soft`: the
segmenter's probabilities → weighted reduce → soft ray cast), the rays the shipped pixel pipeline
measures, so the weighted L2 of them trains the segmenter itself (:class:`OracleRayLoss`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, NamedTuple, Sequence

import numpy as np
import torch
import torch.nn.functional as F

from racing.atomic import atomic_write_text
from racing.configuration import ConfigError, check_fields, non_negative, positive, require, to_dict
from racing.perception.common.checkpoint import save_perception
from racing.perception.common.dataset import DatasetError, PerceptionData
from racing.perception.common.encoder import count_parameters
from racing.perception.common.training import (RayWeighting, TrainingLoop, TrainingResult, check_training_fields,
                                               draw_flips, initial_model, load_training_data, mirrored, mirrored_rays,
                                               ray_weighting, seed_training)
from racing.perception.oracle.rays import OracleConfig, truth_maps
from racing.perception.oracle.scores import one_hot
from racing.perception.oracle.soft import soft_caster, soft_rays
from racing.perception.segmentation.metrics import confusion_matrix, segmentation_scores
from racing.perception.segmentation.model import (ARCHITECTURE, CLASSES, SegNet, SegNetConfig, load_segmenter,
                                                  predict_segmentation)
from racing.perception.segmentation.wasserstein import (ClassCentres, GroundMatrix, feature_distances, kappa_schedule,
                                                        normalised_activations, uniform_ground_matrix, update_ground,
                                                        wasserstein_loss)
from racing.sim.sensors import CameraConfig

TASKS = ("segmentation", "joint", "oracle-rays")
RAY_TASKS = ("joint", "oracle-rays")  # the tasks with a ray loss: ``weighting``, ``gradient_floor``, ``ray_weight``
LOSSES = ("ce", "wasserstein", "wasserstein-learned")


@dataclass(frozen=True)
class LearnedGroundConfig:
    """§3.2's alternation, at the scale the recipe can afford (the paper: 10 M env steps, 10 threads)."""

    rounds: int = 4  # B-then-A rounds; κ falls linearly from 10 to 0 over them
    centre_frames: int = 1000  # train frames whose pixels give the class centres in step B
    rl_steps: int = 2000  # actor-critic env steps per round (step A)
    rl_n_steps: int = 20  # A2C roll-out length (the paper's 20-step roll-outs)
    rl_learning_rate: float = 7e-4  # the paper's; linearly to 0 over each round
    rl_ent_coef: float = 0.01  # the paper's entropy regularisation
    trunk_lr_scale: float = 0.1  # the shared encoder learns from the driver this much slower (0: frozen)
    rl_track: str = "sweepfield"  # a train-split track
    rl_episode_steps: int = 500  # the paper ends an episode after 500 steps

    def __post_init__(self) -> None:
        check_fields(self)
        positive(self, "rounds", "centre_frames", "rl_n_steps", "rl_learning_rate", "rl_episode_steps")
        non_negative(self, "rl_steps", "rl_ent_coef", "trunk_lr_scale")


@dataclass(frozen=True)
class SegmenterTrainConfig:
    task: str = "segmentation"
    loss: str = "ce"
    epochs: int = 10  # wasserstein-learned: per round
    batch_size: int = 64
    learning_rate: float = 1e-3  # peak; cosine-annealed to 0 over the run
    weight_decay: float = 1e-4
    max_train_frames: int = 0  # 0: every train frame; else a seeded random subset of this many
    mirror: bool = True
    seed: int = 0
    torch_threads: int = 2
    eval_batch_size: int = 128
    max_range_m: float = 200.0
    weighting: str = "gradient"  # joint, oracle-rays: the ray loss weighting (racing.perception.common.weighting)
    gradient_floor: float = 0.1
    ray_weight: float = 100.0  # joint, oracle-rays: the ray L2 (~1e-3) times this is on the scale of the CE (~0.1)
    learned: LearnedGroundConfig = field(default_factory=LearnedGroundConfig)
    model: SegNetConfig = field(default_factory=SegNetConfig)

    def __post_init__(self) -> None:
        check_fields(self)
        require(self.task in TASKS, "task", f"must be one of {', '.join(TASKS)}, not {self.task!r}")
        require(self.loss in LOSSES, "loss", f"must be one of {', '.join(LOSSES)}, not {self.loss!r}")
        check_training_fields(self)
        non_negative(self, "ray_weight")
        # a frame flipped left-right is one pixel off the mirrored scene in the camera's geometry
        # (TinyRenderer samples pixel corners), a bias the soft cast would learn as a ray error
        require(not (self.task == "oracle-rays" and self.mirror), "mirror",
                "must be false for the oracle-rays task: a flipped frame's rays are a pixel off the mirrored scene's")


@dataclass(frozen=True)
class SegmenterResult(TrainingResult):
    ground: GroundMatrix | None  # the D of the last round (learned), the hand-set one, or None (CE)


class SegmentationLoss:
    """The per-pixel loss (CE or Wasserstein under D) plus, in the joint and oracle-rays tasks, the weighted ray L2."""

    def __init__(self, loss: str, ground: GroundMatrix | None, ray_weight: float) -> None:
        self.kind = "ce" if loss == "ce" else "wasserstein"
        self.ground = None if ground is None else ground.tensor()
        self.ray_weight = ray_weight
        if self.kind == "wasserstein" and self.ground is None:
            raise ValueError("the Wasserstein loss needs a ground matrix")

    def pixels(self, logits: torch.Tensor, target: torch.Tensor, reduction_sum: bool = False) -> torch.Tensor:
        if self.kind == "ce":
            loss = F.cross_entropy(logits, target.long(), reduction="sum" if reduction_sum else "mean")
            return loss
        loss = wasserstein_loss(logits, target, self.ground)
        return loss * target.numel() if reduction_sum else loss

    def rays(self, predicted, target, weight) -> torch.Tensor:
        return (weight * (predicted - target) ** 2).mean()


class OracleRayTargets(NamedTuple):
    """What the soft Oracle's rays of a split's frames are compared with."""

    target: np.ndarray  # (N, R) normalised: the soft Oracle's rays on the true mask
    elsewhere: np.ndarray  # (N, R) bool: rays the camera does not measure on the true mask (out of view or open)


class OracleRayLoss:
    """The oracle-rays task's rays: the soft Oracle's (:class:`~racing.perception.oracle.soft.SoftOracle`'s
    softmax, reduce and cast) on the segmenter's logits, with the rays the camera does not measure
    taken as given (no gradient, no error).

    The target of a ray is what the same soft cast reads on the frame's true mask (its one-hot),
    not the true sonar: the loss is 0 for a perfect segmenter, so it asks of the segmenter only the
    ray error it causes, not the cast's own error against the sonar (the image's resolution, the
    soft cast's gap to the hard one), which a segmenter could only offset by drawing edges where
    they are not. A ray is measured where the hard cast of the true mask is not open (it meets an
    edge in the image, or is clear to its last ground row); the others, out of view or leaving it
    by a side, the pipeline takes from the bird's-eye memory, and they read their true sonar here.
    """

    def __init__(self, angles_deg, max_range_m: float, camera: CameraConfig = CameraConfig(),
                 config: OracleConfig = OracleConfig()) -> None:
        self.config = config
        self.caster = soft_caster(camera, angles_deg, max_range_m, config)

    def targets(self, data: PerceptionData, batch_size: int = 500) -> OracleRayTargets:
        targets, elsewhere = [], []
        for start in range(0, len(data), batch_size):
            rows = slice(start, start + batch_size)
            unmeasured = self.caster.cast(truth_maps(data.segmentation[rows], self.config)).open | ~self.caster.in_view
            with torch.no_grad():
                rays = soft_rays(one_hot(data.segmentation[rows]), self.caster, self.config,
                                 torch.from_numpy(data.sonar[rows]), unmeasured)
            targets.append(rays.numpy().astype(np.float32))
            elsewhere.append(unmeasured)
        return OracleRayTargets(np.concatenate(targets), np.concatenate(elsewhere))

    def rays(self, logits: torch.Tensor, targets: OracleRayTargets, rows) -> torch.Tensor:
        """Normalised rays (N, R) of the logits of the frames ``rows``, differentiable in the logits."""
        return soft_rays(torch.softmax(logits, 1), self.caster, self.config, torch.from_numpy(targets.target[rows]),
                         targets.elsewhere[rows])


def score_segmenter(model: SegNet, data: PerceptionData, max_range_m: float, loss: SegmentationLoss | None = None,
                    ray_weights: np.ndarray | None = None, batch_size: int = 128,
                    oracle: tuple[OracleRayLoss, OracleRayTargets] | None = None) -> dict:
    """Segmentation scores (``racing.perception.segmentation.metrics``), the pixel loss, and ray errors
    in metres: of the ray head against the true sonar, or with ``oracle`` of the soft Oracle's rays
    against their targets (over all rays, the unmeasured ones counting 0; ``soft_ray_mae_m`` over
    the measured ones)."""
    model.eval()
    confusion = np.zeros((len(CLASSES), len(CLASSES)), np.int64)
    pixel_loss, ray_abs, ray_sq, ray_loss = 0.0, None, 0.0, 0.0
    with torch.no_grad():
        for start in range(0, len(data), batch_size):
            rows = slice(start, start + batch_size)
            target = torch.from_numpy(data.segmentation[rows])
            out = model(torch.from_numpy(data.frames[rows]))
            confusion += confusion_matrix(data.segmentation[rows], out.logits.argmax(1).numpy())
            if loss is not None:
                pixel_loss += float(loss.pixels(out.logits, target, reduction_sum=True))
            rays, true_rays = out.rays, data.sonar[rows]
            if oracle is not None:
                rays, true_rays = oracle[0].rays(out.logits, oracle[1], rows), oracle[1].target[rows]
            if rays is not None:
                error = rays.numpy() - true_rays
                ray_abs = np.abs(error).sum(0) if ray_abs is None else ray_abs + np.abs(error).sum(0)
                ray_sq += float((error ** 2).sum())
                if ray_weights is not None:
                    ray_loss += float((ray_weights[rows] * error ** 2).sum())
    result = segmentation_scores(confusion)
    n = max(len(data), 1)
    if loss is not None:
        result["pixel_loss"] = pixel_loss / max(data.segmentation.size, 1)
        result["loss"] = result["pixel_loss"]
    if ray_abs is not None:
        n_rays = data.sonar.shape[1]
        result["ray_mae_m"] = float(ray_abs.sum() / (n * n_rays) * max_range_m)
        result["ray_rmse_m"] = float(math.sqrt(ray_sq / (n * n_rays)) * max_range_m)
        result["per_ray_mae_m"] = [round(float(v / n * max_range_m), 3) for v in ray_abs]
        if oracle is not None:
            measured = ~oracle[1].elsewhere
            result["soft_ray_mae_m"] = float(ray_abs.sum() / max(measured.sum(), 1) * max_range_m)
        if loss is not None and ray_weights is not None:
            result["ray_loss"] = ray_loss / (n * n_rays)
            result["loss"] = result["pixel_loss"] + loss.ray_weight * result["ray_loss"]
    result["samples"] = len(data)
    return result


def class_centre_distances(model: SegNet, frames: np.ndarray, masks: np.ndarray, batch_size: int = 128
                           ) -> tuple[np.ndarray, np.ndarray]:
    """Step B: ℓ1 distances between the class centres of the normalised last-layer activations,
    and which classes the frames hold."""
    model.eval()
    centres = ClassCentres(model.config.n_classes, model.config.n_classes)
    with torch.no_grad():
        for start in range(0, len(frames), batch_size):
            out = model(torch.from_numpy(frames[start:start + batch_size]))
            centres.add(normalised_activations(out.logits), torch.from_numpy(masks[start:start + batch_size]))
    return feature_distances(centres.centres()), centres.present()


class _SegmenterEpochs:
    """SegNet's part of the loop: the pixel loss under the current D (and the joint or oracle-rays
    task's weighted ray loss), and the dev scores; ``loss`` and ``ground_rounds`` change from round to round."""

    def __init__(self, model: SegNet, train: PerceptionData, dev: PerceptionData, rays: RayWeighting | None,
                 config: SegmenterTrainConfig, checkpoint: Path, metadata: dict,
                 oracle: OracleRayLoss | None = None) -> None:
        self.model, self.train, self.dev, self.rays, self.config = model, train, dev, rays, config
        self.checkpoint, self.metadata = checkpoint, metadata
        self.train_weights = None if rays is None else rays.weights(train)
        self.dev_weights = None if rays is None else rays.weights(dev)
        self.oracle = oracle
        self.train_targets = None if oracle is None else oracle.targets(train)
        self.dev_targets = None if oracle is None else oracle.targets(dev)
        self.loss: SegmentationLoss | None = None
        self.ground: GroundMatrix | None = None
        self.ground_rounds: list[dict] = []

    def use_ground(self, ground: GroundMatrix | None) -> None:
        self.ground = ground
        self.loss = SegmentationLoss(self.config.loss, ground, self.config.ray_weight)

    def batch_loss(self, rows: np.ndarray, rng: np.random.Generator) -> torch.Tensor:
        frames = torch.from_numpy(self.train.frames[rows])
        masks = torch.from_numpy(self.train.segmentation[rows])
        flip = draw_flips(rng, len(rows)) if self.config.mirror else None
        if flip is not None:
            frames, masks = mirrored(flip, frames), mirrored(flip, masks)
        output = self.model(frames)
        loss = self.loss.pixels(output.logits, masks)
        if self.rays is None:
            return loss
        weight = torch.from_numpy(self.train_weights[rows])
        if self.oracle is not None:  # never mirrored (the config's check)
            rays = self.oracle.rays(output.logits, self.train_targets, rows)
            target = torch.from_numpy(self.train_targets.target[rows])
            return loss + self.config.ray_weight * self.loss.rays(rays, target, weight)
        target = torch.from_numpy(self.train.sonar[rows])
        if flip is not None:
            order = self.rays.mirror
            target, weight = mirrored_rays(flip, target, order), mirrored_rays(flip, weight, order)
        return loss + self.config.ray_weight * self.loss.rays(output.rays, target, weight)

    def score_dev(self) -> dict:
        return score_segmenter(self.model, self.dev, self.config.max_range_m, self.loss, self.dev_weights,
                               self.config.eval_batch_size, None if self.oracle is None else (self.oracle, self.dev_targets))

    def history(self, score: dict) -> dict:
        soft = {"dev_soft_ray_mae_m": score["soft_ray_mae_m"]} if "soft_ray_mae_m" in score else {}
        return {"dev_miou": score["miou"], "dev_pixel_accuracy": score["pixel_accuracy"],
                "dev_severe_error_rate": score["severe_error_rate"], "dev_ray_mae_m": score.get("ray_mae_m"), **soft}

    def describe(self, score: dict) -> str:
        severe = score["severe_error_rate"]
        rays = f"  rays {score['ray_mae_m']:.2f} m" if self.rays is not None else ""
        rays += f" (soft Oracle, measured rays {score['soft_ray_mae_m']:.2f} m)" if "soft_ray_mae_m" in score else ""
        return f"dev mIoU {score['miou']:.4f}  severe {'-' if severe is None else f'{severe:.5f}'}{rays}"

    def save(self, epoch: int, score: dict, **more) -> None:
        ground = _ground_metadata(self.ground, self.ground_rounds)
        save_perception(self.checkpoint, self.model, {**self.metadata, **ground, "epoch": epoch, "dev": _compact(score),
                                                      **more})


def train_segmenter(data_dir: str | Path | Sequence[str | Path], out_dir: str | Path, config: SegmenterTrainConfig,
                    ground: GroundMatrix | None = None, progress: bool = True, log: Callable[[str], None] = print,
                    init: str | Path | None = None, reference_ground: GroundMatrix | None = None) -> SegmenterResult:
    """Train a SegNet on one dataset or several; ``ground``: the hand-set D of ``wasserstein``;
    ``reference_ground``: the hand-set D the learned one is drawn beside; ``init``: a segmenter
    checkpoint to fine-tune (the paper pre-trains with CE)."""
    from racing.perception.plots import (plot_confusion, plot_ground_matrices, plot_segmentation_curves,
                                         plot_segmentation_sample)

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = seed_training(config.seed, config.torch_threads)
    if config.loss == "wasserstein" and ground is None:
        raise ConfigError("loss", "wasserstein needs a ground matrix file (--ground-matrix)")
    data = load_training_data(data_dir, config.max_train_frames, config.seed)
    train, dev, test = data.train, data.dev, data.test
    angles = train.ray_angles_deg
    joint, weighted = config.task == "joint", config.task in RAY_TASKS
    model_config = replace(config.model, n_frames=train.frames.shape[1], image_px=train.frames.shape[2],
                           n_rays=len(angles) if joint else 0)
    rays = ray_weighting(config, data, config.mirror) if weighted else None
    oracle = OracleRayLoss(angles, config.max_range_m, _camera(train)) if config.task == "oracle-rays" else None
    model = initial_model(ARCHITECTURE, model_config, init)
    learned = config.loss == "wasserstein-learned"
    rounds = config.learned.rounds if learned else 1
    kappas = kappa_schedule(rounds) if learned else [None]
    log(f"SegNet ({config.task}) {count_parameters(model):,} parameters; {len(train):,} of {data.train_available:,} "
        f"train, {len(dev):,} dev{f', {len(test):,} test' if test is not None else ''} frames; {config.loss} loss"
        f"{f', {rounds} rounds' if learned else ''}")
    metadata = {"architecture": ARCHITECTURE, "task": config.task, "loss": config.loss, "classes": list(CLASSES),
                "train": to_dict(config), "ray_angles_deg": list(angles) if joint else None,  # of the ray head
                "weighting": config.weighting if weighted else None,
                "mean_steer_sensitivity": None if rays is None else rays.mean_steer_sensitivity,
                "init": None if init is None else str(init),
                "dataset": {"path": [str(d) for d in data.dirs], "teacher": data.manifests[0].get("teacher"),
                            "train": len(train), "train_available": data.train_available, "dev": len(dev)}}
    loop = TrainingLoop(model, config, len(train), rounds * config.epochs, out, rng, progress, log)
    task = _SegmenterEpochs(model, train, dev, rays, config, loop.checkpoint, metadata, oracle)
    current = uniform_ground_matrix() if learned else ground
    centre_rows = np.sort(np.random.default_rng(config.seed + 1).choice(
        len(train), min(len(train), config.learned.centre_frames), replace=False))

    for round_index, kappa in enumerate(kappas):
        if learned:
            # (B): the networks fixed, D from the class feature distances
            distances, present = class_centre_distances(model, train.frames[centre_rows],
                                                        train.segmentation[centre_rows], config.eval_batch_size)
            matrix = update_ground(current.matrix, distances, kappa, present)
            current = GroundMatrix(matrix, CLASSES, {}, f"learned, round {round_index + 1} of {rounds}")
            round_entry = {"round": round_index + 1, "kappa": kappa, "feature_distances": distances.tolist(),
                           "ground_matrix": matrix.round(6).tolist()}
            log(f"round {round_index + 1}/{rounds}: κ {kappa:.2f}, D =\n" + _format_matrix(matrix))
            # (A): D fixed, the actor-critic on the bottleneck (it trains the shared trunk), then the segmenter
            if config.learned.rl_steps:
                from racing.perception.segmentation.ground_learning import train_actor_critic

                rl = train_actor_critic(model, config.learned, seed=config.seed + round_index,
                                        threads=config.torch_threads)
                round_entry["actor_critic"] = rl
                log(f"round {round_index + 1}/{rounds}: actor-critic {rl['steps']} steps in {rl['wall_time_s']:.0f} s, "
                    f"{rl['episodes']} episodes, mean distance {rl['mean_distance_m']:.1f} m")
            task.ground_rounds.append(round_entry)
            atomic_write_text(out / "ground_rounds.json", json.dumps(task.ground_rounds, indent=1) + "\n")
        task.use_ground(current)
        for _ in range(config.epochs):
            # only the last round's D is the one shipped, so only its epochs are candidates
            loop.run_epoch(task, candidate=round_index == rounds - 1, labels={"round": round_index + 1})

    # the best checkpoint, scored on test, and the figures
    model, _ = load_segmenter(loop.checkpoint)
    task.model = model
    task.use_ground(current)
    dev_score = task.score_dev()
    test_score = None
    evaluated = dev
    if test is not None:
        test_score = score_segmenter(model, test, config.max_range_m, task.loss,
                                     None if rays is None else rays.weights(test), config.eval_batch_size,
                                     None if oracle is None else (oracle, oracle.targets(test)))
        evaluated = test
    task.save(loop.best_epoch, dev_score, test=_compact(test_score), wall_time_s=round(loop.wall_time_s(), 1))
    plot_segmentation_curves(loop.history, out / "loss_curves.png", f"{config.task}, {config.loss} loss")
    final = test_score or dev_score
    plot_confusion(np.asarray(final["confusion"]), CLASSES, out / "confusion.png",
                   f"{config.loss} ({evaluated.split}, {len(evaluated):,} frames)")
    sample = int(np.random.default_rng(config.seed).integers(len(evaluated)))
    mask, _ = predict_segmentation(model, evaluated.frames[sample:sample + 1])
    plot_segmentation_sample(evaluated.frames[sample], evaluated.segmentation[sample], mask[0], out / "sample.png",
                             f"{config.loss}: {evaluated.track[sample]} ({evaluated.split}), frame {sample}")
    if learned:
        matrices = {"learned D (final round)": current.matrix}
        if reference_ground is not None:
            matrices = {"hand-set D": reference_ground.matrix, **matrices}
        plot_ground_matrices(matrices, CLASSES, out / "ground_matrix.png")
    wall = loop.write_metrics(dev_score, test_score)
    return SegmenterResult(loop.checkpoint, loop.best_epoch, dev_score, test_score, wall, current)


def _camera(data: PerceptionData) -> CameraConfig:
    """The camera the frames were rendered with: the sim's, which ``racing collect`` records at."""
    camera = CameraConfig()
    if data.frames.shape[2:] != (camera.height_px, camera.width_px):
        raise DatasetError(f"the oracle-rays task needs frames of the camera's {camera.height_px}×{camera.width_px} "
                           f"pixels, not {data.frames.shape[2]}×{data.frames.shape[3]}")
    return camera


def _ground_metadata(current: GroundMatrix | None, rounds: list[dict]) -> dict:
    result = {"ground_matrix": None if current is None else current.to_dict()}
    if rounds:
        result["ground_rounds"] = [{k: v for k, v in r.items() if k != "feature_distances"} for r in rounds]
    return result


def _compact(score: dict | None) -> dict | None:
    """A score for the checkpoint header: everything but the per-ray list."""
    return None if score is None else {k: v for k, v in score.items() if k != "per_ray_mae_m"}


def _format_matrix(matrix: np.ndarray) -> str:
    head = " " * 9 + " ".join(f"{c[:7]:>7}" for c in CLASSES)
    rows = [f"{c[:8]:>8} " + " ".join(f"{v:7.3f}" for v in row) for c, row in zip(CLASSES, matrix)]
    return "\n".join([head, *rows])
