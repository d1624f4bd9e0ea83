"""The perception side of coupled training for a segmenter: its own SegNet, optimiser and learning rate.

As :mod:`racing.perception.sonarnet.learner` does for the ray CNN, it never sees the agent: it
sends rays and is handed back ``g = ∂L_RL/∂ŷ`` for them, and minimises ``Σ g · ŷ`` with ``g``
held constant (the paper's Eq. 2). Its rays are the soft Oracle's
(:class:`~racing.perception.oracle.soft.SoftOracle`): segmenter → softmax → weighted reduce →
soft cast, so ``g`` reaches the segmenter's weights through every ray the camera sees. The rays
out of view come from elsewhere (the bird's-eye memory) and pass on no gradient. Batch-norm
statistics stay frozen (eval mode), so the rays of a batch are the same in the rollout, in the
agent's loss and in this update.

A gradient through 19 rays says little about most pixels, so, unless ``supervised_weight`` is
0, it also minimises ``w · CE(logits, masks)`` against the true masks of the same frames (the
env's ``info["segmentation"]``, surface classes, as ``racing collect`` stores them): the
segmentation loss it was trained with, which keeps it from drifting to whatever map makes the
rays the agent likes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F

from racing.configuration import check_fields, non_negative, positive
from racing.perception.oracle.rays import OracleConfig
from racing.perception.oracle.soft import SoftOracle, SoftOracleOutput
from racing.perception.segmentation.model import SegNet
from racing.sim.sensors import CameraConfig


@dataclass(frozen=True)
class SegmenterUpdateConfig:
    learning_rate: float = 1e-5  # the segmenter's own, separate from the agent's
    weight_decay: float = 0.0  # AdamW's, decoupled from the gradient
    max_grad_norm: float = 1.0
    supervised_weight: float = 1.0  # of the cross-entropy to the true masks; 0 is the paper's Eq. 2 alone
    # the scores, smoothing and ray casting; its reduce mode is the hard Oracle's (the memory, the
    # driver), while the soft rays always take the weighted mode, the one with a gradient
    oracle: OracleConfig = field(default_factory=OracleConfig)

    def __post_init__(self) -> None:
        check_fields(self)
        positive(self, "max_grad_norm")
        non_negative(self, "learning_rate", "weight_decay", "supervised_weight")


def _frames(frames: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(frames))


class SegmenterLearner:
    """``elsewhere_rays`` (N, R) normalised: the readings of the rays the camera does not
    measure (and ``elsewhere`` (N, R) bool, any in view that the caller takes from there too,
    such as the hard cast's open rays); see :func:`~racing.perception.oracle.soft.soft_rays`."""

    def __init__(self, model: SegNet, camera: CameraConfig, angles_deg, max_range_m: float,
                 config: SegmenterUpdateConfig = SegmenterUpdateConfig()) -> None:
        self.model = model.eval()
        self.config = config
        self.oracle = SoftOracle(model, camera, angles_deg, max_range_m, config.oracle)
        self.optimizer = torch.optim.AdamW(model.parameters(), lr=config.learning_rate,
                                           weight_decay=config.weight_decay)
        self._pending: SoftOracleOutput | None = None

    def predict(self, frames: np.ndarray, elsewhere_rays, elsewhere=None) -> torch.Tensor:
        """Rays (N, R) for stacked frames (N, 3, 64, 64), without gradients."""
        with torch.no_grad():
            return self.oracle(_frames(frames), elsewhere_rays, elsewhere).rays

    def predict_for_update(self, frames: np.ndarray, elsewhere_rays, elsewhere=None) -> torch.Tensor:
        """Rays for ``frames``, detached for sending; the graph stays here for :meth:`update`."""
        self._pending = self.oracle(_frames(frames), elsewhere_rays, elsewhere)
        return self._pending.rays.detach()

    def update(self, rays_grad: torch.Tensor, true_masks: np.ndarray | None = None) -> dict:
        """One step on ``Σ g · ŷ`` (g constant) for the last :meth:`predict_for_update`, plus the
        supervised term when configured (it needs ``true_masks`` (N, H, W), surface classes).
        Returns the gradient norm before clipping and the cross-entropy to the true masks (None
        without them)."""
        pending, self._pending = self._pending, None
        if pending is None:
            raise ValueError("update() needs a predict_for_update() first")
        rays, logits = pending
        if rays.shape != rays_grad.shape:
            raise ValueError(f"gradient of shape {tuple(rays_grad.shape)} for predictions of shape {tuple(rays.shape)}")
        if self.config.supervised_weight > 0 and true_masks is None:
            raise ValueError("supervised_weight > 0 needs the true masks of the frames")
        loss = (rays_grad.detach().to(rays.dtype) * rays).sum()
        cross_entropy = None
        if true_masks is not None:
            masks = torch.as_tensor(np.asarray(true_masks), dtype=torch.long)
            if masks.shape != (logits.shape[0], *logits.shape[2:]):
                raise ValueError(f"true masks of shape {tuple(masks.shape)} for frames segmented as "
                                 f"{(logits.shape[0], *logits.shape[2:])}")
            term = F.cross_entropy(logits, masks)
            cross_entropy = float(term.detach())
            if self.config.supervised_weight > 0:
                loss = loss + self.config.supervised_weight * term
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.config.max_grad_norm)
        self.optimizer.step()
        return {"grad_norm": float(norm), "cross_entropy": cross_entropy}
