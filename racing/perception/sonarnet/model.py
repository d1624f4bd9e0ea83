"""SonarNet: a SegNet-like encoder–decoder from 3 stacked 64×64 frames to the sonar rays.

The encoder is SegNet's: 3×3 convolutions with batch norm, then 2×2 max-pooling that keeps
its indices. The decoder unpools with those indices (so edges land back where the encoder
found them, without learned upsampling), convolves, and a dense head maps the 16×16 decoder
map to one sigmoid per ray: readings are normalised ranges in [0, 1]. Leaky ReLU throughout,
as the paper uses (and the agent it feeds).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn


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
        # bounds well above any useful net, so a checkpoint's config cannot ask for gigabytes
        for name, value, most in (("n_frames", self.n_frames, 16), ("image_px", self.image_px, 512),
                                  ("n_rays", self.n_rays, 360), ("bottleneck_channels", self.bottleneck_channels, 4096),
                                  ("head_channels", self.head_channels, 1024),
                                  *(("encoder_channels", c, 1024) for c in self.encoder_channels)):
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= most:
                raise ValueError(f"{name} must be whole numbers from 1 to {most}, not {value!r}")
        if not 1 <= len(self.encoder_channels) <= 8:
            raise ValueError(f"encoder_channels must list 1 to 8 stages, not {len(self.encoder_channels)}")
        if not (isinstance(self.leaky_slope, (int, float)) and 0.0 <= self.leaky_slope < 1.0):
            raise ValueError(f"leaky_slope must be in [0, 1), not {self.leaky_slope!r}")
        if self.image_px % (2 ** len(self.encoder_channels)):
            raise ValueError(f"image_px {self.image_px} must be divisible by 2**{len(self.encoder_channels)}")
        if not 1 <= self.decoder_stages <= len(self.encoder_channels):
            raise ValueError(f"decoder_stages must be 1..{len(self.encoder_channels)}, not {self.decoder_stages}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> "SonarNetConfig":
        values = dict(values)
        values["encoder_channels"] = tuple(values["encoder_channels"])
        return cls(**values)


def _conv(c_in: int, c_out: int, slope: float, kernel: int = 3) -> list[nn.Module]:
    return [nn.Conv2d(c_in, c_out, kernel, padding=kernel // 2, bias=False), nn.BatchNorm2d(c_out),
            nn.LeakyReLU(slope)]


class SonarNet(nn.Module):
    """Frames (N, 3, 64, 64), uint8 or float in [0, 255], to rays (N, 19) in [0, 1]."""

    def __init__(self, config: SonarNetConfig = SonarNetConfig()) -> None:
        super().__init__()
        self.config = config
        c, slope = config, config.leaky_slope
        widths = (c.n_frames, *c.encoder_channels)
        self.encoder = nn.ModuleList()
        for stage, (c_in, c_out) in enumerate(zip(widths[:-1], widths[1:])):
            layers = _conv(c_in, c_out, slope)
            if stage >= 2:  # two convolutions where the maps are small and cheap
                layers += _conv(c_out, c_out, slope)
            self.encoder.append(nn.Sequential(*layers))
        self.pool = nn.MaxPool2d(2, return_indices=True)
        self.unpool = nn.MaxUnpool2d(2)
        self.bottleneck = nn.Sequential(*_conv(widths[-1], c.bottleneck_channels, slope),
                                        *_conv(c.bottleneck_channels, widths[-1], slope))
        self.decoder = nn.ModuleList()
        for stage in range(c.decoder_stages):
            c_in = widths[-1 - stage]
            self.decoder.append(nn.Sequential(*_conv(c_in, widths[-2 - stage] if stage + 1 < len(widths) - 1 else c_in, slope)))
        decoder_out = widths[-1 - c.decoder_stages] if c.decoder_stages < len(widths) - 1 else widths[1]
        side = c.image_px // 2 ** (len(c.encoder_channels) - c.decoder_stages)
        self.head = nn.Sequential(*_conv(decoder_out, c.head_channels, slope, kernel=1), nn.Flatten(),
                                  nn.Linear(c.head_channels * side * side, c.n_rays))

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        x = frames.float() * (1.0 / 255.0)
        indices = []
        for block in self.encoder:
            x, index = self.pool(block(x))
            indices.append(index)
        x = self.bottleneck(x)
        for block, index in zip(self.decoder, reversed(indices)):
            x = block(self.unpool(x, index))
        return torch.sigmoid(self.head(x))


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def fused_for_inference(model: nn.Module) -> nn.Module:
    """A copy of ``model`` for driving: in eval mode, every convolution followed by batch norm in
    a Sequential folded into one convolution with the norm's running statistics. The outputs
    agree to float rounding (1.6e-5 at most on the shipped segmenter's logits) and a batch-1
    forward on one CPU thread ran about 40% faster (5.3 against 8.9 ms, SegNet), since batch
    norm is a pass over the activations of its own. Not for training: the norms are gone."""
    from copy import deepcopy

    from torch.nn.utils.fusion import fuse_conv_bn_eval

    fused = deepcopy(model).eval()
    for module in fused.modules():
        if not isinstance(module, nn.Sequential):
            continue
        for i in range(len(module) - 1):
            if isinstance(module[i], nn.Conv2d) and isinstance(module[i + 1], nn.BatchNorm2d):
                module[i] = fuse_conv_bn_eval(module[i], module[i + 1])
                module[i + 1] = nn.Identity()
    return fused
