import csv
import json
import shutil
import zipfile
from dataclasses import replace

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback

import racing
from racing.agents.checkpoint import CheckpointError, describe, read_metadata, read_policy_state, save_checkpoint
from racing.agents.config import AgentConfig
from racing.agents.policy import SonarAgent
from racing.agents.train import TrainingDiverged, build_model, make_train_vec_env, train_agent
from tests.agents.test_poisoned_checkpoint import poisoned_copy

pytestmark = pytest.mark.slow  # see pyproject.toml: python -m pytest -m "not slow"

SMOKE = AgentConfig(total_steps=2048, n_envs=2, n_steps=256, batch_size=256, n_epochs=2, procedural=True,
                    procedural_tracks=2, eval_every_steps=1024, checkpoint_every_steps=1024, eval_episodes=1,
                    eval_max_laps=1, seed=3, keep_eval_checkpoints=True)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("agent")
    return out, train_agent(SMOKE, out, progress=False)


def test_smoke_training_writes_self_describing_checkpoints(trained):
    out, result = trained
    assert result.num_timesteps == 2048 and result.last_path == out / "last.zip"
    assert result.best_path == out / "best.zip"
    meta = read_metadata(result.last_path)
    assert meta["racing_version"] == racing.__version__ and meta["num_timesteps"] == 2048 and meta["seed"] == 3
    assert meta["algorithm"] == "ppo" and AgentConfig.from_dict(meta["config"]) == SMOKE
    assert meta["env"]["observation"] == "sonar" and len(meta["env"]["ray_angles_deg"]) == 19
    assert meta["observation_space"]["shape"] == [21] and meta["action_space"]["shape"] == [2]
    assert "eval" in read_metadata(result.best_path)
    kept = sorted(p.name for p in (out / "evaluated").iterdir())
    assert kept == ["step-000001024.zip", "step-000002048.zip"]
    assert read_metadata(out / "evaluated" / kept[0])["eval"]["at_step"] == 1024
    assert (out / "logs" / "progress.csv").read_text().startswith(("rollout", "time", "train", "eval"))
    assert list((out / "logs").glob("events.out.tfevents.*"))
    assert not list(out.glob(".*.tmp"))


def test_checkpoint_loads_back_to_identical_predictions(trained):
    out, result = trained
    observations = np.random.default_rng(0).uniform(0.0, 1.0, (64, 21)).astype(np.float32)
    model = PPO.load(result.last_path, device="cpu")
    expected, _ = model.predict(observations, deterministic=True)
    agent = SonarAgent.load(result.last_path)
    np.testing.assert_array_equal(agent.actions(observations), expected)
    assert agent.env_config == SMOKE.env and agent.num_rays == 19


def progress_rows(out) -> list[dict]:
    with open(out / "logs" / "progress.csv", newline="") as handle:
        return list(csv.DictReader(handle))


def test_training_resumes_from_a_checkpoint(trained, tmp_path):
    out, result = trained
    longer = AgentConfig.from_dict({**SMOKE.to_dict(), "total_steps": 3072, "learning_rate": 1e-5})
    run = tmp_path / "run"
    shutil.copytree(out, run)
    first_rows = progress_rows(run)
    resumed = train_agent(longer, run, resume=run / "last.zip", progress=False)
    assert resumed.num_timesteps == 3072
    assert read_metadata(resumed.last_path)["num_timesteps"] == 3072
    assert PPO.load(resumed.last_path, device="cpu").learning_rate == 1e-5  # a fine-tune takes its config's rate
    rows = progress_rows(run)  # the first run's rows are kept, and the steps go on from them
    assert [{k: row[k] for k in first_rows[0]} for row in rows[:len(first_rows)]] == first_rows
    steps = [int(row["time/total_timesteps"]) for row in rows]
    assert len(rows) > len(first_rows) and steps == sorted(steps) and steps[-1] == 3072
    log = (run / "logs" / "progress.csv").read_bytes()
    with pytest.raises(CheckpointError, match="last.zip: already at 3,072 steps, and the config's total_steps is 3,072"):
        train_agent(longer, run, resume=resumed.last_path, progress=False)
    assert (run / "logs" / "progress.csv").read_bytes() == log
    # a zip whose pickled data would run code resumes from its weights alone
    poisoned, marker = tmp_path / "poisoned.zip", tmp_path / "pwned"
    poisoned_copy(result.last_path, poisoned, marker)
    again = train_agent(longer, tmp_path / "again", resume=poisoned, progress=False)
    assert not marker.exists()
    reseeded = train_agent(AgentConfig.from_dict({**longer.to_dict(), "seed": SMOKE.seed + 1}), tmp_path / "reseeded",
                           resume=result.last_path, progress=False)
    weights = [read_policy_state(run.last_path) for run in (resumed, again, reseeded)]
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])  # same seed, same fine-tune
    assert not all(torch.equal(weights[0][k], weights[2][k]) for k in weights[0])  # the config's seed is used
    other = AgentConfig.from_dict({**longer.to_dict(), "hidden_sizes": [8]})
    with pytest.raises(CheckpointError, match="hidden_sizes"):
        train_agent(other, tmp_path, resume=result.last_path, progress=False)


