import json

import numpy as np
import pytest
import torch
from safetensors.torch import safe_open, save_file

from racing.perception.common.checkpoint import (PerceptionCheckpointError, load_perception, read_perception_metadata,
                                          save_perception)
from racing.perception.common.dataset import load_split
from racing.perception.sonarnet.model import SonarNet, SonarNetConfig
from racing.configuration import ConfigError
from racing.errors import TrainingDiverged
from racing.perception.sonarnet.train import PerceptionTrainConfig, predict, train_perception

from tests.perception.conftest import assert_trained_as_recorded

pytestmark = pytest.mark.slow  # see pyproject.toml: python -m pytest -m "not slow"

SMALL = SonarNetConfig(encoder_channels=(8, 16, 32, 64), bottleneck_channels=64)


@pytest.fixture(scope="module")
def trained(tiny_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("perception")
    config = PerceptionTrainConfig(weighting="gradient", epochs=2, batch_size=32, model=SMALL, torch_threads=1)
    return train_perception(tiny_dataset, out, config, progress=False, log=lambda line: None), out


def test_training_writes_the_best_checkpoint_figures_and_metrics(trained, tiny_dataset):
    result, out = trained
    for name in ("perception.safetensors", "history.json", "metrics.json", "loss_curves.png", "sample.png",
                 "ray_error.png"):
        assert (out / name).stat().st_size > 0, name
    history = json.loads((out / "history.json").read_text())
    assert [h["epoch"] for h in history] == [1, 2]
    assert result.best_epoch == min(history, key=lambda h: h["dev_loss"])["epoch"]
    metadata = read_perception_metadata(result.checkpoint)
    assert metadata["weighting"] == "gradient" and metadata["model"]["encoder_channels"] == [8, 16, 32, 64]
    assert len(metadata["test"]["per_ray_mae_m"]) == 19
    # the checkpoint reproduces the reported test error
    model, _ = load_perception(result.checkpoint)
    test = load_split(tiny_dataset, "test")
    mae_m = np.abs(predict(model, test.frames) - test.sonar).mean() * 200.0
    assert mae_m == pytest.approx(result.test["mae_m"], rel=1e-4)


def test_same_seed_same_weights(trained, tiny_dataset, tmp_path):
    result, _ = trained
    assert_trained_as_recorded(result.checkpoint, load_perception, "train_sonarnet")
    config = PerceptionTrainConfig(weighting="gradient", epochs=2, batch_size=32, model=SMALL, torch_threads=1)
    again = train_perception(tiny_dataset, tmp_path, config, progress=False, log=lambda line: None)
    a, _ = load_perception(result.checkpoint)
    b, _ = load_perception(again.checkpoint)
    for (name, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items()):
        assert torch.equal(x, y), name


def test_bad_checkpoints_are_named(tmp_path, trained):
    missing = tmp_path / "none.safetensors"
    with pytest.raises(PerceptionCheckpointError, match="no such perception checkpoint"):
        load_perception(missing)
    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(b"not a safetensors file at all")
    with pytest.raises(PerceptionCheckpointError, match="garbage.safetensors: not a readable safetensors"):
        load_perception(garbage)
    foreign = tmp_path / "foreign.safetensors"
    save_file({"w": torch.zeros(2)}, str(foreign))
    with pytest.raises(PerceptionCheckpointError, match="no racing metadata"):
        load_perception(foreign)
    with pytest.raises(PerceptionCheckpointError, match="is a directory"):
        load_perception(tmp_path)
    result, _ = trained
    model, metadata = load_perception(result.checkpoint)
    header = {key: value for key, value in metadata.items() if key not in ("format", "format_version",
                                                                           "racing_version", "model")}
    short = tmp_path / "short.safetensors"
    save_perception(short, model, {**header, "ray_angles_deg": metadata["ray_angles_deg"][:-1]})
    with pytest.raises(PerceptionCheckpointError, match="short.safetensors: ray_angles_deg must be 19 finite angles"):
        load_perception(short)
    nan = tmp_path / "nan.safetensors"
    state = {k: v.contiguous() for k, v in model.state_dict().items()}
    state = {k: torch.full_like(v, float("nan")) if v.is_floating_point() else v for k, v in state.items()}
    with safe_open(str(result.checkpoint), framework="pt") as handle:
        save_file(state, str(nan), metadata=handle.metadata())
    with pytest.raises(PerceptionCheckpointError, match="nan.safetensors: weights .* have NaN or infinite values"):
        load_perception(nan)
    huge = tmp_path / "huge.safetensors"
    with safe_open(str(result.checkpoint), framework="pt") as handle:
        header = json.loads(handle.metadata()["racing"])
    header["model"]["encoder_channels"] = [10**6, 16, 32, 64]
    save_file(state, str(huge), metadata={"racing": json.dumps(header)})
    with pytest.raises(PerceptionCheckpointError, match="huge.safetensors: unusable model config "
                                                        r"\(encoder_channels: must be whole numbers from 1 to 1024"):
        load_perception(huge)


def test_a_diverging_loss_stops_training_and_says_so(tiny_dataset, tmp_path, monkeypatch):
    monkeypatch.setattr(SonarNet, "forward", lambda self, frames: torch.full((len(frames), 19), float("nan")))
    config = PerceptionTrainConfig(weighting="uniform", epochs=1, batch_size=32, model=SMALL, torch_threads=1)
    with pytest.raises(TrainingDiverged, match="training loss became NaN or infinite in epoch 1, batch 1; "
                                               "no checkpoint was written"):
        train_perception(tiny_dataset, tmp_path, config, progress=False, log=lambda line: None)


def test_unknown_weighting_and_non_finite_rates_are_refused_naming_the_key():
    with pytest.raises(ConfigError, match="^weighting: must be one of uniform, heuristic, gradient"):
        PerceptionTrainConfig(weighting="cubic")
    for rate in (float("inf"), float("nan")):
        with pytest.raises(ConfigError, match="^learning_rate: must be a finite number"):
            PerceptionTrainConfig(learning_rate=rate)
    with pytest.raises(ConfigError, match="^learning_rate: must be positive"):
        PerceptionTrainConfig(learning_rate=0.0)
