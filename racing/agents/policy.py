"""A trained sonar agent as a driver: deterministic actions, and a differentiable action mean."""

from __future__ import annotations

import math
from functools import partial
from pathlib import Path

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.distributions import DiagGaussianDistribution, StateDependentNoiseDistribution
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, MlpExtractor
from torch import nn

from racing.agents.checkpoint import CheckpointError, load_policy_weights, read_checkpoint
from racing.agents.config import AgentConfig
from racing.envs.track_env import TrackEnvConfig, sonar_mirror
from racing.sim.sensors import ray_angles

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


class MirrorPairFeatures(BaseFeaturesExtractor):
    """The features of the observation and of its mirror image side by side, ``[φ(o), φ(M o)]``.

    ``M`` reverses the rays (their angles are symmetric about the heading) and negates the
    lateral speed, and with ``include_pose`` the angle and the lateral position: the
    observation the mirror-image track would give. ``φ`` is the identity or, with
    ``log_rays``, :class:`LogRangeFeatures`.
    """

    def __init__(self, observation_space: spaces.Box, n_rays: int, include_pose: bool, log_rays: bool) -> None:
        size = int(observation_space.shape[0])
        super().__init__(observation_space, features_dim=2 * (size + n_rays if log_rays else size))
        self.single = LogRangeFeatures(observation_space, n_rays) if log_rays else None
        order, sign = sonar_mirror(n_rays, include_pose)
        self.register_buffer("order", torch.as_tensor(order))
        self.register_buffer("sign", torch.as_tensor(sign))

    def _features(self, observations: torch.Tensor) -> torch.Tensor:
        return observations if self.single is None else self.single(observations)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        mirrored = observations[:, self.order] * self.sign
        return torch.cat([self._features(observations), self._features(mirrored)], dim=1)


