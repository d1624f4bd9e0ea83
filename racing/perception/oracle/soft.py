"""The soft Oracle: one differentiable map from frames to sonar rays, for training a segmenter on rays.

Frames → segmenter logits → softmax → the weighted drivability reduce (the expected score, the
only mode with a gradient in the logits) → the soft ray cast
(:meth:`~racing.perception.oracle.ipm.RayCaster.soft_cast`: the hard cast with its cuts made
sigmoids, the expected first crossing, with the Oracle's smoothing folded into its table). A
loss on its rays reaches the segmenter's weights, which the hard Oracle's cut at 0.5 cannot pass
on; where the map is sure (the true segmentation) its rays are the hard ones to within a metre.

Only the rays the camera sees are measured this way. The others (the sideways rays, which never
enter the image, and any the caller marks, e.g. those the hard cast found open) are taken as
given, from the bird's-eye memory or wherever the caller has them, and carry **no gradient**:
the memory is a grid built from earlier frames' cut maps, so nothing in it depends on the
segmenter's weights in a differentiable way. They are detached here whatever is passed.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from torch import nn

from racing.perception.oracle.ipm import RayCaster
from racing.perception.oracle.rays import OracleConfig
from racing.perception.oracle.scores import reduce
from racing.sim.sensors import CameraConfig


def soft_caster(camera: CameraConfig, angles_deg, max_range_m: float, config: OracleConfig) -> RayCaster:
    """The caster whose soft cast reads unsmoothed maps with ``config``'s smoothing folded in."""
    return RayCaster(camera, angles_deg, max_range_m, config.rays, kernel=config.kernel())


def soft_rays(probabilities: torch.Tensor, caster: RayCaster, config: OracleConfig, elsewhere_rays: torch.Tensor,
              elsewhere: torch.Tensor | np.ndarray | None = None) -> torch.Tensor:
    """Normalised rays (N, R) in [0, 1] of class probabilities (N, C, H, W), differentiable in them.

    ``caster`` must fold in ``config``'s smoothing (:func:`soft_caster`). ``elsewhere_rays``
    (N, R), normalised: the readings of the rays not measured here, detached (no gradient);
    ``elsewhere`` (N, R) bool marks those rays, beyond the ones that never enter the view
    (``~caster.in_view``), which are always taken from ``elsewhere_rays``.
    """
    maps = reduce(probabilities, "weighted", scores=config.scores)
    measured = caster.soft_cast(maps) / caster.max_range_m
    given = torch.as_tensor(elsewhere_rays).to(measured.dtype).detach()
    if given.shape != measured.shape:
        raise ValueError(f"elsewhere_rays must be {tuple(measured.shape)}, not {tuple(given.shape)}")
    take = torch.from_numpy(~caster.in_view).expand_as(measured)
    if elsewhere is not None:
        take = take | torch.as_tensor(np.asarray(elsewhere), dtype=torch.bool)
    return torch.where(take, given, measured)


class SoftOracleOutput(NamedTuple):
    rays: torch.Tensor  # (N, R) normalised
    logits: torch.Tensor  # (N, C, H, W): the segmenter's, for a loss on the masks beside the one on the rays


class SoftOracle(nn.Module):
    """A segmenter and the soft reduce and cast as one module: frames (N, F, H, W) → rays (N, R).

    The segmenter is any module whose output has ``logits`` (N, C, H, W), as SegNet's does.
    """

    def __init__(self, segmenter: nn.Module, camera: CameraConfig, angles_deg, max_range_m: float = 200.0,
                 config: OracleConfig = OracleConfig()) -> None:
        super().__init__()
        self.segmenter = segmenter
        self.config = config
        self.caster = soft_caster(camera, angles_deg, max_range_m, config)

    def forward(self, frames: torch.Tensor, elsewhere_rays: torch.Tensor,
                elsewhere: torch.Tensor | np.ndarray | None = None) -> SoftOracleOutput:
        """Rays of ``frames``; ``elsewhere_rays`` and ``elsewhere`` as :func:`soft_rays` takes them."""
        logits = self.segmenter(frames).logits
        rays = soft_rays(torch.softmax(logits, 1), self.caster, self.config, elsewhere_rays, elsewhere)
        return SoftOracleOutput(rays, logits)
