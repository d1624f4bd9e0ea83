"""SonarNet: a SegNet-like encoder–decoder from 3 stacked 64×64 frames to the sonar rays.

The encoder is SegNet's: 3×3 convolutions with batch norm, then 2×2 max-pooling that keeps
its indices. The decoder unpools with those indices (so edges land back where the encoder
found them, without learned upsampling), convolves, and a dense head maps the 16×16 decoder
map to one sigmoid per ray: readings are normalised ranges in [0, 1]. Leaky ReLU throughout,
as the paper uses (and the agent it feeds).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from racing.configuration import require
from racing.perception.common.checkpoint import Architecture
from racing.perception.common.encoder import SegNetTrunk, check_trunk_fields

ARCHITECTURE = "sonarnet"  # checkpoints from before the segmenter record no architecture: they are all SonarNets


@dataclass(frozen=True)
class SonarNetConfig:
    n_frames: int = 3  # stacked grayscale frames in
    image_px: int = 64  # frames are image_px × image_px
    n_rays: int = 19  # sigmoid outputs
    encoder_channels: tuple[int, ...] = (16, 32, 64, 128)  # one pooling stage each: 64 → 4 px
    bottleneck_channels: int = 256  # at the coarsest scale
    decoder_stages: int = 2  # unpool back up this many stages (4 → 16 px)
    head_channels: int = 8  # 1×1 convolution before the dense head
    leaky_slope: float = 0.01

    def __post_init__(self) -> None:
        check_trunk_fields(self)
        require(1 <= self.n_rays <= 360, "n_rays", f"must be a whole number from 1 to 360, not {self.n_rays}")
        stages = len(self.encoder_channels)
        require(1 <= self.decoder_stages <= stages, "decoder_stages",
                f"must be 1..{stages}, not {self.decoder_stages}")


class SonarNet(SegNetTrunk):
    """Frames (N, 3, 64, 64), uint8 or float in [0, 255], to rays (N, 19) in [0, 1]."""

    def __init__(self, config: SonarNetConfig = SonarNetConfig()) -> None:
        super().__init__(config)
        self.decoder = self.build_decoder(config.decoder_stages)
        self.head = self.build_ray_head(config.decoder_stages, config.n_rays)

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        x, indices = self.encode(frames)
        for block, index in zip(self.decoder, reversed(indices)):
            x = block(self.unpool(x, index))
        return torch.sigmoid(self.head(x))


CHECKPOINT = Architecture(ARCHITECTURE, "a ray CNN (SonarNet)", SonarNet, SonarNetConfig)