def test_a2c_is_selectable(tmp_path):
    config = AgentConfig.from_dict({**SMOKE.to_dict(), "algorithm": "a2c", "n_steps": 16, "total_steps": 512,
                                    "procedural": False})
    result = train_agent(config, tmp_path, progress=False)
    assert read_metadata(result.last_path)["algorithm"] == "a2c"
    SonarAgent.load(result.last_path)


def test_nan_parameters_stop_training_and_spare_the_last_checkpoint(trained, tmp_path, monkeypatch):
    out, result = trained
    good = (tmp_path / "last.zip")
    good.write_bytes(result.last_path.read_bytes())
    before = good.read_bytes()
    original_train = PPO.train

    def poisoned_train(self):
        original_train(self)
        with torch.no_grad():
            next(self.policy.parameters()).fill_(float("nan"))

    monkeypatch.setattr(PPO, "train", poisoned_train)
    longer = AgentConfig.from_dict({**SMOKE.to_dict(), "total_steps": 8192})
    with pytest.raises(TrainingDiverged, match="NaN or infinite"):
        train_agent(longer, tmp_path, resume=good, progress=False)
    assert good.read_bytes() == before
    model = PPO.load(good, device="cpu")
    with torch.no_grad():
        next(model.policy.parameters()).fill_(float("nan"))
    with pytest.raises(CheckpointError, match="refusing to save"):
        save_checkpoint(model, good, {})
    assert good.read_bytes() == before


def test_broken_checkpoints_are_named(trained, tmp_path):
    out, result = trained
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        read_metadata(tmp_path / "missing.zip")
    truncated = tmp_path / "truncated.zip"
    truncated.write_bytes(result.last_path.read_bytes()[:2000])
    with pytest.raises(CheckpointError, match="truncated.zip: not a checkpoint"):
        SonarAgent.load(truncated)
    foreign = tmp_path / "foreign.zip"
    with zipfile.ZipFile(foreign, "w") as archive:
        archive.writestr("data", "{}")
    with pytest.raises(CheckpointError, match="no racing.json inside"):
        SonarAgent.load(foreign)
    future = tmp_path / "future.zip"
    future.write_bytes(result.last_path.read_bytes())
    meta = read_metadata(future)
    with zipfile.ZipFile(future, "a") as archive, pytest.warns(UserWarning, match="Duplicate name"):
        archive.writestr("racing.json", json.dumps({**meta, "format_version": 99}))  # the later entry wins
    with pytest.raises(CheckpointError, match="format version 99"):
        read_metadata(future)


def untrained_checkpoint(config: AgentConfig, path) -> SonarAgent:
    """``config``'s freshly initialised policy, saved and loaded back as a driver: what is checked
    with it holds for any weights, so nothing is trained."""
    vec_env = make_train_vec_env(config)
    model = build_model(config, vec_env)
    save_checkpoint(model, path, describe(model, config))
    vec_env.close()
    return SonarAgent.load(path)


