"""The agent's side of coupled training: its own policy, optimiser, learning rate and loss.

It never sees frames or the CNN. It is given observations as a tensor (the predicted rays and
the measured speed), computes PPO's clipped policy-gradient loss on them, updates its own
parameters, and returns ∂(policy loss)/∂(observation): the gradient the coupling code hands to
the perception side.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from racing.agents.checkpoint import read_checkpoint, restore_weights, save_checkpoint
from racing.agents.policy import SonarAgent, policy_class, policy_kwargs
from racing.agents.train import ALGORITHM_CLASSES, hyperparameters
from racing.configuration import check_fields, non_negative, positive


def load_model(path: str | Path):
    """A checkpoint's algorithm, rebuilt from its ``racing.json`` without an env (for updates and
    saving, not for ``learn``), its weights and optimiser state read weights-only; with its
    metadata and config."""
    metadata, config, observation_space, action_space = read_checkpoint(path)
    model = ALGORITHM_CLASSES[config.algorithm](
        policy=policy_class(config), env=None, policy_kwargs=policy_kwargs(config), use_sde=config.use_sde,
        seed=config.seed, device="cpu", verbose=0, _init_setup_model=False, **hyperparameters(config))
    # what stable-baselines3's own load sets before building, here from racing.json
    model.observation_space, model.action_space, model.n_envs = observation_space, action_space, 1
    model._setup_model()
    restore_weights(model, path, metadata)
    return model, metadata, config


@dataclass(frozen=True)
class AgentUpdateConfig:
    learning_rate: float = 1e-4  # the agent's own, separate from the CNN's
    clip_range: float = 0.2
    vf_coef: float = 0.5
    ent_coef: float = 0.0
    max_grad_norm: float = 0.5

    def __post_init__(self) -> None:
        check_fields(self)
        positive(self, "clip_range", "max_grad_norm")
        non_negative(self, "learning_rate", "vf_coef", "ent_coef")


@dataclass(frozen=True)
class AgentUpdate:
    """One minibatch update: the losses, and ∂(policy loss)/∂(observations) (N, D)."""

    policy_loss: float
    value_loss: float
    approx_kl: float
    observation_grad: torch.Tensor


class AgentLearner:
    """A sonar agent checkpoint, loaded for further policy-gradient training."""

    def __init__(self, path: str | Path, config: AgentUpdateConfig = AgentUpdateConfig()) -> None:
        self.model, self.metadata, self.agent_config = load_model(path)
        self.policy = self.model.policy
        self.config = config
        self.optimizer = torch.optim.Adam(self.policy.parameters(), lr=config.learning_rate, eps=1e-5)
        stats = self.metadata.get("reward_normalization")
        # rewards in the units the critic learned: VecNormalize divided them by the return std
        self.reward_scale = 1.0 / float(np.sqrt(stats["var"] + 1e-8)) if stats else 1.0
        self.gamma = self.agent_config.gamma
        self.gae_lambda = self.agent_config.gae_lambda
        self.num_timesteps = int(self.metadata.get("num_timesteps", 0))

    def driver(self) -> SonarAgent:
        """The current policy as a deterministic driver (it shares the parameters)."""
        return SonarAgent(self.policy, self.agent_config.env, self.metadata)

    def reset_noise(self, n_envs: int) -> None:
        """Draw new gSDE exploration noise (no-op without gSDE)."""
        if self.policy.use_sde:
            self.policy.reset_noise(n_envs)

    def sample(self, observations: torch.Tensor) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Stochastic actions, values, log-probabilities, and the actions clipped for the env; no gradients."""
        self.policy.set_training_mode(False)
        with torch.no_grad():
            actions, values, log_probs = self.policy(observations)
        actions = actions.numpy()
        low, high = self.policy.action_space.low, self.policy.action_space.high
        return actions, values.flatten().numpy(), log_probs.numpy(), np.clip(actions, low, high)

    def values(self, observations: torch.Tensor) -> np.ndarray:
        with torch.no_grad():
            return self.policy.predict_values(observations).flatten().numpy()

    def losses(self, observations: torch.Tensor, actions: torch.Tensor, old_log_probs: torch.Tensor,
               advantages: torch.Tensor, returns: torch.Tensor) -> dict[str, torch.Tensor]:
        """PPO's clipped policy loss, value loss and entropy loss on a minibatch, differentiable."""
        c = self.config
        values, log_probs, entropy = self.policy.evaluate_actions(observations, actions)
        advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
        ratio = torch.exp(log_probs - old_log_probs)
        policy = -torch.min(advantages * ratio, advantages * torch.clamp(ratio, 1 - c.clip_range, 1 + c.clip_range)).mean()
        value = torch.nn.functional.mse_loss(returns, values.flatten())
        entropy_loss = -torch.mean(entropy) if entropy is not None else torch.mean(log_probs)
        return {"policy": policy, "value": value, "entropy": entropy_loss, "ratio": ratio}

    def update(self, observations: torch.Tensor, actions: torch.Tensor, old_log_probs: torch.Tensor,
               advantages: torch.Tensor, returns: torch.Tensor) -> AgentUpdate:
        """One PPO step on a minibatch; ``observations`` is a leaf tensor that requires grad.

        The gradient returned is the policy-gradient loss's alone: the critic's loss trains the
        critic, and is not asked of the perception side.
        """
        if not observations.requires_grad:
            raise ValueError("observations must require grad: their gradient is the hand-off")
        c = self.config
        losses = self.losses(observations, actions, old_log_probs, advantages, returns)
        observation_grad, = torch.autograd.grad(losses["policy"], observations, retain_graph=True)
        loss = losses["policy"] + c.vf_coef * losses["value"] + c.ent_coef * losses["entropy"]
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.policy.parameters(), c.max_grad_norm)
        self.optimizer.step()
        with torch.no_grad():
            ratio = losses["ratio"]
            approx_kl = float(((ratio - 1) - torch.log(ratio)).mean())
        return AgentUpdate(float(losses["policy"].detach()), float(losses["value"].detach()), approx_kl,
                           observation_grad.detach())

    def save(self, path: str | Path, steps: int, extra: dict) -> Path:
        """The agent checkpoint format of ``train-agent``, with the coupled training recorded."""
        self.model.num_timesteps = self.num_timesteps + steps
        metadata = {**self.metadata, "num_timesteps": int(self.model.num_timesteps), **extra}
        return save_checkpoint(self.model, path, metadata)
