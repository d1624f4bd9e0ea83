"""Telemetry records the episode evaluate reports, in the documented schema; the map puts the line
on the track and the end marker where the car ended."""

from dataclasses import dataclass, field

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree
from typer.testing import CliRunner

import racing.evaluation.telemetry as telemetry_module
from racing.agents.policy import SonarAgent
from racing.cli import app
from racing.coupling.oracle_driver import OracleDriver
from racing.coupling.pixel_driver import PixelDriver
from racing.envs.scripted import CentreLineDriver, centre_line_action
from racing.envs.track_env import TrackEnvConfig
from racing.evaluation.rollout import EpisodeCap, evaluate
from racing.evaluation.telemetry import FIELDS, OPTIONAL_FIELDS, TelemetryError, load, record, save
from racing.evaluation.telemetry_plots import map_figure, plot_end, speed_figure
from racing.shipped import RAY_CNN_AGENT, ray_cnn
from racing.sim.world import WorldConfig
from racing.tracks.catalog import resolve_source
from tests.conftest import circle_track_dict

pytestmark = pytest.mark.slow  # see pyproject.toml: python -m pytest -m "not slow"


@dataclass
class _VeersLeft:
    """Follows the centre line for ``follow_s``, then steers full left: it leaves the road on a straight."""

    follow_s: float = 4.0
    env_config: TrackEnvConfig = field(default_factory=TrackEnvConfig)
    observation: str = "sonar"

    def wrap_env(self, env):
        return env

    def reset(self) -> None:
        pass

    def act(self, observation, info):
        action = centre_line_action(info, 20.0)
        if info["sim_time_s"] >= self.follow_s:
            action[0] = 1.0
        return action


def _markers(ax, marker: str) -> list[tuple[float, float]]:
    return [(float(line.get_xdata()[0]), float(line.get_ydata()[0])) for line in ax.get_lines()
            if line.get_marker() == marker]


def test_the_line_of_a_lapping_driver_lies_on_the_track_and_the_file_keeps_the_schema(tmp_path):
    track = resolve_source("meadow").track
    telemetry, result = record(CentreLineDriver(target_speed_mps=30.0), "centre", "meadow", 5, EpisodeCap(max_laps=1))
    assert result.end == "lap_limit" and telemetry.end == "lap_limit" and telemetry.laps[-1] == 1
    assert telemetry.rows == result.steps + 1 and telemetry.distance_m[-1] == result.distance_m
    # every recorded pose lies on the drivable surface, where the env itself located the car
    points = np.column_stack([telemetry.x_m, telemetry.y_m])
    _, nearest = cKDTree(track.xy_m).query(points)
    across = np.einsum("ij,ij->i", points - track.xy_m[nearest], track.normal[nearest])
    kerb = WorldConfig().kerb_width_m
    assert np.all(across <= track.width_left_m[nearest] + kerb)
    assert np.all(-across <= track.width_right_m[nearest] + kerb)
    assert np.abs(across - telemetry.lateral_m).max() < 0.5
    # the lap position starts a few metres past the start line and comes round to it again
    assert 0.0 < telemetry.lap_s_m[0] < 12.0 and telemetry.lap_s_m[-1] < telemetry.lap_s_m[0] + 2.0
    assert np.all(np.diff(telemetry.t_s) > 0) and telemetry.distance_m.max() >= track.length_m
    # a sonar driver acts on the true rays; no action after the last state
    np.testing.assert_array_equal(telemetry.rays_driver_m, telemetry.rays_true_m)
    assert telemetry.rays_true_m.shape == (telemetry.rows, 19) and telemetry.rays_true_m.max() <= 200.0
    assert np.all(np.isnan(telemetry.action[-1])) and np.all(np.isfinite(telemetry.action[:-1]))
    assert telemetry.end_frames is None  # no camera

    path = tmp_path / "meadow" / "centre.npz"
    save(telemetry, path)
    assert [p.name for p in path.parent.iterdir()] == ["centre.npz"]  # no temporary file left
    with np.load(path, allow_pickle=False) as data:
        assert set(data.files) == set(FIELDS) - set(OPTIONAL_FIELDS)
    loaded = load(path)
    for name in FIELDS:
        np.testing.assert_array_equal(np.asarray(getattr(loaded, name)), np.asarray(getattr(telemetry, name)), name)
    for name in FIELDS:  # the schema the module documents is the one it writes
        assert f"``{name}``" in telemetry_module.__doc__, name

    reference, = [line for line in speed_figure([loaded]).axes[0].get_lines()
                  if line.get_label().startswith("reference")]
    assert reference.get_xdata()[0] == 0.0 and reference.get_ydata()[0] == 0.0  # the reference lap from rest
    assert track.length_m <= reference.get_xdata()[-1] <= loaded.lap_s_m[0] + loaded.distance_m[-1]
    assert reference.get_ydata().max() > 100.0
    ax = map_figure([loaded]).axes[0]
    assert _markers(ax, "o") == [(loaded.x_m[-1], loaded.y_m[-1])]  # a capped end: no X
    assert _markers(ax, "X") == []


