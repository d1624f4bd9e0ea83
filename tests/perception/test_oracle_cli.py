"""evaluate-oracle, plot-oracle, --driver oracle and the module bench, on a tiny dataset."""

import json
from functools import partial

import pytest
from typer.testing import CliRunner

from racing.agents.policy import SonarAgent
from racing.cli import app
from racing.coupling.bench import module_bench, module_setup
from racing.perception.common.collect import CollectConfig, collect
from racing.shipped import RAY_CNN_AGENT, ray_cnn

pytestmark = pytest.mark.slow  # see pyproject.toml: python -m pytest -m "not slow"

runner = CliRunner()


@pytest.fixture(scope="module")
def uniform_dataset(tmp_path_factory):
    """48 test frames collected by the pixel pipeline's agent: the uniform rays the shipped CNNs predict."""
    directory = tmp_path_factory.mktemp("uniform")
    config = CollectConfig(train_frames=0, dev_frames=0, test_frames=48, shard_rows=48, test_tracks=("harbour",),
                           max_episode_steps=150)
    collect(partial(SonarAgent.load, RAY_CNN_AGENT), config, directory, {"path": "pixel agent"}, workers=1,
            progress=False)
    return directory


def test_evaluate_oracle_reports_iou_and_rays_on_the_truth(uniform_dataset, tmp_path):
    out = tmp_path / "oracle.json"
    result = runner.invoke(app, ["evaluate-oracle", "--data", str(uniform_dataset), "--online-tracks", "",
                                 "--json", str(out), "--plot", str(tmp_path / "oracle.png")])
    assert result.exit_code == 0, result.output
    report = json.loads(out.read_text())
    truth = report["sources"]["truth"]
    assert truth["iou"]["threshold"] == truth["iou"]["weighted"] == 1.0  # the one-hot is the truth itself
    assert truth["iou"]["weighted_smoothed"] < 1.0
    assert [r["angle_deg"] for r in truth["rays"]] == [float(a) for a in range(-90, 91, 10)]
    assert set(truth["in_view_angles"]) <= {float(a) for a in range(-50, 51, 10)}
    assert all(r["oracle_mae_m"] is None for r in truth["rays"] if abs(r["angle_deg"]) >= 60)  # never in view
    assert (tmp_path / "oracle.png").stat().st_size > 10_000
    assert "beats SonarNet" in result.output


def test_plot_oracle_draws_a_frame(uniform_dataset, tmp_path):
    out = tmp_path / "frame.png"
    result = runner.invoke(app, ["plot-oracle", "--data", str(uniform_dataset), "--out", str(out), "--index", "3"])
    assert result.exit_code == 0, result.output
    assert out.stat().st_size > 10_000 and "frame 3 of test" in result.output


@pytest.mark.parametrize("args, names", [
    (["plot-oracle", "--index", "100000"], "--index"),
    (["plot-oracle", "--mode", "mean"], "--mode"),
    (["plot-oracle", "--t", "1.5"], "--t"),
    (["evaluate-oracle", "--cut", "1.0", "--online-tracks", ""], "--cut"),
    (["evaluate-oracle", "--smoothing", "-1", "--online-tracks", ""], "--smoothing"),
    (["evaluate-oracle", "--segmenter", "nowhere.safetensors", "--online-tracks", ""], "nowhere.safetensors"),
])
def test_oracle_commands_name_bad_inputs(uniform_dataset, tmp_path, args, names):
    extra = ["--out", str(tmp_path / "f.png")] if args[0] == "plot-oracle" else []
    result = runner.invoke(app, [*args, "--data", str(uniform_dataset), *extra])
    assert result.exit_code == 2, result.output
    line, = result.output.strip().splitlines()
    assert line.startswith("error: ") and names in line, line


def test_evaluate_oracle_refuses_a_cnn_of_other_rays_and_goes_without_the_default_one(tiny_dataset):
    result = runner.invoke(app, ["evaluate-oracle", "--data", str(tiny_dataset), "--online-tracks", "",
                                 "--sonarnet", str(ray_cnn())])
    assert result.exit_code == 2 and "trained for ray angles" in result.output, result.output
    result = runner.invoke(app, ["evaluate-oracle", "--data", str(tiny_dataset), "--online-tracks", ""])
    assert result.exit_code == 0, result.output
    assert "no SonarNet beside it" in result.output and "the soft cast (temperature 0.05) is" in result.output


def test_evaluate_names_a_missing_segmenter():
    result = runner.invoke(app, ["evaluate", "--driver", "pixels", "--perception", "nowhere.safetensors",
                                 "--tracks", "meadow"])
    assert result.exit_code == 2 and "nowhere.safetensors: no such perception checkpoint" in result.output


def test_module_bench_reports_time_and_memory_of_a_fresh_process():
    setup = module_setup(RAY_CNN_AGENT, None, ray_cnn(), "meadow")
    result = module_bench("rays", setup, repeats=3)
    assert set(result) == {"ms_batch1", "ms_batch64", "peak_mb", "base_mb"}
    assert result["peak_mb"] >= result["base_mb"] > 50  # a Python process with torch imported
