"""What crosses the module boundary in coupled training, and nothing else.

Forward, perception → agent: :class:`PredictedRays`, the CNN's rays for a batch (detached: the
agent cannot reach into the CNN's graph). Backward, agent → perception: :class:`RaysGradient`,
``∂L_RL/∂ŷ`` for exactly those rays. Both check their shapes and values when built.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


def _check(name: str, tensor: torch.Tensor) -> None:
    if not isinstance(tensor, torch.Tensor) or tensor.dim() != 2 or tensor.dtype != torch.float32:
        raise ValueError(f"{name} must be a float32 tensor (batch, rays), not "
                         f"{getattr(tensor, 'dtype', type(tensor).__name__)}{list(getattr(tensor, 'shape', []))}")
    if not bool(torch.isfinite(tensor).all()):
        raise ValueError(f"{name} has NaN or infinite values")


@dataclass(frozen=True)
class PredictedRays:
    rays: torch.Tensor  # (N, R), normalised ranges in [0, 1]

    def __post_init__(self) -> None:
        _check("PredictedRays.rays", self.rays)
        if self.rays.requires_grad:
            raise ValueError("PredictedRays.rays must be detached from the CNN's graph")

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.rays.shape)


@dataclass(frozen=True)
class RaysGradient:
    d_loss_d_rays: torch.Tensor  # (N, R): ∂L_RL/∂ŷ

    def __post_init__(self) -> None:
        _check("RaysGradient.d_loss_d_rays", self.d_loss_d_rays)

    def check_matches(self, sent: PredictedRays) -> None:
        if tuple(self.d_loss_d_rays.shape) != sent.shape:
            raise ValueError(f"gradient of shape {tuple(self.d_loss_d_rays.shape)} for rays of shape {sent.shape}")
