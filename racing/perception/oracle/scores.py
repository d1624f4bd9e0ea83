"""The Oracle: a segmenter's class probabilities reduced to a per-pixel drivability score.

After the Oracle report's reduce function (sections 4.1–4.2) and kernel smoothing (section
4.3), with drivability in place of landing safety. Each surface class has a score in [0, 1],
how safe it is to drive on (:class:`DrivabilityScores`); :func:`reduce` turns the class
probabilities of each pixel into one score, either

- ``"threshold"``: the score of the most probable class if its probability is at least ``t``,
  else 0 (an unsure pixel is treated as unsafe), or
- ``"weighted"``: the expected score, ``probabilities · scores``, which keeps the segmenter's
  doubt as a lower score instead of a cliff.

:func:`smooth` convolves a score map with a normalised kernel, zero-padded as the report pads
it, so a pixel next to grass or a barrier scores lower than one in the middle of the road.
Everything is batched torch: maps are (N, H, W), probabilities (N, C, H, W).
"""

from __future__ import annotations

import math
from dataclasses import astuple, dataclass, fields

import numpy as np
import torch
import torch.nn.functional as F

from racing.configuration import check_fields, require
from racing.sim.world import Surface

MODES = ("threshold", "weighted")
PADDINGS = ("zeros", "replicate")


@dataclass(frozen=True)
class DrivabilityScores:
    """How safe each surface class is to drive on, 0 (never) to 1 (fully).

    Road and its painted markings are the track: 1. A kerb is drivable (the sonar's edge is at
    its outer side, and the env ends an episode only past it) but it is the last metre before
    the grass, so it scores lower: 0.7 keeps it drivable at the usual 0.5 cut while a smoothed
    or uncertain kerb pixel falls below it sooner than road does. Grass and barrier end an
    episode: 0. Sky is never ground: 0. Field order is the :class:`~racing.sim.world.Surface`
    order, so :meth:`vector` indexes by class value.
    """

    sky: float = 0.0
    road: float = 1.0
    marking: float = 1.0
    kerb: float = 0.7
    grass: float = 0.0
    barrier: float = 0.0

    def __post_init__(self) -> None:
        check_fields(self)
        for f in fields(self):
            value = getattr(self, f.name)
            require(0.0 <= value <= 1.0, f.name, f"a drivability score must be in [0, 1], not {value}")

    def vector(self) -> torch.Tensor:
        """(C,) float32, entry ``c`` the score of ``Surface(c)``."""
        return torch.tensor(astuple(self), dtype=torch.float32)


DRIVABLE_CUT = 0.5  # a pixel with score >= this is drivable (the goal's definition)
DRIVABLE_CLASSES = (Surface.ROAD, Surface.MARKING, Surface.KERB)  # the sonar's drivable surface


def _as_tensor(values, name: str) -> torch.Tensor:
    if isinstance(values, np.ndarray):
        values = torch.from_numpy(values)
    if not isinstance(values, torch.Tensor):
        raise TypeError(f"{name} must be a torch tensor or numpy array, not {type(values).__name__}")
    return values if values.is_floating_point() else values.float()


def reduce(probabilities, mode: str = "threshold", t: float = 0.5,
           scores: DrivabilityScores = DrivabilityScores()) -> torch.Tensor:
    """Per-pixel drivability (N, H, W) from class probabilities (N, C, H, W) that sum to 1 over C.

    ``t`` is the threshold mode's confidence: the report takes it in (0.5, 1), where a pixel
    passes for at most one class; any value in (0, 1] is allowed (ties go to the lower class).
    """
    probabilities = _as_tensor(probabilities, "probabilities")
    vector = scores.vector()
    if probabilities.ndim != 4 or probabilities.shape[1] != len(vector):
        raise ValueError(f"probabilities must be (N, {len(vector)}, H, W), one channel per surface class, "
                         f"not {tuple(probabilities.shape)}")
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, not {mode!r}")
    vector = vector.to(probabilities.dtype)
    if mode == "weighted":
        return torch.einsum("nchw,c->nhw", probabilities, vector)
    if not (isinstance(t, (int, float)) and 0.0 < t <= 1.0):
        raise ValueError(f"t must be in (0, 1], not {t!r}")
    confidence, winner = probabilities.max(dim=1)
    return torch.where(confidence >= t, vector[winner], torch.zeros((), dtype=probabilities.dtype))


