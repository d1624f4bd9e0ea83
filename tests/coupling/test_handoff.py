"""The coupled step's hand-off: the CNN's parameters get exactly the end-to-end gradient."""

import numpy as np
import pytest
import torch

from racing.agents.learner import AgentLearner, AgentUpdateConfig
from racing.coupling.coupled import CoupledConfig, coupled_step
from racing.coupling.perception_sides import RayCNNSide
from racing.coupling.messages import PredictedRays, RaysGradient
from racing.configuration import ConfigError, from_dict
from racing.perception.sonarnet.learner import PerceptionLearner, PerceptionUpdateConfig
from racing.perception.sonarnet.model import SonarNet, SonarNetConfig
from racing.shipped import RAY_CNN_AGENT



@pytest.fixture
def batch():
    rng = np.random.default_rng(0)
    n = 12
    frames = rng.integers(0, 256, (n, 3, 64, 64), dtype=np.uint8)
    measured = np.zeros((n, 21), dtype=np.float32)
    measured[:, 19] = rng.uniform(0.2, 0.8, n)
    measured[:, 20] = rng.normal(0.0, 0.02, n)
    advantages = torch.as_tensor(rng.normal(size=n), dtype=torch.float32)
    returns = torch.as_tensor(rng.normal(size=n), dtype=torch.float32)
    return frames, measured, advantages, returns


def _sides(differentiable_exploration: bool = False):
    """A small CNN and the pixel pipeline's agent, both with learning rate 0 (so gradients can be compared).

    A fresh CNN's batch-norm biases are exactly 0, and unpooling fills maps with exact zeros: its
    leaky ReLUs would sit on their kink, where finite differences and autograd disagree. Random
    biases and statistics, as a trained CNN has, keep them off it. SB3's gSDE detaches the
    features that scale its noise; ``differentiable_exploration`` keeps them in the graph, so
    the loss is one differentiable function of the pixels for the finite-difference check.
    """
    torch.manual_seed(0)
    model = SonarNet(SonarNetConfig(encoder_channels=(8, 16, 32, 64), bottleneck_channels=64))
    for module in model.modules():
        if isinstance(module, torch.nn.BatchNorm2d):
            torch.nn.init.uniform_(module.bias, -0.5, 0.5)
            module.running_var.uniform_(0.5, 2.0)
    # max_grad_norm 1e30: no clipping
    perception = PerceptionLearner(model, PerceptionUpdateConfig(learning_rate=0.0, max_grad_norm=1e30))
    agent = AgentLearner(RAY_CNN_AGENT, AgentUpdateConfig(learning_rate=0.0))
    agent.policy.action_dist.learn_features = differentiable_exploration
    return agent, perception


def _rollout(agent, perception, frames, measured):
    """Actions sampled from the policy, as in a rollout, and old log-probabilities near theirs."""
    torch.manual_seed(2)
    agent.reset_noise(len(frames))
    obs = torch.cat([perception.predict(frames), torch.as_tensor(measured[:, 19:])], 1)
    actions, _, log_probs, _ = agent.sample(obs)
    # ratios near, not at, 1: inside the clip range, away from its kinks
    return torch.as_tensor(actions), torch.as_tensor(log_probs) + 0.05


def _end_to_end_loss(agent, perception, frames, measured, actions, old, advantages, returns):
    rays = perception.model(torch.from_numpy(frames))  # one graph from pixels to the agent's loss
    obs = torch.cat([rays, torch.as_tensor(measured[:, 19:])], 1)
    return agent.losses(obs, actions, old, advantages, returns)["policy"]


@pytest.mark.slow
def test_handoff_gradient_equals_end_to_end_autograd_and_finite_differences(batch):
    frames, measured, advantages, returns = batch
    agent, perception = _sides(differentiable_exploration=True)
    actions, old = _rollout(agent, perception, frames, measured)
    params = list(perception.model.parameters())

    coupled_step(agent, RayCNNSide(perception), frames, measured, actions, old, advantages, returns)
    handed_off = [p.grad.clone() for p in params]
    assert sum(float(g.abs().sum()) for g in handed_off) > 0

    loss = _end_to_end_loss(agent, perception, frames, measured, actions, old, advantages, returns)
    end_to_end = torch.autograd.grad(loss, params)
    for a, b in zip(handed_off, end_to_end):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-8)

    # finite differences: along the gradient, and on the five single weights it is largest in
    flat = torch.cat([g.flatten() for g in end_to_end])
    directions = [flat / flat.norm()]
    for index in torch.topk(flat.abs(), 5).indices:
        unit = torch.zeros_like(flat)
        unit[index] = 1.0
        directions.append(unit)
    originals = [p.detach().clone() for p in params]

    def loss_at(direction: torch.Tensor, shift: float) -> float:
        offset = 0
        with torch.no_grad():
            for p, original in zip(params, originals):
                p.copy_(original + shift * direction[offset:offset + p.numel()].view_as(p))
                offset += p.numel()
            return float(_end_to_end_loss(agent, perception, frames, measured, actions, old, advantages, returns))

    eps = 1e-3
    for direction in directions:
        numeric = (loss_at(direction, eps) - loss_at(direction, -eps)) / (2 * eps)
        assert numeric == pytest.approx(float(flat @ direction), rel=2e-2, abs=1e-4)
    loss_at(directions[0], 0.0)


