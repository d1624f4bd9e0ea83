"""--sonar-source pixels: the Oracle's rays on the segmenter's map for a vector of envs, one
segmenter call a step, the same rays as OracleSonar's env by env; and training on them."""

from dataclasses import replace

import numpy as np
import pytest
import torch
from stable_baselines3.common.vec_env import DummyVecEnv

import racing
from racing.agents.checkpoint import read_policy_state
from racing.agents.config import AgentConfig
from racing.agents.policy import SonarAgent
from racing.agents.train import build_model, make_train_vec_env
from racing.coupling.drivers import PIXELS_SOURCE
from racing.coupling.oracle_driver import OracleSonar
from racing.coupling.oracle_vec import OracleSonarVecEnv, segmenter_drivability
from racing.envs.track_env import TrackEnvConfig
from racing.envs.wrappers import FrameStack
from racing.perception.oracle.rays import OracleConfig
from racing.shipped import SEGMENTER

TRACKS = ["meadow", "procedural:circuit:3", "sweepfield"]


@pytest.fixture(scope="module")
def drivability():
    return segmenter_drivability(SEGMENTER)


def camera_env(track: str):
    # short episodes, so that episode ends (terminal observations, the Oracle's resets) are met
    return racing.make_env(track=track, observation="both", config=TrackEnvConfig(), max_episode_steps=30)


def roll(vec_env, steps: int = 70):
    """Observations and terminal observations over ``steps`` noisy steps, seeded."""
    vec_env.seed(3)
    observations, terminal = [vec_env.reset()], []
    rng = np.random.default_rng(0)
    for _ in range(steps):
        actions = np.array([0.0, 0.5], np.float32) + rng.normal(0.0, 0.2, (vec_env.num_envs, 2)).astype(np.float32)
        observation, _, dones, infos = vec_env.step(actions)
        observations.append(observation)
        terminal += [infos[i]["terminal_observation"] for i in np.flatnonzero(dones)]
    vec_env.close()
    return np.array(observations), np.array(terminal)


def test_one_batch_a_step_measures_the_rays_oracle_sonar_measures_env_by_env(drivability):
    single = DummyVecEnv([lambda t=t: OracleSonar(camera_env(t), drivability, OracleConfig()) for t in TRACKS])
    batched = OracleSonarVecEnv(DummyVecEnv([lambda t=t: FrameStack(camera_env(t), 3) for t in TRACKS]), drivability)
    assert batched.observation_space == single.observation_space
    expected, expected_ends = roll(single)
    got, got_ends = roll(batched)
    assert len(expected_ends) >= len(TRACKS)  # every env's episode ended at least once on the way
    # tolerance: none. The graph's maps of a batch equal its maps frame by frame to 1e-6 (below),
    # and with these frames no pixel sits so near the cut that the rounding moves it.
    np.testing.assert_array_equal(got, expected)
    np.testing.assert_array_equal(got_ends, expected_ends)


def test_the_graph_maps_a_batch_as_it_maps_each_frame(drivability):
    env = FrameStack(camera_env("meadow"), 3)
    observation, _ = env.reset(seed=0)
    frames = [observation["camera"]]
    for _ in range(5):
        frames.append(env.step(np.array([0.1, 0.6], np.float32))[0]["camera"])
    env.close()
    frames = np.stack(frames)
    one_by_one = np.concatenate([drivability(frames[i:i + 1]) for i in range(len(frames))])
    np.testing.assert_allclose(drivability(frames), one_by_one, rtol=0.0, atol=1e-6)


def test_the_pixels_source_needs_envs_that_see_both_sonar_and_camera(drivability):
    sonar_only = DummyVecEnv([lambda: racing.make_env(track="sweepfield", observation="sonar")])
    with pytest.raises(ValueError, match="observation='both'"):
        OracleSonarVecEnv(sonar_only, drivability)
    sonar_only.close()


TINY = AgentConfig(total_steps=256, n_envs=4, n_steps=64, batch_size=128, n_epochs=1, train_tracks=("sweepfield",),
                   procedural=True, procedural_tracks=3, procedural_share=0.5, eval_tracks=("meadow",),
                   eval_every_steps=10**6, checkpoint_every_steps=10**6, seed=5)


def test_the_pixels_source_trains_a_few_steps_into_a_sonar_agent(tmp_path):
    config = replace(TINY, total_steps=128, n_envs=2, procedural=False, n_steps=64)
    result = PIXELS_SOURCE.train(config, tmp_path, progress=False)
    assert result.num_timesteps == 128
    agent = SonarAgent.load(result.last_path)
    assert agent.metadata["env"]["observation"] == "sonar" and agent.num_rays == 19


@pytest.mark.slow
def test_the_pixels_source_trains_a_sonar_agent_the_same_for_one_seed_however_its_envs_are_grouped(tmp_path):
    runs = {name: PIXELS_SOURCE.train(replace(TINY, env_processes=processes), tmp_path / name, progress=False)
            for name, processes in (("two", 2), ("again", 2), ("one", 1))}
    assert runs["two"].num_timesteps == 256
    weights = {name: read_policy_state(run.last_path) for name, run in runs.items()}
    initial = build_model(TINY, make_train_vec_env(TINY)).policy.state_dict()  # the seed's weights before training
    assert any(not torch.equal(initial[key], weights["two"][key]) for key in weights["two"])  # it trained
    for name in ("again", "one"):  # the same seed: bit-identical, in 2 processes (2 frames a batch) or in 1 (4)
        assert weights[name].keys() == weights["two"].keys()
        for key in weights["two"]:
            assert torch.equal(weights[name][key], weights["two"][key]), (name, key)
