"""A trained sonar agent as a driver: deterministic actions, and a differentiable action mean."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from racing.agents.checkpoint import CheckpointError, read_metadata, read_policy_state, space_bounds
from racing.agents.config import AgentConfig, ConfigError
from racing.envs.track_env import TrackEnvConfig
from racing.sim.sensors import ray_angles

SHIPPED_AGENT = Path(__file__).resolve().parents[2] / "models" / "sonar-agent" / "agent.zip"


NEAREST_LOG_RANGE = 0.005  # 1 m of the 200 m range: nearer readings share its log feature


class LogRangeFeatures(BaseFeaturesExtractor):
    """The observation with the log of each ray reading appended, scaled to [-1, 0].

    A [0, 1] range spends its resolution on far walls; the log gives near ones (a hairpin's
    apex, the edge beside the car) as much. Parameter-free and differentiable, so the input
    stays the 19 normalised rays that a CNN can stand in for.
    """

    def __init__(self, observation_space: spaces.Box, n_rays: int) -> None:
        super().__init__(observation_space, features_dim=int(observation_space.shape[0]) + n_rays)
        self.n_rays = n_rays
        self.scale = float(-np.log(NEAREST_LOG_RANGE))

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        rays = observations[:, : self.n_rays].clamp_min(NEAREST_LOG_RANGE)
        return torch.cat([observations, torch.log(rays) / self.scale], dim=1)


def policy_kwargs(config: AgentConfig) -> dict:
    """The stable-baselines3 policy layout: separate actor and critic MLPs with leaky ReLU, fed
    the observation as it is or (``ray_features = "log"``) with :class:`LogRangeFeatures`."""
    sizes = list(config.hidden_sizes)
    kwargs = {"net_arch": {"pi": sizes, "vf": sizes}, "activation_fn": nn.LeakyReLU,
              "log_std_init": config.log_std_init}
    if config.ray_features == "log":
        kwargs.update(features_extractor_class=LogRangeFeatures,
                      features_extractor_kwargs={"n_rays": len(ray_angles(config.ray_angles))})
    return kwargs


class SonarAgent:
    """Drives from the sonar observation with a policy's deterministic (mean) action.

    ``env_config`` is the env the policy was trained in; an evaluation builds the same one.
    """

    observation = "sonar"

    def __init__(self, policy: ActorCriticPolicy, env_config: TrackEnvConfig, metadata: dict | None = None) -> None:
        self.policy = policy
        self.env_config = env_config
        self.metadata = metadata or {}
        self._low = torch.as_tensor(policy.action_space.low)
        self._high = torch.as_tensor(policy.action_space.high)

    @classmethod
    def load(cls, path: str | Path) -> "SonarAgent":
        """Load a checkpoint's policy for driving, reading weights only (no pickled objects)."""
        metadata = read_metadata(path)
        try:
            config = AgentConfig.from_dict(metadata["config"], f"{path}: config")
        except (KeyError, ConfigError) as err:
            raise CheckpointError(f"{path}: unusable training config: {err}") from None
        obs_low, obs_high = space_bounds(metadata, "observation_space")
        act_low, act_high = space_bounds(metadata, "action_space")
        policy = ActorCriticPolicy(spaces.Box(obs_low, obs_high, dtype=np.float32),
                                   spaces.Box(act_low, act_high, dtype=np.float32),
                                   lr_schedule=lambda _: 0.0, use_sde=config.use_sde, **policy_kwargs(config))
        try:
            policy.load_state_dict(read_policy_state(path))
        except RuntimeError as err:
            raise CheckpointError(f"{path}: weights do not fit the recorded policy layout: {err}") from None
        policy.set_training_mode(False)
        return cls(policy, config.env_config(), metadata)

    @property
    def num_rays(self) -> int:
        return self.policy.observation_space.shape[0] - (4 if self.env_config.include_pose else 2)

    def action_mean(self, observations: torch.Tensor) -> torch.Tensor:
        """The policy's mean action for a batch of observations, differentiable in them."""
        features = self.policy.extract_features(observations, self.policy.pi_features_extractor)
        return self.policy.action_net(self.policy.mlp_extractor.forward_actor(features))

    def actions(self, observations: np.ndarray) -> np.ndarray:
        """Deterministic actions for a batch of observations, clipped to the action space."""
        with torch.no_grad():
            mean = self.action_mean(torch.as_tensor(np.asarray(observations, dtype=np.float32)))
        return torch.clamp(mean, self._low, self._high).numpy()

    def action_jacobian(self, observations: np.ndarray) -> np.ndarray:
        """∂(mean action)/∂(observation) per row, (N, A, D): rows are independent, so one
        backward pass per action component gives every row's gradient."""
        inputs = torch.as_tensor(np.asarray(observations, dtype=np.float32)).requires_grad_(True)
        mean = self.action_mean(inputs)
        rows = [torch.autograd.grad(mean[:, a].sum(), inputs, retain_graph=a + 1 < mean.shape[1])[0]
                for a in range(mean.shape[1])]
        return torch.stack(rows, dim=1).numpy()

    def wrap_env(self, env):
        """The raw sonar env: this agent senses the true rays."""
        return env

    def reset(self) -> None:
        """Nothing to forget between episodes: the policy is memoryless."""

    def act(self, observation: np.ndarray, info: dict) -> np.ndarray:
        return self.actions(observation[None])[0]
