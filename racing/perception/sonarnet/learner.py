"""The perception side of coupled training: its own CNN, optimiser and learning rate.

It never sees the agent. It predicts rays from frames, and it is handed back a gradient
``g = ∂L_RL/∂ŷ`` for those predictions; it then minimises ``Σ g · ŷ`` with ``g`` held
constant (the paper's Eq. 2), which gives its parameters exactly ``∂L_RL/∂θ = g · ∂ŷ/∂θ``.
Batch-norm statistics stay frozen (eval mode), so the rays it predicts for a batch are the
same in the rollout, in the agent's loss and in its own update.

Optionally (``supervised_weight > 0``) it also minimises ``w · mean((ŷ − y)²)`` against the true
rays ``y`` the simulator measured for the same frames: the rollouts are driven from pixels, so
these are the states the pixel pipeline itself reaches (as in DAgger), which the offline
dataset, driven by the sonar agent, under-samples. The true rays come from the environment,
not from the agent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from racing.configuration import check_fields, non_negative, positive
from racing.perception.sonarnet.model import SonarNet


@dataclass(frozen=True)
class PerceptionUpdateConfig:
    learning_rate: float = 1e-5  # the CNN's own, separate from the agent's
    max_grad_norm: float = 1.0
    supervised_weight: float = 0.0  # of the L2 loss to the true rays; 0 is the paper's Eq. 2 alone

    def __post_init__(self) -> None:
        check_fields(self)
        positive(self, "max_grad_norm")
        non_negative(self, "learning_rate", "supervised_weight")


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

    def update(self, rays_grad: torch.Tensor, true_rays: torch.Tensor | None = None) -> dict:
        """One step on ``Σ g · ŷ`` (g constant) for the last :meth:`predict_for_update`, plus the
        supervised term when configured (it needs ``true_rays``). Returns the gradient norm
        before clipping and the MSE to the true rays (None without them). The first term's
        gradient in θ is the hand-off's chain rule, g · ∂ŷ/∂θ."""
        rays, self._pending = self._pending, None
        if rays is None:
            raise ValueError("update() needs a predict_for_update() first")
        if rays.shape != rays_grad.shape:
            raise ValueError(f"gradient of shape {tuple(rays_grad.shape)} for predictions of shape {tuple(rays.shape)}")
        if true_rays is not None and true_rays.shape != rays.shape:
            raise ValueError(f"true rays of shape {tuple(true_rays.shape)} for predictions of shape {tuple(rays.shape)}")
        if self.config.supervised_weight > 0 and true_rays is None:
            raise ValueError("supervised_weight > 0 needs the true rays of the frames")
        loss = (rays_grad.detach() * rays).sum()
        mse = None
        if true_rays is not None:
            squared_error = ((rays - true_rays.detach()) ** 2).mean()
            mse = float(squared_error.detach())
            if self.config.supervised_weight > 0:
                loss = loss + self.config.supervised_weight * squared_error
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.config.max_grad_norm)
        self.optimizer.step()
        return {"grad_norm": float(norm), "mse": mse}
