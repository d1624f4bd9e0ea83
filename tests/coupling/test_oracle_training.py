"""racing train-agent --rays oracle: the training envs sense the Oracle's rays; the checkpoint is a sonar agent."""

from dataclasses import replace

import numpy as np

from racing.agents.config import AgentConfig
from racing.agents.policy import SonarAgent
from racing.coupling.oracle_driver import OracleSonar
from racing.coupling.oracle_training import oracle_train_env, train_on_oracle_rays

TINY = AgentConfig(total_steps=256, n_envs=2, n_steps=128, batch_size=128, n_epochs=1, train_tracks=("sweepfield",),
                   procedural=False, eval_tracks=("sweepfield",), eval_every_steps=10**6,
                   checkpoint_every_steps=10**6, seed=5)


def test_the_training_env_measures_its_rays_on_the_segmentation():
    env = oracle_train_env(["sweepfield"], TINY)
    assert isinstance(env, OracleSonar) and env.observation_space.shape == (21,)
    observation, info = env.reset(seed=0)
    for _ in range(20):
        observation, _, _, _, info = env.step(np.array([0.0, 0.3], dtype=np.float32))
    true = info["true_sonar"]
    assert not np.allclose(observation[:19], true[:19])  # measured, not the sonar's exact rays
    assert np.median(np.abs(observation[:19] - true[:19])) < 0.02  # yet close: most rays within 4 m
    np.testing.assert_array_equal(observation[19:], true[19:])  # the car's own speeds
    env.close()


def test_training_on_oracle_rays_writes_a_sonar_agent(tmp_path):
    result = train_on_oracle_rays(replace(TINY), tmp_path, progress=False)
    assert result.num_timesteps == 256
    agent = SonarAgent.load(result.last_path)
    assert agent.metadata["env"]["observation"] == "sonar" and agent.num_rays == 19
