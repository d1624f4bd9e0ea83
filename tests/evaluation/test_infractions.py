"""Lap times, pace and the drive-on infraction metrics of an evaluation."""

import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from racing.cli import app
from racing.envs.scripted import CentreLineDriver
from racing.envs.track_env import TrackEnvConfig
from racing.evaluation.reference import reference_lap
from racing.evaluation.report import format_table, summarise
from racing.evaluation.rollout import EpisodeCap, evaluate, run_episode
from racing.sim.car import CarParams
from racing.tracks.io import load_track
from tests.conftest import circle_track_dict

runner = CliRunner()


@pytest.fixture
def circle(write_track):
    return write_track(circle_track_dict(radius_m=120.0, half_width_m=6.0))


class HoldDriver:
    """Holds one action: ``[0.15, 1.0]`` drives off the left of the road at full throttle."""

    env_config = TrackEnvConfig()
    observation = "sonar"

    def __init__(self, action=(0.15, 1.0)):
        self.action = np.array(action, dtype=np.float32)

    def wrap_env(self, env):
        return env

    def reset(self):
        pass

    def act(self, observation, info):
        return self.action


class OffTrackAt:
    """An env stand-in, 20 steps a second, off the road at the given times (s) and nowhere else."""

    def __init__(self, track, off_times, end_s):
        self.unwrapped = self
        self.track = track
        self.config = TrackEnvConfig()
        self.off_steps = {round(t * 20) for t in off_times}
        self.end_step = round(end_s * 20)

    def _info(self, step):
        return {"distance_m": 10.0 * step, "laps": 0, "sim_time_s": step / 20, "off_track": step in self.off_steps,
                "termination": None, "truncation": None}

    def reset(self, seed=None):
        self.step_count = 0
        return None, self._info(0)

    def step(self, action):
        self.step_count += 1
        return None, 0.0, False, self.step_count >= self.end_step, self._info(self.step_count)


def test_off_track_touches_within_two_seconds_are_one_event(circle):
    track = load_track(circle)
    touches = [1.0, 1.05, 1.1, 2.5, 3.0, 4.95]  # gaps under 2 s: one event
    later = [7.0, 7.05]  # 2.05 s after the last touch: a second
    result = run_episode(HoldDriver(), OffTrackAt(track, touches + later + [9.1], end_s=12.0), 0, 0)
    assert result.off_track_events == 3 and result.barrier_contacts == 0 and result.end == "time_limit"
    assert run_episode(HoldDriver(), OffTrackAt(track, [], end_s=3.0), 0, 0).off_track_events == 0


def test_drive_on_runs_off_the_road_into_the_barrier():
    cap = EpisodeCap(max_laps=1, max_sim_time_s=100.0)
    stopped, = evaluate(HoldDriver, ["meadow"], episodes=1, seed=0, cap=cap, workers=1, progress=False)
    driven_on, = evaluate(HoldDriver, ["meadow"], episodes=1, seed=0, cap=EpisodeCap(1, 100.0, drive_on=True),
                          workers=1, progress=False)
    assert stopped.end == "off_track" and stopped.off_track_events == 1 and stopped.barrier_contacts == 0
    assert driven_on.end == "crashed" and driven_on.off_track_events == 1 and driven_on.barrier_contacts == 1
    assert driven_on.sim_time_s > stopped.sim_time_s and driven_on.distance_m > stopped.distance_m
    share = max(driven_on.distance_m / driven_on.lap_length_m, driven_on.sim_time_s / 100.0)
    assert driven_on.drive_share(cap) == pytest.approx(share) and 0.0 < share < 1.0
    row, = summarise([driven_on], "hold", cap)
    assert row["km"] == pytest.approx(driven_on.distance_m / 1000, abs=1e-3)
    assert row["km_per_off_track"] == row["km_per_barrier_contact"] == pytest.approx(row["km"], abs=1e-3)
    assert row["lap_s"] is None and row["pace"] is None
    drive_on_table = format_table([row], EpisodeCap(1, 100.0, drive_on=True))
    assert "km/off" in drive_on_table and "km/off" not in format_table([row], cap)


