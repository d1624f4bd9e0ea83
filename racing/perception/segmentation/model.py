"""SegNet: SonarNet's encoder with SegNet's full decoder, per-pixel surface classes (and optionally rays).

SonarNet unpools only twice, to 16×16, because its head is dense. Here the decoder runs every
stage back to 64×64, each time unpooling with the indices of the matching encoder pool, so class
boundaries land on the pixels the encoder found them at; a 1×1 convolution gives one score per
class per pixel. Both are built on one trunk (``racing.perception.common.encoder``), so a ray head
(``n_rays > 0``, the *joint* task) can branch off after the first two decoder stages, where
SonarNet's head sits: the joint model's ray path is SonarNet's architecture, which keeps the
comparison of ray errors fair.

Checkpoints are perception checkpoints (``racing.perception.common.checkpoint``) whose header says
``"architecture": "segnet"``; :func:`load_segmenter` rebuilds them, weights only.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from torch import nn

from racing.configuration import require
from racing.perception.common.checkpoint import Architecture, load_perception
from racing.perception.common.encoder import SegNetTrunk, check_trunk_fields
from racing.sim.world import Surface

ARCHITECTURE = "segnet"
CLASSES: tuple[str, ...] = tuple(s.name.lower() for s in sorted(Surface))  # index = Surface value
RAY_BRANCH_STAGE = 2  # the ray head reads the decoder after this many stages (16×16), as SonarNet does


@dataclass(frozen=True)
class SegNetConfig:
    n_frames: int = 3
    image_px: int = 64
    n_classes: int = len(CLASSES)
    n_rays: int = 0  # 0: segmentation only; > 0: a SonarNet ray head on the shared trunk (joint task)
    encoder_channels: tuple[int, ...] = (16, 32, 64, 128)
    bottleneck_channels: int = 256
    head_channels: int = 8  # the ray head's 1×1 convolution, as SonarNet's
    leaky_slope: float = 0.01

    def __post_init__(self) -> None:
        check_trunk_fields(self)
        require(2 <= self.n_classes <= 64, "n_classes", f"must be a whole number from 2 to 64, not {self.n_classes}")
        require(0 <= self.n_rays <= 360, "n_rays", f"must be a whole number from 0 to 360, not {self.n_rays}")
        require(not self.n_rays or len(self.encoder_channels) > RAY_BRANCH_STAGE, "encoder_channels",
                f"a ray head needs at least {RAY_BRANCH_STAGE + 1} encoder stages")


class SegOutput(NamedTuple):
    logits: torch.Tensor  # (N, classes, H, W)
    rays: torch.Tensor | None  # (N, R) in [0, 1], or None without a ray head
    bottleneck: torch.Tensor  # (N, C, H/16, W/16): what the actor-critic of wasserstein-learned sees


class SegNet(SegNetTrunk):
    """Frames (N, 3, 64, 64), uint8 or float in [0, 255], to class scores (N, 6, 64, 64) (+ rays)."""

    def __init__(self, config: SegNetConfig = SegNetConfig()) -> None:
        super().__init__(config)
        self.decoder = self.build_decoder(len(config.encoder_channels))
        # linear: the "last convolutional layer" of §3.2
        self.classifier = nn.Conv2d(self.widths[1], config.n_classes, 1)
        self.ray_head = self.build_ray_head(RAY_BRANCH_STAGE, config.n_rays) if config.n_rays else None

    def forward(self, frames: torch.Tensor) -> SegOutput:
        bottleneck, indices = self.encode(frames)
        x, rays = bottleneck, None
        for stage, (block, index) in enumerate(zip(self.decoder, reversed(indices))):
            if stage == RAY_BRANCH_STAGE and self.ray_head is not None:
                rays = torch.sigmoid(self.ray_head(x))
            x = block(self.unpool(x, index))
        return SegOutput(self.classifier(x), rays, bottleneck)


def is_segmenter(metadata: dict) -> bool:
    return metadata.get("architecture") == ARCHITECTURE


def _classes_problem(metadata: dict) -> str | None:
    if metadata.get("classes") != list(CLASSES) or metadata["model"].get("n_classes") != len(CLASSES):
        return f"classes {metadata.get('classes')!r}, this code segments {list(CLASSES)}"
    return None


CHECKPOINT = Architecture(ARCHITECTURE, "a segmenter (SegNet)", SegNet, SegNetConfig, _classes_problem)


def load_segmenter(path: str | Path) -> tuple[SegNet, dict]:
    """The SegNet of a segmenter checkpoint (:func:`~racing.perception.common.checkpoint.load_perception`)."""
    return load_perception(path, ARCHITECTURE)


def predict_segmentation(model: SegNet, frames: np.ndarray, batch_size: int = 128
                         ) -> tuple[np.ndarray, np.ndarray | None]:
    """Predicted class masks (N, H, W) uint8 and rays (N, R) or None, in batches, without gradients."""
    model.eval()
    masks, rays = [], []
    with torch.no_grad():
        for start in range(0, len(frames), batch_size):
            out = model(torch.from_numpy(frames[start:start + batch_size]))
            masks.append(out.logits.argmax(1).to(torch.uint8).numpy())
            if out.rays is not None:
                rays.append(out.rays.numpy())
    side = model.config.image_px
    mask = np.concatenate(masks) if masks else np.zeros((0, side, side), np.uint8)
    return mask, (np.concatenate(rays) if rays else (np.zeros((0, model.config.n_rays), np.float32)
                                                     if model.config.n_rays else None))
