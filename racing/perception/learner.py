"""The perception side of coupled training: its own CNN, optimiser and learning rate.

It never sees the agent. It predicts rays from frames, and it is handed back a gradient
``g = ∂L_RL/∂ŷ`` for those predictions; it then minimises ``Σ g · ŷ`` with ``g`` held
constant (the paper's Eq. 2), which gives its parameters exactly ``∂L_RL/∂θ = g · ∂ŷ/∂θ``.
Batch-norm statistics stay frozen (eval mode), so the rays it predicts for a batch are the
same in the rollout, in the agent's loss and in its own update.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from racing.perception.model import SonarNet


@dataclass(frozen=True)
class PerceptionUpdateConfig:
    learning_rate: float = 1e-5  # the CNN's own, separate from the agent's
    max_grad_norm: float = 1.0


class PerceptionLearner:
    def __init__(self, model: SonarNet, config: PerceptionUpdateConfig = PerceptionUpdateConfig()) -> None:
        self.model = model.eval()
        self.config = config
        self.optimizer = torch.optim.Adam(model.parameters(), lr=config.learning_rate)
        self._pending: torch.Tensor | None = None

    def predict(self, frames: np.ndarray) -> torch.Tensor:
        """Rays (N, R) for stacked frames (N, 3, 64, 64), without gradients."""
        with torch.no_grad():
            return self.model(torch.from_numpy(np.ascontiguousarray(frames)))

    def predict_for_update(self, frames: np.ndarray) -> torch.Tensor:
        """Rays for ``frames``, detached for sending; the graph stays here for :meth:`update`."""
        self._pending = self.model(torch.from_numpy(np.ascontiguousarray(frames)))
        return self._pending.detach()

    def update(self, rays_grad: torch.Tensor) -> float:
        """One step on ``Σ g · ŷ`` (g constant) for the last :meth:`predict_for_update`; the
        gradient norm before clipping. Its gradient in θ is the hand-off's chain rule, g · ∂ŷ/∂θ."""
        rays, self._pending = self._pending, None
        if rays is None:
            raise ValueError("update() needs a predict_for_update() first")
        if rays.shape != rays_grad.shape:
            raise ValueError(f"gradient of shape {tuple(rays_grad.shape)} for predictions of shape {tuple(rays.shape)}")
        loss = (rays_grad.detach() * rays).sum()
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.config.max_grad_norm)
        self.optimizer.step()
        return float(norm)
