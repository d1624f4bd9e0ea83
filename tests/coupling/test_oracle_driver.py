"""The Oracle's rays in the env: measured on the true segmentation, beside the true sonar."""

from dataclasses import replace

import numpy as np
import pytest
from gymnasium.wrappers import TimeLimit

from racing.agents.policy import SonarAgent
from racing.coupling.oracle_driver import TRUTH_CONFIG, OracleDriver, OracleSonar
from racing.envs.track_env import TrackEnv
from racing.perception.common.checkpoint import PerceptionCheckpointError
from racing.perception.oracle.rays import OracleConfig, OracleRays, truth_maps
from racing.shipped import RAY_CNN_AGENT


@pytest.fixture(scope="module")
def agent():
    return SonarAgent.load(RAY_CNN_AGENT)


def drive(agent, config: OracleConfig, steps: int, track: str = "meadow"):
    """True and oracle rays (m) of ``steps`` steps of the agent driving on the oracle's rays."""
    env = OracleSonar(TrackEnv(track, observation="both", config=agent.env_config.for_evaluation(1)), None, config)
    observation, info = env.reset(seed=0)
    true, seen = [], []
    for _ in range(steps):
        observation, _, terminated, truncated, info = env.step(agent.act(observation, info))
        assert not (terminated or truncated), info
        true.append(info["true_sonar"][:19] * 200.0)
        seen.append(observation[:19] * 200.0)
    env.close()
    assert observation.shape == env.observation_space.shape
    np.testing.assert_array_equal(observation[19:], info["true_sonar"][19:])  # the measured speeds pass through
    return np.array(true), np.array(seen)


@pytest.mark.slow
def test_oracle_truth_rays_follow_the_true_sonar(agent):
    true, seen = drive(agent, TRUTH_CONFIG, 120)
    error = np.abs(seen - true)[40:]  # once the car has driven past what it sees beside it
    sideways = np.r_[0:4, 15:19]  # ±60..90°: never in view, from the memory grid
    near = np.r_[5:8, 11:14]  # ±20..40°: measured on this frame's map
    assert np.median(error[:, sideways]) < 0.4, error[:, sideways].mean(0)
    assert np.median(error[:, near]) < 0.8, error[:, near].mean(0)


def test_the_soft_ray_cast_reads_the_soft_cast_where_the_hard_one_measures(agent):
    """``ray_cast="soft"``: the in-view rays are the soft cast's on the same map, the open ones
    (left to the memory) stay as the hard path gives them."""
    env = TrackEnv("meadow", observation="both", config=agent.env_config.for_evaluation(1))
    _, info = env.reset(seed=0)
    c = agent.env_config
    maps = truth_maps(info["segmentation"][None], TRUTH_CONFIG)
    angles = env.ray_angles_deg
    hard = OracleRays(c.camera, angles, c.max_range_m, TRUTH_CONFIG)
    soft = OracleRays(c.camera, angles, c.max_range_m, replace(TRUTH_CONFIG, ray_cast="soft"))
    hard_rays, soft_rays = (oracle.rays(maps, (0.0, 0.0, 0.0), 0.05) for oracle in (hard, soft))
    measured = ~hard.caster.cast(maps).open[0]
    expected = hard.caster.soft_cast(maps.float())[0].numpy() / c.max_range_m
    np.testing.assert_allclose(soft_rays[measured], np.clip(expected[measured], 0, 1), atol=1e-6)
    np.testing.assert_array_equal(soft_rays[~measured], hard_rays[~measured])
    assert measured.sum() >= 9
    env.close()


def test_the_head_needs_a_ray_cnn():
    with pytest.raises(PerceptionCheckpointError, match="ray CNN"):
        OracleDriver.load(RAY_CNN_AGENT, None, OracleConfig(out_of_view="head"))


def test_the_wrapper_needs_camera_and_sonar(agent):
    with pytest.raises(ValueError, match="observation='both'"):
        OracleSonar(TimeLimit(TrackEnv("meadow", observation="sonar"), 10), None, OracleConfig())
