"""The traced forward passes (the rollouts' and a driver's) give the eager numbers bit for bit."""

import pickle
from dataclasses import replace

import numpy as np
import pytest
import torch
from stable_baselines3.common.policies import ActorCriticPolicy

from racing.agents.config import AgentConfig
from racing.agents.policy import RolloutPolicy, SonarAgent
from racing.agents.train import build_model, make_train_vec_env

TINY = AgentConfig(n_envs=4, procedural=True, procedural_tracks=3, seed=5, use_sde=True, sde_sample_freq=4,
                   mirror_symmetric=True, ray_features="log", train_tracks=())


@pytest.mark.parametrize("layout", [dict(), dict(mirror_symmetric=False), dict(use_sde=False),
                                    dict(use_sde=False, mirror_symmetric=False, ray_features="linear")])
def test_traced_forward_gives_the_library_forward_bit_for_bit(layout):
    config = replace(TINY, **layout)
    vec_env = make_train_vec_env(config)
    policy = build_model(config, vec_env).policy
    vec_env.close()
    assert isinstance(policy, RolloutPolicy)
    observations = torch.rand(4, policy.observation_space.shape[0], generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        for _ in range(2):  # the first call traces: it must not draw the rollout's noise
            if config.use_sde:
                policy.reset_noise(4)
            torch.manual_seed(7)
            expected = ActorCriticPolicy.forward(policy, observations)
            torch.manual_seed(7)
            got = policy(observations)
            for a, b in zip(expected, got):
                assert torch.equal(a, b)
        policy.log_std.add_(0.5)  # an update changes the parameters in place: the graph shares them
        if config.use_sde:
            policy.reset_noise(4)
        torch.manual_seed(7)
        expected = ActorCriticPolicy.forward(policy, observations)
        torch.manual_seed(7)
        assert all(torch.equal(a, b) for a, b in zip(expected, policy(observations)))
    assert "_traced_rollout_step" in policy.__dict__
    assert not any("traced" in name for name in policy.state_dict())


def test_driver_actions_are_the_clipped_action_mean_bit_for_bit_and_pickle_after_tracing():
    config = replace(TINY, use_sde=False)
    vec_env = make_train_vec_env(config)
    policy = build_model(config, vec_env).policy
    vec_env.close()
    agent = SonarAgent(policy, config.env)
    observations = np.random.default_rng(1).uniform(-0.2, 1.2, (6, policy.observation_space.shape[0]))
    for rows in (6, 1, 6):  # traced on the first call, then any batch size
        with torch.no_grad():
            mean = agent.action_mean(torch.as_tensor(observations[:rows], dtype=torch.float32))
        expected = torch.clamp(mean, agent._low, agent._high).numpy()
        assert np.array_equal(agent.actions(observations[:rows]), expected)
    assert np.abs(agent.actions(observations)[:, 1]).max() < 0.5
    with torch.no_grad():
        policy.action_net.linear.bias.add_(5.0)  # the throttle past its bound: the graph sees the change
    assert np.array_equal(agent.actions(observations)[:, 1], np.ones(6, dtype=np.float32))
    copy = pickle.loads(pickle.dumps(agent))
    assert np.array_equal(copy.actions(observations), agent.actions(observations))
