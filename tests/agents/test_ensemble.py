import json
import zipfile

import numpy as np
import pytest

from racing.agents.checkpoint import CheckpointError
from racing.agents.config import AgentConfig
from racing.agents.ensemble import SonarEnsemble, load_sonar_driver, read_manifest, write_manifest
from racing.agents.policy import SonarAgent
from racing.agents.train import train_agent

SMOKE = AgentConfig(total_steps=2048, n_envs=2, n_steps=256, batch_size=256, n_epochs=2, procedural=False,
                    eval_every_steps=1024, checkpoint_every_steps=1024, eval_episodes=1, eval_max_laps=1, seed=5,
                    keep_eval_checkpoints=True)


@pytest.fixture(scope="module")
def members(tmp_path_factory):
    out = tmp_path_factory.mktemp("agent")
    train_agent(SMOKE, out, progress=False)
    return sorted((out / "evaluated").glob("step-*.zip"))


def test_ensemble_drives_the_mean_of_its_members_actions(members, tmp_path):
    manifest = write_manifest(members, tmp_path / "sub" / "ensemble.json")
    assert json.loads(manifest.read_text())["members"][0].startswith("../")  # relative to the manifest
    assert read_manifest(manifest) == [tmp_path / "sub" / p for p in json.loads(manifest.read_text())["members"]]
    ensemble = load_sonar_driver(manifest)
    assert isinstance(ensemble, SonarEnsemble) and isinstance(load_sonar_driver(members[0]), SonarAgent)
    agents = [SonarAgent.load(p) for p in members]
    observations = np.random.default_rng(0).uniform(0.0, 1.0, (16, 21)).astype(np.float32)
    first, second = (a.actions(observations) for a in agents)
    assert not np.allclose(first, second)  # the members differ, so the test can tell a mean from a member
    np.testing.assert_allclose(ensemble.actions(observations), (first + second) / 2, atol=1e-7)
    np.testing.assert_allclose(ensemble.act(observations[3], {}), (first[3] + second[3]) / 2, atol=1e-7)
    assert ensemble.num_timesteps == 1024 + 2048 and ensemble.env_config == agents[0].env_config


def test_bad_ensembles_are_named_and_nothing_is_written(members, tmp_path):
    out = tmp_path / "ensemble.json"
    with pytest.raises(CheckpointError, match="at least two members"):
        write_manifest(members[:1], out)
    with pytest.raises(CheckpointError, match="missing.zip: no such checkpoint"):
        write_manifest([members[0], tmp_path / "missing.zip"], out)
    other = tmp_path / "other.zip"
    with zipfile.ZipFile(members[0]) as source, zipfile.ZipFile(other, "w") as archive:
        for name in source.namelist():
            data = source.read(name)
            if name == "racing.json":
                meta = json.loads(data)
                meta["config"]["control_hz"] = 10.0
                data = json.dumps(meta)
            archive.writestr(name, data)
    with pytest.raises(CheckpointError, match="other.zip was trained with other control_hz"):
        write_manifest([members[1], other], out)
    assert not out.exists()

    broken = tmp_path / "broken.json"
    for text, problem in [("{", "not valid JSON"), ('{"format": "racing-track"}', "expected 'racing-agent-ensemble'"),
                          ('{"format": "racing-agent-ensemble", "format_version": 9}', "version 9 is not supported"),
                          ('{"format": "racing-agent-ensemble", "format_version": 1, "members": ["a.zip"]}',
                           "at least two checkpoint paths")]:
        broken.write_text(text)
        with pytest.raises(CheckpointError, match=problem):
            SonarEnsemble.load(broken)
    with pytest.raises(CheckpointError, match="no such ensemble manifest"):
        SonarEnsemble.load(tmp_path / "absent.json")
