"""DAgger: collection driven on a CNN's rays, and training on the aggregate from a CNN's weights."""

from dataclasses import replace

import numpy as np
import pytest

from racing.agents.policy import SonarAgent
from racing.perception.common.checkpoint import load_perception, read_perception_metadata
from racing.perception.common.dataset import DatasetError, load_split, read_manifest
from racing.perception.sonarnet.train import PerceptionTrainConfig, train_perception
from racing.shipped import SONAR_AGENT
from tests.perception.conftest import TINY, collect_tiny
from tests.perception.test_train import SMALL

pytestmark = pytest.mark.slow  # see pyproject.toml: python -m pytest -m "not slow"

ROUND = replace(TINY, train_frames=48, dev_frames=48, test_frames=0)


@pytest.fixture(scope="module")
def first_cnn(tiny_dataset, tmp_path_factory):
    config = PerceptionTrainConfig(epochs=1, batch_size=32, model=SMALL, torch_threads=1)
    return train_perception(tiny_dataset, tmp_path_factory.mktemp("cnn"), config, progress=False,
                            log=lambda line: None).checkpoint


def test_a_dagger_round_drives_on_the_cnn_and_labels_with_the_truth(first_cnn, tmp_path):
    expert = collect_tiny(tmp_path / "expert", ROUND)
    collect_tiny(tmp_path / "dagger", replace(ROUND, behaviour_perception=str(first_cnn)))
    assert read_manifest(tmp_path / "dagger")["config"]["behaviour_perception"] == str(first_cnn)
    assert expert["config"]["behaviour_perception"] is None
    on_truth, on_cnn = load_split(tmp_path / "expert", "train"), load_split(tmp_path / "dagger", "train")
    # the same seeds start the same episodes, but the CNN-driven car goes elsewhere
    np.testing.assert_array_equal(on_truth.frames[0], on_cnn.frames[0])
    assert not np.array_equal(on_truth.sonar, on_cnn.sonar)
    # the labels are the true rays, and the teacher's own action on them
    teacher = SonarAgent.load(SONAR_AGENT)
    observations = np.concatenate([on_cnn.sonar, on_cnn.speed / teacher.env_config.speed_scale_mps], axis=1)
    np.testing.assert_allclose(teacher.actions(observations.astype(np.float32)), on_cnn.teacher_action, atol=1e-5)


def test_training_on_the_aggregate_starts_from_the_given_weights(first_cnn, tiny_dataset, tmp_path):
    dagger = tmp_path / "dagger"
    collect_tiny(dagger, replace(ROUND, behaviour_perception=str(first_cnn)))
    config = PerceptionTrainConfig(epochs=1, batch_size=32, model=SMALL, torch_threads=1, learning_rate=1e-12)
    result = train_perception([tiny_dataset, dagger], tmp_path / "round1", config, progress=False,
                              log=lambda line: None, init=first_cnn)
    metadata = read_perception_metadata(result.checkpoint)
    assert metadata["dataset"]["train"] == 96 + 48 and metadata["init"] == str(first_cnn)
    start, _ = load_perception(first_cnn)
    after, _ = load_perception(result.checkpoint)
    # a vanishing learning rate keeps the start's weights: training began from them, not from scratch
    for name, tensor in start.state_dict().items():
        if tensor.is_floating_point() and "running" not in name:
            np.testing.assert_allclose(after.state_dict()[name].numpy(), tensor.numpy(), atol=1e-6)
    with pytest.raises(DatasetError, match="--init"):
        train_perception([tiny_dataset], tmp_path / "other", replace(config, model=replace(SMALL, bottleneck_channels=32)),
                         progress=False, log=lambda line: None, init=first_cnn)
