"""SegNet: SonarNet's encoder with SegNet's full decoder, per-pixel surface classes (and optionally rays).

SonarNet (``racing.perception.sonarnet.model``) unpools only twice, to 16×16, because its head is dense.
Here the decoder runs every stage back to 64×64, each time unpooling with the indices of the
matching encoder pool, so class boundaries land on the pixels the encoder found them at; a
1×1 convolution gives one score per class per pixel. The encoder and bottleneck are built
exactly as SonarNet's, so a ray head (``n_rays > 0``, the *joint* task) can branch off after
the first two decoder stages, where SonarNet's head sits: the joint model's ray path is
SonarNet's architecture, which keeps the comparison of ray errors fair.

Checkpoints are perception checkpoints (``racing.perception.common.checkpoint``) whose header says
``"architecture": "segnet"``; :func:`load_segmenter` rebuilds them, weights only.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file
from torch import nn

from racing.perception.common.checkpoint import PerceptionCheckpointError, read_perception_metadata
from racing.perception.sonarnet.model import _conv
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
        # SonarNetConfig's bounds, so a checkpoint's config cannot ask for gigabytes
        for name, value, least, most in (("n_frames", self.n_frames, 1, 16), ("image_px", self.image_px, 1, 512),
                                         ("n_classes", self.n_classes, 2, 64), ("n_rays", self.n_rays, 0, 360),
                                         ("bottleneck_channels", self.bottleneck_channels, 1, 4096),
                                         ("head_channels", self.head_channels, 1, 1024),
                                         *(("encoder_channels", c, 1, 1024) for c in self.encoder_channels)):
            if isinstance(value, bool) or not isinstance(value, int) or not least <= value <= most:
                raise ValueError(f"{name} must be whole numbers from {least} to {most}, not {value!r}")
        if not 1 <= len(self.encoder_channels) <= 8:
            raise ValueError(f"encoder_channels must list 1 to 8 stages, not {len(self.encoder_channels)}")
        if not (isinstance(self.leaky_slope, (int, float)) and 0.0 <= self.leaky_slope < 1.0):
            raise ValueError(f"leaky_slope must be in [0, 1), not {self.leaky_slope!r}")
        if self.image_px % (2 ** len(self.encoder_channels)):
            raise ValueError(f"image_px {self.image_px} must be divisible by 2**{len(self.encoder_channels)}")
        if self.n_rays and len(self.encoder_channels) < RAY_BRANCH_STAGE + 1:
            raise ValueError(f"a ray head needs at least {RAY_BRANCH_STAGE + 1} encoder stages")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> "SegNetConfig":
        values = dict(values)
        values["encoder_channels"] = tuple(values["encoder_channels"])
        return cls(**values)


class SegOutput(NamedTuple):
    logits: torch.Tensor  # (N, classes, H, W)
    rays: torch.Tensor | None  # (N, R) in [0, 1], or None without a ray head
    bottleneck: torch.Tensor  # (N, C, H/16, W/16): what the actor-critic of wasserstein-learned sees


class SegNet(nn.Module):
    """Frames (N, 3, 64, 64), uint8 or float in [0, 255], to class scores (N, 6, 64, 64) (+ rays)."""

    def __init__(self, config: SegNetConfig = SegNetConfig()) -> None:
        super().__init__()
        self.config = config
        c, slope = config, config.leaky_slope
        widths = (c.n_frames, *c.encoder_channels)
        self.encoder = nn.ModuleList()
        for stage, (c_in, c_out) in enumerate(zip(widths[:-1], widths[1:])):
            layers = _conv(c_in, c_out, slope)
            if stage >= 2:
                layers += _conv(c_out, c_out, slope)
            self.encoder.append(nn.Sequential(*layers))
        self.pool = nn.MaxPool2d(2, return_indices=True)
        self.unpool = nn.MaxUnpool2d(2)
        self.bottleneck = nn.Sequential(*_conv(widths[-1], c.bottleneck_channels, slope),
                                        *_conv(c.bottleneck_channels, widths[-1], slope))
        # decoder stage k unpools to the resolution of encoder stage (last - k) and narrows to the
        # width of the stage before it; the last stage keeps the first stage's width
        self.decoder = nn.ModuleList()
        stages = len(c.encoder_channels)
        for k in range(stages):
            c_in = widths[-1 - k]
            c_out = widths[-2 - k] if k + 1 < stages else widths[1]
            self.decoder.append(nn.Sequential(*_conv(c_in, c_out, slope)))
        self.classifier = nn.Conv2d(widths[1], c.n_classes, 1)  # linear: the "last convolutional layer" of §3.2
        self.ray_head = None
        if c.n_rays:
            branch = widths[-1 - RAY_BRANCH_STAGE]
            side = c.image_px // 2 ** (stages - RAY_BRANCH_STAGE)
            self.ray_head = nn.Sequential(*_conv(branch, c.head_channels, slope, kernel=1), nn.Flatten(),
                                          nn.Linear(c.head_channels * side * side, c.n_rays))

    def encode(self, frames: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """The bottleneck map and the pool indices the decoder unpools with."""
        x = frames.float() * (1.0 / 255.0)
        indices = []
        for block in self.encoder:
            x, index = self.pool(block(x))
            indices.append(index)
        return self.bottleneck(x), indices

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


def load_segmenter(path: str | Path) -> tuple[SegNet, dict]:
    """The SegNet of a checkpoint, in eval mode, and its metadata; weights only, all finite."""
    metadata = read_perception_metadata(path)
    if not is_segmenter(metadata):
        raise PerceptionCheckpointError(f"{path}: a ray CNN (SonarNet) checkpoint, not a segmenter; it has no "
                                        "segmentation head")
    try:
        model = SegNet(SegNetConfig.from_dict(metadata["model"]))
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        raise PerceptionCheckpointError(f"{path}: unusable segmenter config ({err})") from None
    if metadata.get("classes") != list(CLASSES) or model.config.n_classes != len(CLASSES):
        raise PerceptionCheckpointError(f"{path}: classes {metadata.get('classes')!r}, this code segments "
                                        f"{list(CLASSES)}")
    try:
        state = load_file(str(path))
        model.load_state_dict(state)
    except (RuntimeError, SafetensorError) as err:
        raise PerceptionCheckpointError(f"{path}: weights do not fit the recorded segmenter ({err})") from None
    for name, tensor in state.items():
        if tensor.is_floating_point() and not torch.isfinite(tensor).all():
            raise PerceptionCheckpointError(f"{path}: weights {name} have NaN or infinite values")
    model.eval()
    return model, metadata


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