def test_the_end_marker_is_at_the_last_pose_where_the_car_left_the_road(circle_track_file):
    telemetry, result = record(_VeersLeft(), "veers", str(circle_track_file), 0, EpisodeCap(max_laps=1))
    assert result.end == "off_track" and telemetry.end == "off_track"
    # the footprint crosses the drivable edge (6 m of road, 1 m of kerb) in the last row, not before
    half_length, half_width = 0.5 * telemetry.car_length_m, 0.5 * telemetry.car_width_m
    reach = telemetry.lateral_m + half_length * np.abs(np.sin(telemetry.heading_error_rad)) + \
        half_width * np.abs(np.cos(telemetry.heading_error_rad))
    assert reach[-1] > 7.0 and np.all(reach[:-1] <= 7.0)
    fig = map_figure([telemetry])
    assert _markers(fig.axes[0], "X") == [(telemetry.x_m[-1], telemetry.y_m[-1])]
    assert len(fig.axes[0].child_axes) == 1  # the zoom on where it left
    speed_ax = speed_figure([telemetry]).axes[0]
    assert _markers(speed_ax, "X") == [(telemetry.lap_s_m[0] + telemetry.distance_m[-1], telemetry.speed_mps[-1] * 3.6)]


@pytest.mark.parametrize("drive_on", [False, True])
def test_telemetry_records_any_episode_evaluate_reports(drive_on):
    driver = CentreLineDriver(target_speed_mps=25.0)
    cap = EpisodeCap(max_laps=1, max_sim_time_s=6.0, drive_on=drive_on)
    table = evaluate(lambda: driver, ["meadow"], episodes=2, seed=17, cap=cap, workers=1, progress=False)
    for episode in (0, 1):
        telemetry, result = record(driver, "centre", "meadow", 17, cap, episode)
        assert result == table[episode] and telemetry.episode == episode and telemetry.seed == 17
        assert telemetry.t_s[-1] == pytest.approx(table[episode].sim_time_s)
        assert telemetry.rows == table[episode].steps + 1
    assert table[0] != table[1]  # the two episodes start apart


def test_a_format_1_file_reads_as_episode_0(tmp_path):
    telemetry, _ = record(CentreLineDriver(target_speed_mps=25.0), "centre", "meadow", 3,
                          EpisodeCap(max_laps=1, max_sim_time_s=2.0))
    save(telemetry, tmp_path / "new.npz")
    with np.load(tmp_path / "new.npz") as data:
        old = {name: data[name] for name in data.files if name != "episode"}
    np.savez(tmp_path / "old.npz", **{**old, "format": np.asarray(1)})
    assert load(tmp_path / "old.npz").episode == 0


def test_a_pixel_driver_keeps_the_cnns_rays_and_its_last_frames(tmp_path):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        driver = PixelDriver.load(RAY_CNN_AGENT, ray_cnn())
        telemetry, _ = record(driver, "pixels", "spa", 4471, EpisodeCap(max_laps=1, max_sim_time_s=3.0))
        # 3 s at 20 Hz: 61 rows, the last 2 s (41 rows) of frames
        assert telemetry.rows == 61 and len(telemetry.end_frames) == 41
        np.testing.assert_array_equal(telemetry.end_rows, np.arange(20, 61))
        with torch.no_grad():
            predicted = driver.model(torch.from_numpy(telemetry.end_frames)).numpy() * telemetry.max_range_m
    finally:
        torch.set_num_threads(threads)
    np.testing.assert_allclose(telemetry.rays_driver_m[telemetry.end_rows], predicted, rtol=1e-5, atol=1e-3)
    assert np.abs(telemetry.rays_driver_m - telemetry.rays_true_m).max() > 0.5  # perceived, not the true rays
    save(telemetry, tmp_path / "pixels.npz")
    loaded = load(tmp_path / "pixels.npz")
    np.testing.assert_array_equal(loaded.end_frames, telemetry.end_frames)
    plot_end(loaded, tmp_path / "end.png")
    assert (tmp_path / "end.png").read_bytes()[:4] == b"\x89PNG"