def one_hot(masks) -> torch.Tensor:
    """Class masks (N, H, W) of ``Surface`` values as probabilities (N, C, H, W): the true
    segmentation fed through the Oracle as a perfect segmenter's output."""
    masks = torch.as_tensor(np.asarray(masks), dtype=torch.long)
    if masks.ndim != 3 or masks.numel() and not (0 <= int(masks.min()) and int(masks.max()) < len(Surface)):
        raise ValueError(f"masks must be (N, H, W) of surface classes 0..{len(Surface) - 1}")
    return F.one_hot(masks, len(Surface)).permute(0, 3, 1, 2).float()


def gaussian_kernel(size: int, sigma: float) -> torch.Tensor:
    """(size, size) normalised Gaussian, the report's blurring kernel (closer pixels weigh more)."""
    if not (isinstance(size, int) and size >= 1 and size % 2 == 1):
        raise ValueError(f"kernel size must be an odd whole number >= 1, not {size!r}")
    if not (isinstance(sigma, (int, float)) and math.isfinite(sigma) and sigma > 0.0):
        raise ValueError(f"sigma must be a positive finite number, not {sigma!r}")
    x = torch.arange(size, dtype=torch.float32) - size // 2
    g = torch.exp(-0.5 * (x / sigma) ** 2)
    kernel = g[:, None] * g[None, :]
    return kernel / kernel.sum()


def smooth(score_map, kernel=None, padding: str = "zeros") -> torch.Tensor:
    """``kernel * score_map`` for maps (N, H, W): each score the kernel-weighted mean of its
    neighbours. The kernel is (k, k) with odd k, non-negative, summing to 1 (a weighted mean
    keeps scores in [0, 1]); by default a 5×5 Gaussian of sigma 1. ``padding="zeros"`` is the
    report's (beyond the image counts as unsafe), ``"replicate"`` repeats the border pixels:
    the rays need it, as the image's bottom row is the road just ahead of the car, and zeros
    there would put an edge two metres in front of it.
    """
    score_map = _as_tensor(score_map, "score_map")
    if score_map.ndim != 3:
        raise ValueError(f"score_map must be (N, H, W), not {tuple(score_map.shape)}")
    kernel = gaussian_kernel(5, 1.0) if kernel is None else _as_tensor(kernel, "kernel")
    if kernel.ndim != 2 or kernel.shape[0] != kernel.shape[1] or kernel.shape[0] % 2 == 0:
        raise ValueError(f"kernel must be square with an odd side, not {tuple(kernel.shape)}")
    if not (torch.isfinite(kernel).all() and (kernel >= 0).all() and abs(float(kernel.sum()) - 1.0) <= 1e-5):
        raise ValueError("kernel must be finite, non-negative and sum to 1")
    if padding not in PADDINGS:
        raise ValueError(f"padding must be one of {', '.join(PADDINGS)}, not {padding!r}")
    half = kernel.shape[0] // 2
    x = score_map[:, None]
    if padding == "replicate":
        x = F.pad(x, (half, half, half, half), mode="replicate")
        half = 0
    # conv2d is a correlation: flip the kernel so this is the convolution of section 4.3
    weight = torch.flip(kernel, (0, 1)).to(score_map.dtype)[None, None]
    return F.conv2d(x, weight, padding=half)[:, 0]


def drivable_iou(score_map, masks, cut: float = DRIVABLE_CUT) -> float:
    """IoU of the drivable area (score >= ``cut``) against the true road, marking and kerb pixels,
    pooled over every pixel of the batch."""
    predicted = _as_tensor(score_map, "score_map") >= cut
    truth = torch.as_tensor(np.isin(np.asarray(masks), DRIVABLE_CLASSES))
    if predicted.shape != truth.shape:
        raise ValueError(f"score_map {tuple(predicted.shape)} and masks {tuple(truth.shape)} differ in shape")
    union = int((predicted | truth).sum())
    return int((predicted & truth).sum()) / union if union else 1.0
