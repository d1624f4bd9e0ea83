"""hyperparams/ppo.yml, the RL Zoo file for racing/Track-v0: it parses, every key is one RL Zoo or
PPO reads, and PPO built from it trains a few steps and saves a zip that racing drives."""

import inspect
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
from torch import nn

import racing  # noqa: F401  (registers racing/Track-v0)
from racing.agents.sb3_zip import load_agent
from racing.envs.track_env import TrackEnv

pytestmark = pytest.mark.slow  # see pyproject.toml: python -m pytest -m "not slow"

FILE = Path(__file__).resolve().parents[2] / "hyperparams" / "ppo.yml"
ZOO_KEYS = {"n_timesteps", "policy", "n_envs", "normalize", "env_kwargs", "policy_kwargs"}
"""What rl_zoo3's ExperimentManager takes out before the rest go to the algorithm."""


def test_the_zoo_file_builds_ppo_on_the_racing_env(tmp_path):
    (env_id, hyperparams), = yaml.safe_load(FILE.read_text()).items()
    assert env_id == "racing/Track-v0" and hyperparams["policy"] == "MlpPolicy"
    ppo_keys = set(inspect.signature(PPO.__init__).parameters) - {"self", "policy", "env"}
    algorithm = {k: v for k, v in hyperparams.items() if k not in ZOO_KEYS}
    assert set(algorithm) <= ppo_keys, set(algorithm) - ppo_keys
    env_keys = set(inspect.signature(TrackEnv.__init__).parameters) - {"self"}
    assert set(hyperparams["env_kwargs"]) <= env_keys
    normalize = eval(hyperparams["normalize"])  # as RL Zoo reads it
    policy_kwargs = eval(hyperparams["policy_kwargs"], {"dict": dict, "nn": nn})
    venv = VecNormalize(DummyVecEnv([lambda: gym.make(env_id, **hyperparams["env_kwargs"])] * 2), **normalize)
    model = PPO(hyperparams["policy"], venv, **{**algorithm, "n_steps": 16, "batch_size": 32},
                policy_kwargs=policy_kwargs, seed=0, device="cpu")
    model.learn(32)
    model.save(tmp_path / "zoo.zip")
    observations = np.random.default_rng(0).uniform(0.0, 1.0, (4, 21)).astype(np.float32)
    expected, _ = model.predict(observations, deterministic=True)
    np.testing.assert_allclose(load_agent(tmp_path / "zoo.zip").actions(observations), expected, atol=1e-6)
