import json
from dataclasses import dataclass, field
from functools import partial

import numpy as np
import pytest

from racing.envs.scripted import CentreLineDriver
from racing.envs.track_env import TrackEnvConfig
from racing.evaluation.report import format_table, plot_distances, summarise, write_json
from racing.evaluation.rollout import EpisodeCap, evaluate
from racing.tracks.io import load_track
from tests.conftest import circle_track_dict


@dataclass
class BrakingDriver:
    """Never moves: every episode ends stuck at the start, 0 m."""

    env_config: TrackEnvConfig = field(default_factory=TrackEnvConfig)
    observation: str = "sonar"

    def wrap_env(self, env):
        return env

    def reset(self) -> None:
        pass

    def act(self, observation, info):
        return np.array([0.0, -1.0], dtype=np.float32)


@dataclass
class WeavingDriver(BrakingDriver):
    """Holds the brake and swings the steering from ``amplitude`` to ``-amplitude`` every step."""

    amplitude: float = 0.4
    step: int = 0

    def act(self, observation, info):
        self.step += 1
        return np.array([self.amplitude * (-1) ** self.step, -1.0], dtype=np.float32)


@pytest.fixture
def circle(write_track):
    return write_track(circle_track_dict(radius_m=120.0, half_width_m=6.0))


@pytest.mark.slow
def test_centre_line_driver_distance_is_the_lap_cap(circle):
    length = load_track(circle).length_m
    results = evaluate(CentreLineDriver, [str(circle)], episodes=3, seed=0, cap=EpisodeCap(max_laps=2),
                       workers=1, progress=False)
    assert len(results) == 3
    for r in results:
        assert r.end == "lap_limit" and r.laps == 2
        # the lap counts once 2 lengths are passed; one 20 Hz step at 18 m/s adds at most 0.9 m
        assert 2 * length <= r.distance_m < 2 * length + 1.0
        assert 2 * length / 18.0 < r.sim_time_s < 2 * length / 18.0 + 15.0
    assert len({r.seed for r in results}) == 3


def test_time_cap_ends_episodes_and_braking_driver_gets_nowhere(circle):
    results = evaluate(partial(CentreLineDriver, 18.0), [str(circle)], episodes=1, seed=0,
                       cap=EpisodeCap(max_laps=3, max_sim_time_s=20.0), workers=1, progress=False)
    assert results[0].end == "time_limit" and results[0].sim_time_s == pytest.approx(20.0)
    assert 200.0 < results[0].distance_m < 20.0 * 18.0
    stuck = evaluate(BrakingDriver, [str(circle)], episodes=2, seed=0, workers=1, progress=False)
    assert [r.end for r in stuck] == ["stuck", "stuck"]
    assert all(abs(r.distance_m) < 0.5 and r.laps == 0 for r in stuck)


@pytest.mark.slow
def test_summary_table_json_and_plot(circle, tmp_path):
    cap = EpisodeCap(max_laps=1)
    results = evaluate(CentreLineDriver, [str(circle)], episodes=2, seed=3, cap=cap, workers=1, progress=False)
    results += evaluate(BrakingDriver, ["sweepfield"], episodes=1, seed=3, cap=cap, workers=1, progress=False)
    rows = summarise(results, "scripted")
    circle_row, sweep_row = rows
    distances = [r.distance_m for r in results[:2]]
    assert circle_row["min_m"] == round(min(distances), 1) and circle_row["max_m"] == round(max(distances), 1)
    assert circle_row["mean_m"] == round(float(np.mean(distances)), 1)
    assert circle_row["laps"] == 2 and circle_row["full_lap"] and circle_row["ends"] == {"lap_limit": 2}
    assert sweep_row["split"] == "train" and not sweep_row["full_lap"] and sweep_row["ends"] == {"stuck": 1}
    table = format_table(rows, cap)
    assert "circle" in table and "Sweepfield" in table and "1 laps" in table
    write_json(tmp_path / "eval.json", rows, {"scripted": results}, cap, {"driver": "scripted"})
    document = json.loads((tmp_path / "eval.json").read_text())
    for key in ("track", "split", "episodes", "min_m", "mean_m", "max_m", "laps", "full_lap"):
        assert key in document["tracks"][0]
    assert len(document["episodes"]) == 3
    plot_distances(rows, tmp_path / "eval.png", cap)
    assert (tmp_path / "eval.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.slow
def test_parallel_workers_give_the_same_results(circle):
    kwargs = dict(tracks=[str(circle)], episodes=2, seed=5, cap=EpisodeCap(max_laps=1), progress=False)
    assert evaluate(CentreLineDriver, workers=2, **kwargs) == evaluate(CentreLineDriver, workers=1, **kwargs)


def test_steer_change_measures_weaving_on_the_clipped_action(circle):
    steady, = evaluate(BrakingDriver, [str(circle)], episodes=1, seed=0, workers=1, progress=False)
    weaving, = evaluate(partial(WeavingDriver, amplitude=0.4), [str(circle)], episodes=1, seed=0, workers=1,
                        progress=False)
    beyond_lock, = evaluate(partial(WeavingDriver, amplitude=1.5), [str(circle)], episodes=1, seed=0, workers=1,
                            progress=False)
    assert steady.steer_change == 0.0 and weaving.steps > 10
    assert weaving.steer_change == pytest.approx(0.8) and beyond_lock.steer_change == pytest.approx(2.0)
    assert summarise([weaving], "weaving")[0]["steer_change"] == 0.8
