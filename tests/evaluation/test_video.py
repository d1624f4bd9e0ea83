"""The video shows the episode the table reports: the same start, cap and result, one frame a step."""

import cv2
import pytest
import torch

from racing.coupling.pixel_driver import PixelDriver
from racing.envs.scripted import CentreLineDriver
from racing.envs.track_env import TrackEnvConfig
from racing.evaluation.rollout import EpisodeCap, evaluate
from racing.evaluation.video import record_video
from racing.shipped import RAY_CNN_AGENT, ray_cnn
from tests.conftest import circle_track_dict

pytestmark = pytest.mark.slow  # see pyproject.toml: python -m pytest -m "not slow"


@pytest.fixture
def one_torch_thread():
    """As evaluate's workers run: on a shared machine two threads per CNN call run many times slower."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _frames(path) -> int:
    video = cv2.VideoCapture(str(path))
    count = 0
    while video.read()[0]:
        count += 1
    video.release()
    return count


def test_the_pixel_drivers_video_is_the_evaluated_episode(tmp_path, one_torch_thread):
    # the pixel agent was trained from anywhere on the lap at up to 50 m/s; evaluation starts it
    # at rest near the start line, and so must the video (issue 37: it drove another episode)
    driver = PixelDriver.load(RAY_CNN_AGENT, ray_cnn())
    cap = EpisodeCap(max_laps=1, max_sim_time_s=2.0)
    table, = evaluate(lambda: driver, ["spa"], episodes=1, seed=4471, cap=cap, workers=1, progress=False)
    video = record_video(driver, "spa", 4471, tmp_path / "spa.mp4", cap)
    assert table.end == "time_limit" and table.steps == 40 and table.distance_m > 5.0, table
    assert video == table
    assert _frames(tmp_path / "spa.mp4") == table.steps
    assert [p.name for p in tmp_path.iterdir()] == ["spa.mp4"]  # no temporary file left


def test_the_video_runs_to_the_tables_time_cap(tmp_path, write_track):
    # a cap past two minutes, which the video once cut short; 0.5 Hz keeps the frames few
    circle = write_track(circle_track_dict(radius_m=120.0, half_width_m=6.0))
    driver = CentreLineDriver(target_speed_mps=6.0, env_config=TrackEnvConfig(control_hz=0.5))
    cap = EpisodeCap(max_laps=5, max_sim_time_s=122.0)
    table, = evaluate(lambda: driver, [str(circle)], episodes=1, seed=3, cap=cap, workers=1, progress=False)
    video = record_video(driver, str(circle), 3, tmp_path / "circle.mp4", cap)
    assert table.end == "time_limit" and table.sim_time_s == pytest.approx(122.0) and table.steps == 61, table
    assert video == table
    assert _frames(tmp_path / "circle.mp4") == 61
