"""The shipped pixel pipeline laps; the shipped ray CNN: error bound on fresh test frames, distance on dev."""

from functools import partial

import numpy as np
import pytest

from racing.agents.policy import SonarAgent
from racing.coupling.oracle_driver import OracleDriver
from racing.coupling.pixel_driver import PixelDriver, load_pixel_driver
from racing.evaluation.rollout import EpisodeCap, evaluate
from racing.perception.common.checkpoint import PerceptionCheckpointError, load_perception
from racing.perception.common.collect import CollectConfig, collect
from racing.perception.common.dataset import load_split
from racing.perception.sonarnet.train import predict
from racing.shipped import RAY_CNN_AGENT, SEGMENTER, SONAR_AGENT, ray_cnn

pytestmark = pytest.mark.slow  # see pyproject.toml: python -m pytest -m "not slow"

TEST_ERROR_BOUND_M = 4.0  # mean |error| over rays on these test frames; the shipped CNN measures 2.34 m


def test_shipped_pixel_pipeline_laps_the_dev_track_and_a_test_circuit():
    driver = load_pixel_driver(None, SEGMENTER)  # the shipped agent on the Oracle's rays
    assert isinstance(driver, OracleDriver) and driver.agent.metadata["env"]["observation"] == "sonar"
    results = evaluate(partial(load_pixel_driver, None, SEGMENTER), ["meadow", "switchback"],
                       episodes=1, seed=0, cap=EpisodeCap(max_laps=1), workers=2, progress=False)
    for result in results:  # the dev track, and a twisty test track
        assert result.end == "lap_limit" and result.laps == 1, result


def test_a_ray_cnn_checkpoint_drives_through_its_own_rays_with_its_own_agent():
    driver = load_pixel_driver(None, ray_cnn())
    assert isinstance(driver, PixelDriver)
    assert driver.env_config.ray_angles == SonarAgent.load(RAY_CNN_AGENT).env_config.ray_angles  # the uniform fan


def test_shipped_cnn_test_error_is_under_the_bound(tmp_path):
    config = CollectConfig(train_frames=0, dev_frames=0, test_frames=240, shard_rows=240, seed=2026,
                           test_tracks=("harbour", "switchback", "spa"), max_episode_steps=240)
    collect(partial(SonarAgent.load, RAY_CNN_AGENT), config, tmp_path, {"path": "shipped"}, workers=1,
            progress=False)
    test = load_split(tmp_path, "test")
    model, metadata = load_perception(ray_cnn())
    mae_m = float(np.abs(predict(model, test.frames) - test.sonar).mean() * 200.0)
    assert mae_m < TEST_ERROR_BOUND_M, mae_m
    assert metadata["test"]["mae_m"] < TEST_ERROR_BOUND_M


def test_the_ray_cnn_pipeline_drives_the_dev_track():
    driver = PixelDriver.load(RAY_CNN_AGENT, ray_cnn())
    result, = evaluate(lambda: driver, ["meadow"], episodes=1, seed=0, cap=EpisodeCap(max_laps=1, max_sim_time_s=30.0),
                       workers=1, progress=False)
    assert result.end == "time_limit" and result.distance_m > 900.0, result  # on the road, at speed


def test_a_cnn_for_other_rays_is_refused_with_the_angles_named():
    with pytest.raises(PerceptionCheckpointError, match="trained for ray angles"):
        PixelDriver.load(SONAR_AGENT, ray_cnn())  # the sonar agent's dense front rays


def test_shipped_coupled_pair_records_its_training_and_drives():
    from racing.shipped import COUPLED_DIR
    from racing.perception.common.checkpoint import read_perception_metadata

    driver = PixelDriver.load(COUPLED_DIR / "agent.zip", COUPLED_DIR / "perception.safetensors")
    agent_record = driver.agent.metadata["coupled"]
    cnn_record = read_perception_metadata(COUPLED_DIR / "perception.safetensors")["coupled"]
    assert agent_record["iteration"] == cnn_record["iteration"] >= 1
    assert agent_record["steps"] == cnn_record["steps"] > 0
    result, = evaluate(lambda: driver, ["meadow"], episodes=1, seed=0, cap=EpisodeCap(max_laps=1, max_sim_time_s=20.0),
                       workers=1, progress=False)
    assert result.end == "time_limit" and result.distance_m > 300.0, result
