"""A plain stable-baselines3 zip, as RL Zoo saves one for racing/Track-v0, driven by ``racing evaluate``
without unpickling anything from it."""

import json
import pickle

import cloudpickle
import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import A2C, PPO
from torch import nn
from typer.testing import CliRunner

import racing  # noqa: F401  (registers racing/Track-v0)
from racing.agents.sb3_zip import load_agent
from racing.cli import app

pytestmark = pytest.mark.slow  # see pyproject.toml: python -m pytest -m "not slow"


@pytest.fixture(scope="module")
def zips(tmp_path_factory) -> dict:
    d = tmp_path_factory.mktemp("sb3")
    env = gym.make("racing/Track-v0", track="meadow")
    ppo = PPO("MlpPolicy", env, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu",
              policy_kwargs={"net_arch": {"pi": [32, 32], "vf": [16]}, "activation_fn": nn.LeakyReLU})
    ppo.learn(256)
    ppo.save(d / "ppo.zip")
    a2c = A2C("MlpPolicy", env, n_steps=8, seed=0, device="cpu", use_sde=True)
    a2c.learn(32)
    a2c.save(d / "a2c.zip")
    return {"ppo": d / "ppo.zip", "a2c": d / "a2c.zip", "dir": d}


@pytest.mark.parametrize("algo", [PPO, A2C])
def test_the_zip_drives_as_stable_baselines3_predicts(zips, algo):
    path = zips[algo.__name__.lower()]
    observations = np.random.default_rng(0).uniform(0.0, 1.0, (8, 21)).astype(np.float32)
    expected, _ = algo.load(path, device="cpu").predict(observations, deterministic=True)
    np.testing.assert_allclose(load_agent(path).actions(observations), expected, atol=1e-6)


def test_evaluate_reports_the_table_and_unpickles_nothing(zips, monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("something was unpickled")

    monkeypatch.setattr(pickle, "loads", refuse)
    monkeypatch.setattr(cloudpickle, "loads", refuse)
    out = zips["dir"] / "eval.json"
    result = CliRunner().invoke(app, ["evaluate", "--agent", str(zips["ppo"]), "--tracks", "meadow", "--episodes", "1",
                                      "--max-seconds", "5", "--workers", "1", "--no-progress", "--json", str(out)])
    assert result.exit_code == 0, result.output
    assert "meadow" in result.output.lower() and "mean" in result.output
    document = json.loads(out.read_text())
    assert document["drivers"] == ["sonar"] and document["loaded"] == {"sonar": [str(zips["ppo"])]}
    assert len(document["episodes"]) == 1


def test_an_env_config_that_does_not_fit_the_zip_is_one_line(zips):
    toml = zips["dir"] / "pose.toml"
    toml.write_text("[env]\ninclude_pose = true\n")
    result = CliRunner().invoke(app, ["evaluate", "--agent", str(zips["ppo"]), "--env-config", str(toml),
                                      "--tracks", "meadow"])
    assert result.exit_code == 2
    assert result.output.strip() == (f"error: {zips['ppo']}: its observation_space has shape [21]; the env config "
                                     "gives [23] (give the env it was trained in with --env-config)")
