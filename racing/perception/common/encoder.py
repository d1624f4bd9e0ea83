"""The SegNet trunk that SonarNet and the segmenter share: encoder, bottleneck, unpooling decoder, ray head.

The encoder is SegNet's: 3×3 convolutions with batch norm and leaky ReLU, then 2×2 max-pooling
that keeps its indices. Decoder stage k unpools with the indices of the matching encoder pool (so
edges land back where the encoder found them, without learned upsampling) and narrows to the
width of the stage before it. The ray head is a 1×1 convolution and a dense layer to one sigmoid
per ray. :class:`SegNetTrunk` registers its modules as attributes of the model itself
(``encoder``, ``pool``, ``unpool``, ``bottleneck``, ``decoder``), so checkpoints' state-dict keys
are the models' own, and builds them in one order, so a seed gives the same initial weights.
"""

from __future__ import annotations

from copy import deepcopy

import torch
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from racing.configuration import check_fields, require


def check_trunk_fields(config, least_classes: int | None = None) -> None:
    """The bounds of a trunk config's fields, well above any useful net, so that a checkpoint's
    config cannot ask for gigabytes."""
    check_fields(config)
    bounds = [("n_frames", 1, 16), ("image_px", 1, 512), ("bottleneck_channels", 1, 4096), ("head_channels", 1, 1024)]
    for name, least, most in bounds:
        value = getattr(config, name)
        require(least <= value <= most, name, f"must be a whole number from {least} to {most}, not {value}")
    channels = config.encoder_channels
    require(1 <= len(channels) <= 8, "encoder_channels", f"must list 1 to 8 stages, not {len(channels)}")
    require(all(1 <= c <= 1024 for c in channels), "encoder_channels",
            f"must be whole numbers from 1 to 1024, not {list(channels)}")
    require(0.0 <= config.leaky_slope < 1.0, "leaky_slope", f"must be in [0, 1), not {config.leaky_slope}")
    require(config.image_px % 2 ** len(channels) == 0, "image_px",
            f"{config.image_px} must be divisible by 2**{len(channels)}, one halving per encoder stage")


def conv_block(c_in: int, c_out: int, slope: float, kernel: int = 3) -> list[nn.Module]:
    return [nn.Conv2d(c_in, c_out, kernel, padding=kernel // 2, bias=False), nn.BatchNorm2d(c_out),
            nn.LeakyReLU(slope)]


class SegNetTrunk(nn.Module):
    """The encoder and bottleneck, built in ``__init__``; a subclass adds its decoder with
    :meth:`build_decoder` and a ray head with :meth:`build_ray_head`, in that order."""

    def __init__(self, config) -> None:
        super().__init__()
        self.config = config
        slope = config.leaky_slope
        self.widths = (config.n_frames, *config.encoder_channels)
        self.encoder = nn.ModuleList()
        for stage, (c_in, c_out) in enumerate(zip(self.widths[:-1], self.widths[1:])):
            layers = conv_block(c_in, c_out, slope)
            if stage >= 2:  # two convolutions where the maps are small and cheap
                layers += conv_block(c_out, c_out, slope)
            self.encoder.append(nn.Sequential(*layers))
        self.pool = nn.MaxPool2d(2, return_indices=True)
        self.unpool = nn.MaxUnpool2d(2)
        self.bottleneck = nn.Sequential(*conv_block(self.widths[-1], config.bottleneck_channels, slope),
                                        *conv_block(config.bottleneck_channels, self.widths[-1], slope))

    def build_decoder(self, stages: int) -> nn.ModuleList:
        """The first ``stages`` decoder stages: stage k unpools to the resolution of encoder stage
        (last - k) and narrows to the width of the stage before it; the last keeps the first's width."""
        n = len(self.widths) - 1
        return nn.ModuleList(nn.Sequential(*conv_block(self.widths[-1 - k], self.widths[-2 - k] if k + 1 < n
                                                       else self.widths[1], self.config.leaky_slope))
                             for k in range(stages))

    def build_ray_head(self, after_stages: int, n_rays: int) -> nn.Sequential:
        """A 1×1 convolution and a dense layer from the decoder's map after ``after_stages`` stages to the rays."""
        c, n = self.config, len(self.widths) - 1
        width = self.widths[-1 - after_stages] if after_stages < n else self.widths[1]
        side = c.image_px // 2 ** (n - after_stages)
        return nn.Sequential(*conv_block(width, c.head_channels, c.leaky_slope, kernel=1), nn.Flatten(),
                             nn.Linear(c.head_channels * side * side, n_rays))

    def encode(self, frames: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """Frames (N, C, H, W), uint8 or float in [0, 255], to the bottleneck map and the pool
        indices the decoder unpools with."""
        x = frames.float() * (1.0 / 255.0)
        indices = []
        for block in self.encoder:
            x, index = self.pool(block(x))
            indices.append(index)
        return self.bottleneck(x), indices


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def fused_for_inference(model: nn.Module) -> nn.Module:
    """A copy of ``model`` for driving: in eval mode, every convolution followed by batch norm in
    a Sequential folded into one convolution with the norm's running statistics. The outputs
    agree to float rounding (1.6e-5 at most on the shipped segmenter's logits) and a batch-1
    forward on one CPU thread ran about 40% faster (5.3 against 8.9 ms, SegNet), since batch
    norm is a pass over the activations of its own. Not for training: the norms are gone."""
    fused = deepcopy(model).eval()
    for module in fused.modules():
        if not isinstance(module, nn.Sequential):
            continue
        for i in range(len(module) - 1):
            if isinstance(module[i], nn.Conv2d) and isinstance(module[i + 1], nn.BatchNorm2d):
                module[i] = fuse_conv_bn_eval(module[i], module[i + 1])
                module[i + 1] = nn.Identity()
    return fused
