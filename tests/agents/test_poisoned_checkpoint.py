"""No code runs from a checkpoint: a zip whose ``data`` holds a pickle payload is read weights-only."""

import base64
import json
import pickle
import zipfile

import pytest
from stable_baselines3 import PPO

from racing.agents.learner import AgentLearner
from racing.agents.policy import SonarAgent
from racing.shipped import SONAR_AGENT


class Payload:
    """Unpickling it creates ``marker``: proof that code from the file ran."""

    def __init__(self, marker) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return open, (self.marker, "w")


def poisoned_copy(source, destination, marker) -> str:
    """``source`` with the policy class in ``data`` swapped for the payload; the payload's base64."""
    payload = base64.b64encode(pickle.dumps(Payload(marker))).decode()
    with zipfile.ZipFile(source) as original, zipfile.ZipFile(destination, "w") as archive:
        for name in original.namelist():
            content = original.read(name)
            if name == "data":
                data = json.loads(content)
                data["policy_class"][":serialized:"] = payload
                content = json.dumps(data)
            archive.writestr(name, content)
    return payload


@pytest.fixture
def poisoned(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "poisoned.zip"
    payload = poisoned_copy(SONAR_AGENT, path, marker)
    return path, marker, payload


def test_the_payload_runs_under_stable_baselines3s_own_load(poisoned):
    path, marker, _ = poisoned
    with pytest.raises(Exception):  # the payload's result is no policy class
        PPO.load(path, device="cpu")
    assert marker.exists()  # so the checks below can fail


def test_driving_and_coupled_training_never_unpickle(poisoned, tmp_path):
    path, marker, payload = poisoned
    agent = SonarAgent.load(path)
    learner = AgentLearner(path)
    assert learner.num_timesteps == agent.num_timesteps == SonarAgent.load(SONAR_AGENT).num_timesteps
    assert not marker.exists()
    learner.save(tmp_path / "coupled.zip", steps=0, extra={})
    with zipfile.ZipFile(tmp_path / "coupled.zip") as archive:
        assert payload not in archive.read("data").decode()
    assert not marker.exists()
