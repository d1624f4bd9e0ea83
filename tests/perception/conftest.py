import json
from functools import partial
from pathlib import Path

import pytest

from racing.agents.policy import SonarAgent
from racing.perception.common.collect import CollectConfig, collect
from racing.shipped import SONAR_AGENT

TINY = CollectConfig(train_frames=96, dev_frames=48, test_frames=48, shard_rows=48, procedural_tracks=2,
                     train_tracks=("sweepfield",), dev_tracks=("meadow",), test_tracks=("harbour",),
                     max_episode_steps=150)


def collect_tiny(directory, config: CollectConfig = TINY):
    return collect(partial(SonarAgent.load, SONAR_AGENT), config, directory, {"path": "shipped"}, workers=1,
                   progress=False)


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    directory = tmp_path_factory.mktemp("dataset")
    collect_tiny(directory)
    return directory


# outputs of the shipped segmenters and of this suite's tiny seeded training runs, recorded at
# the commit named in it, before the models shared one trunk, training loop and checkpoint reader
REFERENCE = json.loads((Path(__file__).parent / "reference_runs.json").read_text())


def assert_trained_as_recorded(checkpoint: Path, load, run: str) -> None:
    """The run's history and final weights are the recorded ones: the same seed trains the same weights."""
    recorded = REFERENCE[run]
    history = json.loads((checkpoint.parent / "history.json").read_text())
    assert len(history) == len(recorded["history"])
    for entry, expected in zip(history, recorded["history"]):
        assert set(entry) - {"wall_time_s"} == set(expected)
        for key, value in expected.items():
            assert entry[key] == (value if value is None else pytest.approx(value, rel=1e-6)), (entry["epoch"], key)
    model, _ = load(checkpoint)
    weights = [v.double() for v in model.state_dict().values() if v.is_floating_point()]
    assert float(sum(w.sum() for w in weights)) == pytest.approx(recorded["weights_sum"], rel=1e-6)
    assert float(sum(w.abs().sum() for w in weights)) == pytest.approx(recorded["weights_abs_sum"], rel=1e-6)