@pytest.mark.slow
def test_supervised_term_adds_the_l2_gradient_to_the_rays_to_the_handoff(batch):
    frames, measured, advantages, returns = batch
    measured = measured.copy()
    measured[:, :19] = np.random.default_rng(3).uniform(0.0, 1.0, (len(frames), 19))  # the true rays
    weight = 7.0
    agent, perception = _sides()
    perception.config = PerceptionUpdateConfig(learning_rate=0.0, max_grad_norm=1e30, supervised_weight=weight)
    actions, old = _rollout(agent, perception, frames, measured)
    params = list(perception.model.parameters())

    stats = coupled_step(agent, RayCNNSide(perception), frames, measured, actions, old, advantages, returns)
    handed_off = [p.grad.clone() for p in params]

    rays = perception.model(torch.from_numpy(frames))
    mse = ((rays - torch.as_tensor(measured[:, :19])) ** 2).mean()
    loss = _end_to_end_loss(agent, perception, frames, measured, actions, old, advantages, returns) + weight * mse
    for a, b in zip(handed_off, torch.autograd.grad(loss, params)):  # two terms summed: float32 rounding
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-7)
    assert stats["cnn_mse"] == pytest.approx(mse.item(), rel=1e-5)


def test_supervised_term_needs_true_rays_and_a_non_negative_weight():
    with pytest.raises(ConfigError, match="^supervised_weight: must be at least 0, not -1.0"):
        PerceptionUpdateConfig(supervised_weight=-1.0)
    for weight in (float("inf"), float("nan")):
        with pytest.raises(ConfigError, match="^supervised_weight: must be a finite number"):
            PerceptionUpdateConfig(supervised_weight=weight)
    with pytest.raises(ConfigError, match="^agent.learning_rate: must be a finite number, not inf"):
        from_dict(CoupledConfig, {"agent": {"learning_rate": float("inf")}})
    model = SonarNet(SonarNetConfig(encoder_channels=(8, 16, 32, 64), bottleneck_channels=64))
    perception = PerceptionLearner(model, PerceptionUpdateConfig(supervised_weight=1.0))
    frames = np.zeros((2, 3, 64, 64), dtype=np.uint8)
    rays = perception.predict_for_update(frames)
    with pytest.raises(ValueError, match="needs the true rays"):
        perception.update(torch.zeros_like(rays))
    perception.predict_for_update(frames)
    with pytest.raises(ValueError, match=r"true rays of shape \(2, 18\)"):
        perception.update(torch.zeros_like(rays), torch.zeros(2, 18))


def test_each_side_updates_only_its_own_parameters(batch):
    frames, measured, advantages, returns = batch
    agent, perception = _sides()
    agent.optimizer.param_groups[0]["lr"] = 1e-3
    actions, old = _rollout(agent, perception, frames, measured)
    cnn_before = [p.detach().clone() for p in perception.model.parameters()]
    agent_before = [p.detach().clone() for p in agent.policy.parameters()]
    coupled_step(agent, RayCNNSide(perception), frames, measured, actions, old, advantages, returns)
    assert all(torch.equal(a, b) for a, b in zip(cnn_before, perception.model.parameters()))  # its lr is 0
    assert any(not torch.equal(a, b) for a, b in zip(agent_before, agent.policy.parameters()))


def test_messages_check_shapes_and_values():
    rays = torch.rand(4, 19)
    sent = PredictedRays(rays)
    with pytest.raises(ValueError, match="detached"):
        PredictedRays(rays.clone().requires_grad_(True))
    with pytest.raises(ValueError, match=r"float32 tensor \(batch, rays\)"):
        PredictedRays(torch.rand(4, 19, 1))
    with pytest.raises(ValueError, match="NaN"):
        RaysGradient(torch.full((4, 19), float("nan")))
    with pytest.raises(ValueError, match=r"gradient of shape \(4, 18\) for rays of shape \(4, 19\)"):
        RaysGradient(torch.zeros(4, 18)).check_matches(sent)