class MirrorPairMlpExtractor(MlpExtractor):
    """The actor MLP applied to both halves of :class:`MirrorPairFeatures` with the same weights
    (its latent is the pair); the critic MLP sees the observation's own half only."""

    def __init__(self, feature_dim: int, net_arch, activation_fn, device) -> None:
        super().__init__(feature_dim // 2, net_arch=net_arch, activation_fn=activation_fn, device=device)
        self.latent_dim_pi = 2 * self.latent_dim_pi

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.forward_actor(features), self.forward_critic(features)

    def forward_actor(self, features: torch.Tensor) -> torch.Tensor:
        own, mirrored = features.chunk(2, dim=1)
        return torch.cat([self.policy_net(own), self.policy_net(mirrored)], dim=1)

    def forward_critic(self, features: torch.Tensor) -> torch.Tensor:
        return self.value_net(features.chunk(2, dim=1)[0])


class MirrorEquivariantHead(nn.Module):
    """Mean action ``½ (W h(o) + S W h(M o))``, with ``S`` negating the steering: the action in
    the mirror image is the mirror of the action, ``μ(M o) = S μ(o)``, for any weights."""

    def __init__(self, latent_dim: int, action_dim: int) -> None:
        super().__init__()
        self.linear = nn.Linear(latent_dim, action_dim)
        sign = torch.ones(action_dim)
        sign[0] = -1.0  # steering is the first component of every action layout
        self.register_buffer("sign", sign)

    def forward(self, latent: torch.Tensor) -> torch.Tensor:
        own, mirrored = latent.chunk(2, dim=1)
        return 0.5 * (self.linear(own) + self.sign * self.linear(mirrored))


class _RolloutStep(nn.Module):
    """The rollouts' forward pass of a Gaussian actor-critic, ``(observations, exploration
    matrices) → (actions, values, log-probabilities)``, as the ops stable-baselines3's
    ``forward`` runs, without its distribution objects, so that it can be traced. With a diagonal
    Gaussian the matrices are unused and the noise is drawn inside (a traced graph draws from
    the global generator as eager code does)."""

    def __init__(self, policy: ActorCriticPolicy) -> None:
        super().__init__()
        self.policy = policy
        self.state_dependent = isinstance(policy.action_dist, StateDependentNoiseDistribution)
        if self.state_dependent:
            self.epsilon = policy.action_dist.epsilon
            self.std_shape = (policy.action_dist.latent_sde_dim, policy.action_dist.action_dim)
        self.log_sqrt_2pi = math.log(math.sqrt(2 * math.pi))

    def forward(self, observations: torch.Tensor, exploration_matrices: torch.Tensor):
        p = self.policy
        latent_pi, latent_vf = p.mlp_extractor(p.extract_features(observations))
        values = p.value_net(latent_vf)
        mean = p.action_net(latent_pi)
        if self.state_dependent:  # StateDependentNoiseDistribution.proba_distribution, then sample
            std = torch.ones(self.std_shape) * torch.exp(p.log_std)
            scale = torch.sqrt(torch.mm(latent_pi ** 2, std ** 2) + self.epsilon)
            loc, scale = torch.broadcast_tensors(mean, scale)
            actions = loc + torch.bmm(latent_pi.unsqueeze(dim=1), exploration_matrices).squeeze(dim=1)
        else:  # DiagGaussianDistribution
            loc, scale = torch.broadcast_tensors(mean, torch.ones_like(mean) * p.log_std.exp())
            actions = torch.normal(loc, scale)
        # torch.distributions.Normal.log_prob, summed over the action's dimensions
        log_prob = -((actions - loc) ** 2) / (2 * scale ** 2) - scale.log() - self.log_sqrt_2pi
        return actions, values, log_prob.sum(dim=1)


class RolloutPolicy(ActorCriticPolicy):
    """stable-baselines3's actor-critic, whose rollout forward pass (sampled actions, no
    gradient) runs as one traced graph: the same ops, so the same numbers bit for bit, at less
    than half the time of its ~40 module calls and distribution objects (the forward of 8 envs
    took a fifth of a training step). The graph shares the policy's parameters, so updates reach it."""

    def forward(self, obs: torch.Tensor, deterministic: bool = False):
        if deterministic or torch.is_grad_enabled() or not self._traceable(len(obs)):
            return super().forward(obs, deterministic)
        if isinstance(self.action_dist, StateDependentNoiseDistribution):
            matrices = self.action_dist.exploration_matrices
        else:
            matrices = torch.empty(0)
        traced = self.__dict__.get("_traced_rollout_step")  # not a submodule: never in the state dict
        if traced is None:
            with torch.random.fork_rng(devices=[]):  # tracing runs the graph once: its draws are not the rollout's
                traced = torch.jit.trace(_RolloutStep(self), (obs, matrices), check_trace=False)
            self.__dict__["_traced_rollout_step"] = traced
        actions, values, log_prob = traced(obs, matrices)
        return actions.reshape((-1, *self.action_space.shape)), values, log_prob

    def _traceable(self, n_rows: int) -> bool:
        """A Gaussian policy, and with gSDE one exploration matrix per row (SB3 shares one
        matrix among all rows otherwise, a case the graph does not cover)."""
        if isinstance(self.action_dist, DiagGaussianDistribution):
            return True
        matrices = getattr(self.action_dist, "exploration_matrices", None)
        return (isinstance(self.action_dist, StateDependentNoiseDistribution) and matrices is not None
                and n_rows > 1 and len(matrices) == n_rows)


class MirrorSymmetricPolicy(RolloutPolicy):
    """An actor-critic whose actor is mirror-equivariant by construction: a left turn and its
    mirror-image right turn are driven by the same weights, so a skill learnt on one hand
    holds on the other. Use with :class:`MirrorPairFeatures`."""

    def _build_mlp_extractor(self) -> None:
        self.mlp_extractor = MirrorPairMlpExtractor(self.features_dim, net_arch=self.net_arch,
                                                    activation_fn=self.activation_fn, device=self.device)

    def _build(self, lr_schedule) -> None:
        super()._build(lr_schedule)
        self.action_net = MirrorEquivariantHead(self.mlp_extractor.latent_dim_pi // 2, get_action_dim(self.action_space))
        if self.ortho_init:
            self.action_net.apply(partial(self.init_weights, gain=0.01))
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)


def policy_class(config: AgentConfig) -> type[ActorCriticPolicy]:
    return MirrorSymmetricPolicy if config.mirror_symmetric else RolloutPolicy


def policy_kwargs(config: AgentConfig) -> dict:
    """The stable-baselines3 policy layout: separate actor and critic MLPs with leaky ReLU, fed
    the observation as it is or (``ray_features = "log"``) with :class:`LogRangeFeatures`;
    with ``mirror_symmetric``, the pair of it and its mirror image (:class:`MirrorPairFeatures`)."""
    sizes = list(config.hidden_sizes)
    kwargs = {"net_arch": {"pi": sizes, "vf": sizes}, "activation_fn": nn.LeakyReLU,
              "log_std_init": config.log_std_init}
    n_rays = len(ray_angles(config.env.ray_angles))
    if config.mirror_symmetric:
        kwargs.update(features_extractor_class=MirrorPairFeatures,
                      features_extractor_kwargs={"n_rays": n_rays, "include_pose": config.env.include_pose,
                                                 "log_rays": config.ray_features == "log"})
    elif config.ray_features == "log":
        kwargs.update(features_extractor_class=LogRangeFeatures, features_extractor_kwargs={"n_rays": n_rays})
    return kwargs


class _ClippedActionMean(nn.Module):
    """A :class:`SonarAgent`'s deterministic action, clipped to the action space (for tracing)."""

    def __init__(self, agent: "SonarAgent") -> None:
        super().__init__()
        self.policy = agent.policy  # a submodule: the graph uses its parameters, so in-place updates reach it
        self.action_mean = agent.action_mean
        self.register_buffer("low", agent._low)
        self.register_buffer("high", agent._high)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        return torch.clamp(self.action_mean(observations), self.low, self.high)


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
        self._traced_actions = None

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_traced_actions": None}  # a traced graph does not pickle: retraced on use

    @classmethod
    def load(cls, path: str | Path) -> "SonarAgent":
        """Load a checkpoint's policy for driving, reading weights only (no pickled objects)."""
        metadata, config, observation_space, action_space = read_checkpoint(path)
        try:
            # no orthogonal initialisation: the checkpoint's weights replace it
            policy = policy_class(config)(observation_space, action_space, lr_schedule=lambda _: 0.0,
                                          use_sde=config.use_sde, ortho_init=False, **policy_kwargs(config))
        except (TypeError, ValueError) as err:
            raise CheckpointError(f"{path}: its config does not build a policy: {err}") from None
        load_policy_weights(policy, path, "the recorded policy layout")
        return cls(policy, config.env, metadata)

    @property
    def num_timesteps(self) -> int:
        """Training steps behind these weights, from the checkpoint's metadata."""
        return int(self.metadata.get("num_timesteps", 0))

    @property
    def num_rays(self) -> int:
        return self.policy.observation_space.shape[0] - (4 if self.env_config.include_pose else 2)

    def action_mean(self, observations: torch.Tensor) -> torch.Tensor:
        """The policy's mean action for a batch of observations, differentiable in them."""
        features = self.policy.extract_features(observations, self.policy.pi_features_extractor)
        return self.policy.action_net(self.policy.mlp_extractor.forward_actor(features))

    def actions(self, observations: np.ndarray) -> np.ndarray:
        """Deterministic actions for a batch of observations, clipped to the action space: the
        same ops as :meth:`action_mean`, traced into one graph on the first call (a driver's
        step then pays one call, not the modules' Python)."""
        inputs = torch.as_tensor(np.asarray(observations, dtype=np.float32))
        with torch.no_grad():
            if self._traced_actions is None:
                self._traced_actions = torch.jit.trace(_ClippedActionMean(self), inputs, check_trace=False)
            return self._traced_actions(inputs).numpy()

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
