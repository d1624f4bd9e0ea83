import numpy as np
import pytest
import torch

from racing.agents.policy import SonarAgent
from racing.evaluation.rollout import EpisodeCap, evaluate
from racing.shipped import SONAR_AGENT


@pytest.mark.slow
@pytest.mark.parametrize("track", ["meadow", "norisring"])  # the dev track, and the hardest test track's hairpins
def test_shipped_agent_laps(track):
    agent = SonarAgent.load(SONAR_AGENT)
    assert agent.metadata["env"]["observation"] == "sonar" and agent.num_rays == 19
    result, = evaluate(lambda: agent, [track], episodes=1, seed=0, cap=EpisodeCap(max_laps=1), workers=1,
                       progress=False)
    assert result.end == "lap_limit" and result.laps == 1, result


@pytest.mark.slow
def test_action_jacobian_matches_finite_differences():
    agent = SonarAgent.load(SONAR_AGENT)
    rng = np.random.default_rng(0)
    observations = np.concatenate([rng.uniform(0.05, 1.0, (4, 19)), rng.uniform(0.0, 0.8, (4, 2))], axis=1)
    jacobian = agent.action_jacobian(observations)
    assert jacobian.shape == (4, 2, 21)
    step = 1e-4  # small enough not to straddle a leaky-ReLU kink, large against float32 rounding
    for i in (0, 9, 18):
        plus, minus = observations.copy(), observations.copy()
        plus[:, i] += step
        minus[:, i] -= step
        with torch.no_grad():
            diff = (agent.action_mean(torch.as_tensor(plus, dtype=torch.float32))
                    - agent.action_mean(torch.as_tensor(minus, dtype=torch.float32))).numpy() / (2 * step)
        np.testing.assert_allclose(jacobian[:, :, i], diff, rtol=2e-2, atol=2e-3)
