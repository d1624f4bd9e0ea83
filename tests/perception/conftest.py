from functools import partial

import pytest

from racing.agents.policy import SHIPPED_AGENT, SonarAgent
from racing.perception.common.collect import CollectConfig, collect

TINY = CollectConfig(train_frames=96, dev_frames=48, test_frames=48, shard_rows=48, procedural_tracks=2,
                     train_tracks=("sweepfield",), dev_tracks=("meadow",), test_tracks=("harbour",),
                     max_episode_steps=150)


def collect_tiny(directory, config: CollectConfig = TINY):
    return collect(partial(SonarAgent.load, SHIPPED_AGENT), config, directory, {"path": "shipped"}, workers=1,
                   progress=False)


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    directory = tmp_path_factory.mktemp("dataset")
    collect_tiny(directory)
    return directory
