import re
import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from racing.cli import app
from tests.conftest import REAL_TRACKS

runner = CliRunner()


def test_tracks_list_names_every_split():
    result = runner.invoke(app, ["tracks", "list"])
    assert result.exit_code == 0
    for name in ("Sweepfield", "Meadow", "Harbour", "Switchback", "Monza"):
        assert name in result.output
    directions = re.findall(r"\b(anticlockwise|clockwise)\b", result.output)
    assert {"anticlockwise", "clockwise"} <= set(directions)


@pytest.mark.slow
def test_tracks_show_writes_png(tmp_path):
    out = tmp_path / "meadow.png"
    result = runner.invoke(app, ["tracks", "show", "meadow", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_import_real_circuit_and_reject_suzuka(tmp_path):
    out = tmp_path / "spielberg.json"
    result = runner.invoke(app, ["tracks", "import", str(REAL_TRACKS / "Spielberg.csv"), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert json.loads(out.read_text())["name"] == "Spielberg"
    bad = tmp_path / "suzuka.json"
    result = runner.invoke(app, ["tracks", "import", str(REAL_TRACKS / "Suzuka.csv"), "--out", str(bad)])
    assert result.exit_code == 2
    assert "centre line crosses itself" in result.output
    assert not bad.exists()


def test_bad_track_file_exits_non_zero_without_traceback(tmp_path):
    broken = tmp_path / "broken.json"
    broken.write_text('{"format": "racing-track", "version": 1}')
    result = runner.invoke(app, ["tracks", "show", str(broken), "--out", str(tmp_path / "x.png")])
    assert result.exit_code == 2
    assert "broken.json" in result.output and "missing" in result.output
    assert "Traceback" not in result.output


def test_generate_is_seeded(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    for path in (a, b):
        assert runner.invoke(app, ["tracks", "generate", "--seed", "11", "--out", str(path)]).exit_code == 0
    assert a.read_text() == b.read_text()
    circuit = tmp_path / "circuit.json"
    result = runner.invoke(app, ["tracks", "generate", "--seed", "11", "--style", "circuit", "--out", str(circuit)])
    assert result.exit_code == 0 and "procedural-circuit-11" in result.output
    result = runner.invoke(app, ["tracks", "generate", "--seed", "11", "--style", "curvy", "--out", str(circuit)])
    assert result.exit_code == 2 and "unknown style 'curvy'" in result.output


def test_bench_runs_and_reports_the_breakdown():
    result = runner.invoke(app, ["bench", "--steps", "1000", "--repeats", "1", "--modes", "sonar"])
    assert result.exit_code == 0, result.output
    line = next(l for l in result.output.splitlines() if l.startswith("sonar"))
    assert float(line.split()[1]) > 0


@pytest.mark.slow
def test_train_agent_then_evaluate_it(tmp_path, circle_track_file):
    config = tmp_path / "agent.toml"
    config.write_text("total_steps = 1024\nn_envs = 2\nn_steps = 256\nbatch_size = 256\nn_epochs = 1\n"
                      "eval_every_steps = 100000\n")
    out = tmp_path / "run"
    result = runner.invoke(app, ["train-agent", "--config", str(config), "--out", str(out), "--seed", "2",
                                 "--no-progress"])
    assert result.exit_code == 0, result.output
    assert "trained 1,024 steps" in result.output and (out / "last.zip").exists()
    report = tmp_path / "eval.json"
    result = runner.invoke(app, ["evaluate", "--agent", str(out / "last.zip"), "--tracks", str(circle_track_file),
                                 "--episodes", "2", "--workers", "1", "--json", str(report), "--no-progress"])
    assert result.exit_code == 0, result.output
    assert "circle" in result.output and "min m" in result.output
    row = json.loads(report.read_text())["tracks"][0]
    assert row["track"] == "circle" and row["episodes"] == 2 and row["min_m"] <= row["mean_m"] <= row["max_m"]


@pytest.mark.slow
def test_select_agent_keeps_the_checkpoint_that_drives_furthest(tmp_path, circle_track_file):
    from racing.shipped import SONAR_AGENT

    config = tmp_path / "agent.toml"
    config.write_text("total_steps = 512\nn_envs = 2\nn_steps = 256\nbatch_size = 256\nn_epochs = 1\n")
    assert runner.invoke(app, ["train-agent", "--config", str(config), "--out", str(tmp_path / "run"),
                               "--no-progress"]).exit_code == 0
    untrained, chosen, report = tmp_path / "run" / "last.zip", tmp_path / "chosen.zip", tmp_path / "select.json"
    result = runner.invoke(app, ["select-agent", str(untrained), str(SONAR_AGENT), "--tracks", str(circle_track_file),
                                 "--episodes", "2", "--workers", "1", "--out", str(chosen), "--json", str(report),
                                 "--no-progress"])
    assert result.exit_code == 0, result.output
    assert chosen.read_bytes() == SONAR_AGENT.read_bytes()
    scores = {Path(c["path"]).name: c for c in json.loads(report.read_text())["checkpoints"]}
    assert scores["agent.zip"]["mean_m"] > scores["last.zip"]["mean_m"] and scores["agent.zip"]["tracks_lapped"] == 1
    assert all(c["track_means_m"] == [pytest.approx(c["mean_m"], abs=0.1)] for c in scores.values())
    result = runner.invoke(app, ["select-agent", str(SONAR_AGENT), "--tracks", "switchback"])
    assert result.exit_code == 2 and "test track cannot select" in result.output
    result = runner.invoke(app, ["select-agent", str(tmp_path / "missing.zip"), "--tracks", "meadow"])
    assert result.exit_code == 2 and "missing.zip: no such checkpoint" in result.output


def test_train_agent_rejects_bad_config_and_held_out_tracks(tmp_path):
    config = tmp_path / "agent.toml"
    config.write_text("n_env = 2\n")
    result = runner.invoke(app, ["train-agent", "--config", str(config), "--out", str(tmp_path / "run")])
    assert result.exit_code == 2 and "agent.toml: n_env: unknown key" in result.output
    config.write_text('train_tracks = ["meadow"]\n')
    result = runner.invoke(app, ["train-agent", "--config", str(config), "--out", str(tmp_path / "run")])
    assert result.exit_code == 2 and "dev track" in result.output
    assert "Traceback" not in result.output


def test_evaluate_names_bad_inputs(tmp_path):
    result = runner.invoke(app, ["evaluate", "--tracks", "nowhere"])
    assert result.exit_code == 2 and "nowhere: no such track" in result.output
    result = runner.invoke(app, ["evaluate", "--tracks", "split:holdout"])
    assert result.exit_code == 2 and "unknown split 'holdout'" in result.output
    result = runner.invoke(app, ["evaluate", "--agent", str(tmp_path / "missing.zip"), "--tracks", "meadow"])
    assert result.exit_code == 2 and "missing.zip: no such checkpoint" in result.output
    result = runner.invoke(app, ["evaluate", "--driver", "telepathy"])
    assert result.exit_code == 2 and "unknown driver 'telepathy'" in result.output


@pytest.mark.slow
def test_collect_train_perception_and_evaluate_from_pixels(tmp_path):
    data = tmp_path / "data"
    result = runner.invoke(app, ["collect", "--out", str(data), "--train-frames", "40", "--dev-frames", "20",
                                 "--test-frames", "20", "--shard-rows", "20", "--procedural-tracks", "0",
                                 "--test-tracks", "harbour", "--workers", "1", "--no-progress"])
    assert result.exit_code == 0, result.output
    assert "40 train, 20 dev, 20 test frames in 4 shards" in result.output
    result = runner.invoke(app, ["plot-weightings", "--data", str(data), "--out", str(tmp_path / "w.png")])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "w.png").read_bytes()[:4] == b"\x89PNG"
    out = tmp_path / "cnn"
    result = runner.invoke(app, ["train-perception", "--data", str(data), "--out", str(out), "--weighting", "heuristic",
                                 "--epochs", "1", "--threads", "1", "--no-progress"])
    assert result.exit_code == 0, result.output
    assert "best epoch 1: test |error|" in result.output
    result = runner.invoke(app, ["evaluate", "--driver", "sonar,pixels", "--perception",
                                 str(out / "perception.safetensors"), "--tracks", "meadow", "--episodes", "1",
                                 "--max-seconds", "5", "--workers", "1", "--no-progress",
                                 "--json", str(tmp_path / "e.json")])
    assert result.exit_code == 0, result.output
    rows = json.loads((tmp_path / "e.json").read_text())["tracks"]
    assert [(r["track"], r["driver"]) for r in rows] == [("Meadow", "sonar"), ("Meadow", "pixels")]


def test_perception_commands_name_bad_inputs(tmp_path):
    result = runner.invoke(app, ["collect", "--out", str(tmp_path / "d"), "--train-tracks", "meadow"])
    assert result.exit_code == 2 and "'meadow' is a dev track" in result.output
    result = runner.invoke(app, ["train-perception", "--data", str(tmp_path)])
    assert result.exit_code == 2 and "no manifest" in result.output
    result = runner.invoke(app, ["train-perception", "--data", str(tmp_path), "--weighting", "cubic"])
    assert result.exit_code == 2 and "weighting: must be one of" in result.output
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x00" * 10)
    result = runner.invoke(app, ["evaluate", "--driver", "pixels", "--perception", str(bad), "--tracks", "meadow"])
    assert result.exit_code == 2 and "bad.safetensors: not a readable safetensors file" in result.output
    result = runner.invoke(app, ["evaluate", "--driver", "ray-cnn", "--weighting", "cubic"])
    assert result.exit_code == 2 and "unknown weighting 'cubic'" in result.output
    assert "Traceback" not in result.output


def test_train_perception_has_one_default_for_both_trainers():
    """Its options take their defaults from the config they set, and its help states one: the ray
    CNN's and the segmenter's must agree."""
    from racing.cli.perception import TRAINING_OPTIONS
    from racing.perception.segmentation.train import SegmenterTrainConfig
    from racing.perception.sonarnet.train import PerceptionTrainConfig

    shared = set(TRAINING_OPTIONS) - {"task"}
    assert shared and all(getattr(PerceptionTrainConfig, k) == getattr(SegmenterTrainConfig, k) for k in shared)
    result = runner.invoke(app, ["train-perception", "--help"], env={"COLUMNS": "400"})
    assert "(default 10)" in result.output and "(default 0.001)" in result.output


@pytest.mark.slow
def test_train_coupled_smoke_checkpoints_both_sides(tmp_path):
    from racing.agents.policy import SonarAgent
    from racing.perception.common.checkpoint import read_perception_metadata

    out = tmp_path / "coupled"
    result = runner.invoke(app, ["train-coupled", "--out", str(out), "--iterations", "1", "--envs", "2",
                                 "--rollout-steps", "16", "--batch-size", "16", "--epochs", "1",
                                 "--eval-tracks", "procedural:1000000", "--eval-seconds", "5", "--eval-episodes", "2",
                                 "--supervised-weight", "10", "--threads", "1", "--no-progress"])
    assert result.exit_code == 0, result.output
    assert "iteration  0 (plug and play)" in result.output and "iteration  1:" in result.output
    history = json.loads((out / "history.json").read_text())
    assert [h["iteration"] for h in history] == [0, 1] and history[1]["steps"] == 32
    assert 0.0 < history[1]["cnn_mse"] < 1.0
    recorded = read_perception_metadata(out / "last" / "perception.safetensors")["coupled"]["config"]
    assert recorded["perception"]["supervised_weight"] == 10.0 and recorded["eval_episodes"] == 2
    for directory in (out, out / "last"):
        SonarAgent.load(directory / "agent.zip")
        assert "coupled" in read_perception_metadata(directory / "perception.safetensors")
    assert (out / "rollout_distance.png").read_bytes()[:4] == b"\x89PNG"
    assert SonarAgent.load(out / "last" / "agent.zip").metadata["coupled"]["iteration"] == 1


@pytest.mark.slow
def test_train_coupled_retrains_a_segmenter_through_the_soft_oracle(tmp_path):
    import torch
    from safetensors.torch import load_file

    from racing.agents.policy import SonarAgent
    from racing.perception.common.checkpoint import read_perception_metadata
    from racing.perception.segmentation.model import load_segmenter
    from racing.shipped import SEGMENTER

    out, recipe = tmp_path / "coupled", tmp_path / "recipe.toml"
    recipe.write_text("episode_steps = 10\n")  # episodes cut in the rollout: the memory's tail and reset
    result = runner.invoke(app, ["train-coupled", "--config", str(recipe), "--perception", str(SEGMENTER),
                                 "--out", str(out),
                                 "--iterations", "1", "--envs", "2", "--rollout-steps", "24", "--batch-size", "24",
                                 "--epochs", "1", "--perception-lr", "1e-4", "--eval-tracks", "procedural:1000000",
                                 "--eval-seconds", "3", "--threads", "1", "--no-progress"])
    assert result.exit_code == 0, result.output
    history = json.loads((out / "history.json").read_text())
    assert [h["iteration"] for h in history] == [0, 1] and history[1]["steps"] == 48
    assert history[1]["train_episodes"] == 4
    assert 0.0 < history[1]["cnn_cross_entropy"] < 1.0  # the shipped segmenter, on frames it has not seen
    recorded = read_perception_metadata(out / "last" / "perception.safetensors")["coupled"]
    assert recorded["config"]["segmenter"]["learning_rate"] == 1e-4
    assert SonarAgent.load(out / "last" / "agent.zip").metadata["coupled"]["agent"].endswith("pixel-pipeline/agent.zip")
    start, retrained = load_file(str(SEGMENTER)), load_file(str(out / "last" / "perception.safetensors"))
    assert any(not torch.equal(start[name], retrained[name]) for name in start)
    for directory in (out, out / "last"):
        SonarAgent.load(directory / "agent.zip")
        load_segmenter(directory / "perception.safetensors")


def test_train_coupled_keeps_held_out_tracks_out():
    result = runner.invoke(app, ["train-coupled", "--eval-tracks", "meadow"])
    assert result.exit_code == 2 and "meadow: a dev track cannot score the coupled pair" in result.output
    result = runner.invoke(app, ["evaluate", "--tracks", "procedural:wavy:3"])
    assert result.exit_code == 2 and "unknown style 'wavy'" in result.output


@pytest.mark.slow
def test_a_model_folder_stands_for_the_checkpoint_inside_it(tmp_path):
    out = tmp_path / "eval.json"
    result = runner.invoke(app, ["evaluate", "--driver", "pixels", "--agent", "models/pixel-pipeline", "--perception",
                                 "models/segmenter-ce", "--tracks", "meadow", "--episodes", "1", "--max-seconds", "1",
                                 "--workers", "1", "--no-progress", "--json", str(out)])
    assert result.exit_code == 0, result.output
    loaded = json.loads(out.read_text())["loaded"]["pixels"]
    assert [Path(p).name for p in loaded] == ["agent.zip", "perception.safetensors"]
