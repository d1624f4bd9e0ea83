import numpy as np
import pytest
import torch

from racing.envs.track_env import TrackEnv
from racing.perception.sonarnet.model import SonarNet
from racing.perception.sonarnet.wrapper import PerceivedSonar


@pytest.mark.slow
def test_the_agent_sees_predicted_rays_and_measured_speed():
    torch.manual_seed(0)
    model = SonarNet().eval()
    env = PerceivedSonar(TrackEnv("meadow", observation="both"), model)
    sonar_space = TrackEnv("meadow").observation_space
    assert env.observation_space == sonar_space
    obs, info = env.reset(seed=0)
    for _ in range(5):
        obs, _, _, _, info = env.step(np.array([0.0, 1.0], dtype=np.float32))
    assert obs.shape == (21,) and env.observation_space.contains(obs)
    assert info["frames"].shape == (3, 64, 64)
    with torch.no_grad():
        expected = model(torch.from_numpy(info["frames"][None]))[0].numpy()
    np.testing.assert_allclose(obs[:19], expected, atol=1e-6)
    np.testing.assert_array_equal(obs[19:], info["true_sonar"][19:])  # speed is the car's own
    assert not np.allclose(obs[:19], info["true_sonar"][:19])
    env.close()