@pytest.mark.slow
def test_lap_times_and_pace_against_the_reference(circle):
    cap = EpisodeCap(max_laps=2)
    results = evaluate(CentreLineDriver, [str(circle)], episodes=2, seed=0, cap=cap, workers=1, progress=False)
    reference = reference_lap(load_track(circle), CarParams())
    for r in results:
        first, second = r.lap_times_s
        assert first + second == pytest.approx(r.sim_time_s)
        assert second == pytest.approx(r.lap_length_m / 18.0, rel=0.05) and first > second
        assert r.reference_times_s == (reference.standing_lap_s, reference.lap_s)
        assert r.off_track_events == 0 and r.drive_share(cap) == 1.0
    row, = summarise(results, "scripted", cap)
    laps = [t for r in results for t in r.lap_times_s]
    assert row["lap_s"] == pytest.approx(np.mean(laps), abs=0.01)
    assert row["reference_lap_s"] == pytest.approx((reference.standing_lap_s + reference.lap_s) / 2, abs=0.01)
    assert row["pace"] == pytest.approx(row["reference_lap_s"] / row["lap_s"], abs=2e-3) and row["pace"] < 0.6
    assert row["km_per_off_track"] is None and ">3.0" in format_table([row], EpisodeCap(2, drive_on=True))


@pytest.mark.slow
def test_tracks_reference_prints_plots_and_drives_the_agent(write_track, tmp_path):
    small = write_track(circle_track_dict(radius_m=60.0, half_width_m=6.0))
    result = runner.invoke(app, ["tracks", "reference", str(small), "--plot", str(tmp_path / "ref.png"),
                                 "--agent", "models/sonar-agent/agent.zip"])
    assert result.exit_code == 0, result.output
    reference = reference_lap(load_track(small), CarParams())
    assert f"reference lap {reference.lap_s:.1f} s" in result.output
    assert reference.lap_s == pytest.approx(2 * math.pi * 60.0 / reference.speed_mps.mean(), rel=1e-3)
    assert "agent lap 1" in result.output
    assert (tmp_path / "ref.png").read_bytes()[:4] == b"\x89PNG"
    result = runner.invoke(app, ["tracks", "reference", "meadow", "--line", "racing"])
    assert result.exit_code == 2 and "error: --line: unknown line 'racing'" in result.output
    result = runner.invoke(app, ["tracks", "reference", "nowhere"])
    assert result.exit_code == 2 and "nowhere: no such track" in result.output
    result = runner.invoke(app, ["tracks", "reference", "meadow", "--agent", str(tmp_path / "missing.zip")])
    assert result.exit_code == 2 and "missing.zip: no such checkpoint" in result.output


@pytest.mark.slow
def test_evaluate_drive_on_writes_the_infraction_metrics(circle, tmp_path):
    out = tmp_path / "eval.json"
    result = runner.invoke(app, ["evaluate", "--tracks", str(circle), "--episodes", "1", "--max-laps", "1",
                                 "--drive-on", "--workers", "1", "--no-progress", "--json", str(out),
                                 "--plot", str(tmp_path / "eval.png")])
    assert result.exit_code == 0, result.output
    assert "km/off" in result.output and "pace" in result.output
    document = json.loads(out.read_text())
    assert document["cap"]["drive_on"] is True
    row, = document["tracks"]
    for key in ("lap_s", "reference_lap_s", "pace", "drive_share", "km", "km_per_h", "km_per_off_track",
                "km_per_barrier_contact"):
        assert key in row
    assert document["episodes"][0]["lap_times_s"] and (tmp_path / "eval.png").read_bytes()[:4] == b"\x89PNG"