def test_the_oracle_pixel_driver_keeps_its_last_frames_and_measured_rays():
    driver = OracleDriver(SonarAgent.load(RAY_CNN_AGENT))  # on the true segmentation: no segmenter to run
    telemetry, _ = record(driver, "oracle-truth", "meadow", 0, EpisodeCap(max_laps=1, max_sim_time_s=3.0))
    assert telemetry.rows == 61 and telemetry.end_frames.shape == (41, 3, 64, 64)
    assert np.abs(telemetry.rays_driver_m - telemetry.rays_true_m).max() > 0.5  # measured, not the true rays


def test_a_file_that_is_not_telemetry_is_refused_and_nothing_is_unpickled(tmp_path, circle_track_file):
    text = tmp_path / "text.npz"
    text.write_text("not an archive")
    pickled = tmp_path / "pickled.npz"
    np.savez(pickled, format=np.array([1, None], dtype=object))
    other = tmp_path / "other.npz"
    np.savez(other, format=np.array(1), t_s=np.zeros(3))
    for path, problem in [(text, "not an .npz archive"), (pickled, "pickled objects"), (other, "no x_m"),
                          (tmp_path / "missing.npz", "no such file")]:
        with pytest.raises(TelemetryError, match=problem):
            load(path)
    telemetry, _ = record(CentreLineDriver(), "centre", str(circle_track_file), 0, EpisodeCap(max_sim_time_s=1.0))
    save(telemetry, tmp_path / "good.npz")
    with np.load(tmp_path / "good.npz", allow_pickle=False) as data:
        arrays = dict(data)
    np.savez(tmp_path / "short.npz", **{**arrays, "speed_mps": arrays["speed_mps"][:-1]})
    with pytest.raises(TelemetryError, match="speed_mps: not one entry per row"):
        load(tmp_path / "short.npz")


def test_the_cli_records_a_track_file_and_compares_two_recordings(tmp_path, write_track):
    circle = write_track(circle_track_dict(radius_m=120.0, half_width_m=6.0))
    runner = CliRunner()
    run = runner.invoke(app, ["telemetry", "--tracks", str(circle), "--seed", "3", "--max-seconds", "8",
                              "--out", str(tmp_path / "out")])
    assert run.exit_code == 0, run.output
    assert "sonar on circle" in run.output
    assert sorted(p.name for p in (tmp_path / "out" / "circle").iterdir()) == ["map.png", "sonar.npz", "speed.png"]
    recorded = load(tmp_path / "out" / "circle" / "sonar.npz")
    assert recorded.driver == "sonar" and recorded.seed == 3 and recorded.track_source == str(circle)

    slow, _ = record(CentreLineDriver(target_speed_mps=8.0), "slow", str(circle), 3, EpisodeCap(max_sim_time_s=8.0))
    save(slow, tmp_path / "slow.npz")
    run = runner.invoke(app, ["telemetry", "compare", str(tmp_path / "out" / "circle" / "sonar.npz"),
                              str(tmp_path / "slow.npz"), "--out", str(tmp_path / "compare.png")])
    assert run.exit_code == 0, run.output
    assert (tmp_path / "compare.png").read_bytes()[:4] == b"\x89PNG"

    meadow, _ = record(CentreLineDriver(), "centre", "meadow", 0, EpisodeCap(max_sim_time_s=1.0))
    save(meadow, tmp_path / "meadow.npz")
    for args, message in [
        (["telemetry", "--out", str(tmp_path / "x")], "error: --tracks: required"),
        (["telemetry", "--tracks", "nowhere", "--out", str(tmp_path / "x")], "error: nowhere: no such track"),
        (["telemetry", "compare", str(tmp_path / "slow.npz"), str(tmp_path / "meadow.npz"), "--out",
          str(tmp_path / "c.png")], f"error: {tmp_path / 'meadow.npz'}: recorded on Meadow, not on circle"),
        (["telemetry", "compare", str(tmp_path / "slow.npz"), "sonar", "--out", str(tmp_path / "c.png")],
         "error: sonar: a driver to record needs --track"),
        (["telemetry", "compare", str(tmp_path / "slow.npz"), "sonar:gradient", "--track", "meadow", "--out",
          str(tmp_path / "c.png")], "error: sonar:gradient: only ray-cnn takes a :WEIGHTING"),
    ]:
        run = runner.invoke(app, args)
        assert run.exit_code == 2 and message in run.output and "Traceback" not in run.output, (args, run.output)
    assert not (tmp_path / "x").exists() and not (tmp_path / "c.png").exists()
