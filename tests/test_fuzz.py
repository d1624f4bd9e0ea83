"""Fuzzing the two documents users hand the project: a track file and a checkpoint's ``racing.json``.

Loading either gives a valid object or the one error type of its kind (``TrackError``,
``CheckpointError``), never another exception.
"""

import copy
import json
import zipfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from racing.agents.checkpoint import CheckpointError
from racing.agents.policy import SonarAgent
from racing.shipped import SONAR_AGENT
from racing.tracks.errors import TrackError
from racing.tracks.geometry import Track
from racing.tracks.io import load_track
from tests.conftest import circle_track_dict

FUZZ = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

numbers = st.one_of(st.integers(-10**6, 10**6), st.integers(), st.floats(allow_nan=True, allow_infinity=True))
scalars = st.one_of(st.none(), st.booleans(), numbers, st.text(max_size=8))
json_values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                            st.dictionaries(st.text(max_size=6), inner, max_size=3)),
                           max_leaves=8)


def paths_of(document, prefix=()) -> list[tuple]:
    """Every key path and list index path in a JSON document."""
    found = [prefix]
    if isinstance(document, dict):
        for key, value in document.items():
            found += paths_of(value, prefix + (key,))
    elif isinstance(document, list):
        for index, value in enumerate(document[:3]):
            found += paths_of(value, prefix + (index,))
    return found


@st.composite
def mutated(draw, document):
    """``document`` with one to three values replaced by arbitrary JSON, or removed."""
    document = copy.deepcopy(document)
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(paths_of(document)))
        if not path:
            return draw(json_values)
        parent = document
        try:
            for key in path[:-1]:
                parent = parent[key]
            if draw(st.booleans()) and isinstance(parent, dict):
                del parent[path[-1]]
            else:
                parent[path[-1]] = draw(json_values)
        except (KeyError, IndexError, TypeError):  # an earlier change took the path away
            pass
    return document


@pytest.mark.slow
@FUZZ
@given(document=mutated(circle_track_dict()))
def test_a_mutated_track_file_loads_or_gives_a_track_error(tmp_path, document):
    path = tmp_path / "track.json"
    path.write_text(json.dumps(document))
    try:
        assert isinstance(load_track(path), Track)
    except TrackError as err:
        assert str(path) in str(err)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(noise_m=st.floats(0.0, 60.0), seed=st.integers(0, 2**16), smoothing_m=st.floats(0.0, 100.0),
       width_left_m=st.floats(-1.0, 60.0), width_right_m=st.lists(st.floats(0.0, 60.0), min_size=72, max_size=72))
def test_a_distorted_track_loads_or_gives_a_track_error(tmp_path, noise_m, seed, smoothing_m, width_left_m,
                                                         width_right_m):
    document = circle_track_dict()
    points = np.array(document["centerline_m"]) + np.random.default_rng(seed).normal(0.0, noise_m, (72, 2))
    document.update(centerline_m=points.tolist(), smoothing_m=smoothing_m, width_left_m=width_left_m,
                    width_right_m=width_right_m)
    path = tmp_path / "track.json"
    path.write_text(json.dumps(document))
    try:
        assert isinstance(load_track(path), Track)
    except TrackError as err:
        assert str(path) in str(err)


with zipfile.ZipFile(SONAR_AGENT) as _archive:
    SHIPPED_ENTRIES = {name: _archive.read(name) for name in _archive.namelist()}
SHIPPED_METADATA = json.loads(SHIPPED_ENTRIES["racing.json"])


@FUZZ
@given(document=mutated(SHIPPED_METADATA))
def test_a_mutated_racing_json_loads_or_gives_a_checkpoint_error(tmp_path, document):
    path = tmp_path / "agent.zip"
    with zipfile.ZipFile(path, "w") as archive:
        for name, content in SHIPPED_ENTRIES.items():
            archive.writestr(name, json.dumps(document) if name == "racing.json" else content)
    try:
        assert isinstance(SonarAgent.load(path), SonarAgent)
    except CheckpointError as err:
        assert str(path) in str(err)
