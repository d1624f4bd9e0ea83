"""The shipped CNN and the pixel pipeline it feeds: error bound on fresh test frames, distance on dev."""

from functools import partial

import numpy as np
import pytest

from racing.agents.policy import SHIPPED_AGENT, SonarAgent
from racing.coupling.pixel_driver import PIXEL_PIPELINE_AGENT, PixelDriver
from racing.evaluation.rollout import EpisodeCap, evaluate
from racing.perception.checkpoint import PerceptionCheckpointError, load_perception, shipped_perception
from racing.perception.collect import CollectConfig, collect
from racing.perception.dataset import load_split
from racing.perception.train import predict

TEST_ERROR_BOUND_M = 4.0  # mean |error| over rays on these test frames; the shipped CNN measures 2.34 m


def test_shipped_cnn_test_error_is_under_the_bound(tmp_path):
    config = CollectConfig(train_frames=0, dev_frames=0, test_frames=240, shard_rows=240, seed=2026,
                           test_tracks=("harbour", "switchback", "spa"), max_episode_steps=240)
    collect(partial(SonarAgent.load, PIXEL_PIPELINE_AGENT), config, tmp_path, {"path": "shipped"}, workers=1,
            progress=False)
    test = load_split(tmp_path, "test")
    model, metadata = load_perception(shipped_perception())
    mae_m = float(np.abs(predict(model, test.frames) - test.sonar).mean() * 200.0)
    assert mae_m < TEST_ERROR_BOUND_M, mae_m
    assert metadata["test"]["mae_m"] < TEST_ERROR_BOUND_M


def test_pixel_pipeline_drives_a_lap_of_the_dev_track():
    driver = PixelDriver.load(PIXEL_PIPELINE_AGENT, shipped_perception())
    result, = evaluate(lambda: driver, ["meadow"], episodes=1, seed=0, cap=EpisodeCap(max_laps=1), workers=1,
                       progress=False)
    assert result.distance_m >= 3000.0, result


def test_a_cnn_for_other_rays_is_refused_with_the_angles_named():
    with pytest.raises(PerceptionCheckpointError, match="trained for ray angles"):
        PixelDriver.load(SHIPPED_AGENT, shipped_perception())  # the sonar agent's dense front rays


def test_shipped_coupled_pair_records_its_training_and_drives():
    from racing.coupling.coupled import SHIPPED_COUPLED
    from racing.perception.checkpoint import read_perception_metadata

    driver = PixelDriver.load(SHIPPED_COUPLED / "agent.zip", SHIPPED_COUPLED / "perception.safetensors")
    agent_record = driver.agent.metadata["coupled"]
    cnn_record = read_perception_metadata(SHIPPED_COUPLED / "perception.safetensors")["coupled"]
    assert agent_record["iteration"] == cnn_record["iteration"] >= 1
    assert agent_record["steps"] == cnn_record["steps"] > 0
    result, = evaluate(lambda: driver, ["meadow"], episodes=1, seed=0, cap=EpisodeCap(max_laps=1, max_sim_time_s=20.0),
                       workers=1, progress=False)
    assert result.end == "time_limit" and result.distance_m > 300.0, result