def test_log_ray_features_load_back_and_stay_differentiable(trained, tmp_path):
    config = AgentConfig.from_dict({**SMOKE.to_dict(), "ray_features": "log", "procedural": False})
    agent = untrained_checkpoint(config, tmp_path / "log.zip")
    observations = np.random.default_rng(1).uniform(0.01, 1.0, (16, 21)).astype(np.float32)
    expected, _ = PPO.load(tmp_path / "log.zip", device="cpu").predict(observations, deterministic=True)
    np.testing.assert_array_equal(agent.actions(observations), expected)
    features = agent.policy.extract_features(torch.as_tensor(observations), agent.policy.pi_features_extractor)
    assert features.shape == (16, 21 + 19)
    assert torch.allclose(features[:, 21:], torch.log(torch.as_tensor(observations[:, :19])) / -np.log(0.005))
    assert np.all(np.isfinite(agent.action_jacobian(observations)))
    _, result = trained
    with pytest.raises(CheckpointError, match="ray_features"):
        train_agent(config, tmp_path / "other", resume=result.last_path, progress=False)


def mirrored(observations: np.ndarray, n_rays: int, include_pose: bool) -> np.ndarray:
    image = observations.copy()
    image[:, :n_rays] = observations[:, n_rays - 1::-1]
    image[:, n_rays + 1] = -observations[:, n_rays + 1]
    if include_pose:
        image[:, n_rays + 2:n_rays + 4] = -observations[:, n_rays + 2:n_rays + 4]
    return image


@pytest.mark.parametrize("include_pose", [False, True])
def test_mirror_symmetric_agent_steers_the_mirror_image_the_other_way(tmp_path, include_pose):
    """Saved and loaded back, the actor of ``mirror_symmetric`` is equivariant for any weights: the
    mirror image of an observation gets the same acceleration and the opposite steering, exactly."""
    config = AgentConfig.from_dict({**SMOKE.to_dict(), "procedural": False, "use_sde": True, "ray_features": "log",
                                    "mirror_symmetric": True, "env": {"include_pose": include_pose}}, "test")
    agent = untrained_checkpoint(config, tmp_path / "mirror.zip")
    n_features = 21 + (2 if include_pose else 0)
    observations = np.random.default_rng(2).uniform(0.01, 1.0, (32, n_features)).astype(np.float32)
    observations[:, 19:] -= 0.5  # speeds and pose take both signs
    actions = agent.action_mean(torch.as_tensor(observations)).detach().numpy()
    image = agent.action_mean(torch.as_tensor(mirrored(observations, 19, include_pose))).detach().numpy()
    np.testing.assert_allclose(image[:, 0], -actions[:, 0], atol=1e-6)
    np.testing.assert_allclose(image[:, 1], actions[:, 1], atol=1e-6)
    assert np.abs(actions[:, 0]).max() > 1e-4  # the steering is not trivially zero
    assert agent.action_jacobian(observations).shape == (32, 2, n_features)


def test_envs_in_two_processes_holding_one_world_each_train_the_same_weights_bit_for_bit(tmp_path):
    config = replace(SMOKE, total_steps=1024, n_envs=3, n_steps=128, batch_size=128, eval_every_steps=10**6,
                     checkpoint_every_steps=10**6, keep_eval_checkpoints=False)
    weights = []
    for processes, kept_worlds in ((1, config.env.kept_worlds), (2, 1)):
        run = replace(config, env_processes=processes, env=replace(config.env, kept_worlds=kept_worlds))
        weights.append(read_policy_state(train_agent(run, tmp_path / str(processes), progress=False).last_path))
    assert weights[0].keys() == weights[1].keys()
    for name in weights[0]:
        assert torch.equal(weights[0][name], weights[1][name]), name


def test_progress_bar_advances_once_a_rollout_to_the_total_and_on_from_a_resumed_step(tmp_path):
    from racing.agents.train import RolloutProgressBar

    config = replace(SMOKE, total_steps=1024, n_envs=2, n_steps=128, batch_size=128, eval_every_steps=10**6,
                     checkpoint_every_steps=10**6, keep_eval_checkpoints=False)
    model = build_model(config, make_train_vec_env(config))
    bar = RolloutProgressBar()
    updates = []
    model.learn(total_timesteps=512, callback=[bar, _Spy(lambda: updates.append(bar.bar.n))])
    assert (bar.bar.total, bar.bar.n) == (512, 512)
    assert updates[0] == 0 and updates[-1] == 256  # not advanced within a rollout
    resumed = RolloutProgressBar()
    model.learn(total_timesteps=256, callback=resumed, reset_num_timesteps=False)
    assert (resumed.bar.total, resumed.bar.n) == (768, 768)


class _Spy(BaseCallback):
    def __init__(self, record) -> None:
        super().__init__()
        self.record = record

    def _on_step(self) -> bool:
        self.record()
        return True
