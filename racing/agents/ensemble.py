"""Several sonar agents driving as one: the mean of their deterministic actions.

Checkpoints of one run score far apart on held-out tracks, so any one of them is partly a lucky
draw; averaging the actions of agents trained apart is a common remedy for such variance, and
this module lets it be scored like any agent (the one ensemble tried so far drove worse than its
best member: `models/sonar-agent/README.md`). An ensemble is a small JSON manifest beside its members' checkpoints::

    {"format": "racing-agent-ensemble", "format_version": 1, "members": ["a.zip", "b.zip"]}

Member paths are relative to the manifest's folder. Every member must have been trained with the
same sensors, actions and car (:data:`DRIVING_FIELDS`), since they all see one observation and
steer one car; what only shaped training (rewards, starts) may differ.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from racing.agents.checkpoint import CheckpointError
from racing.agents.policy import SonarAgent
from racing.tracks.io import atomic_write_text

FORMAT = "racing-agent-ensemble"
FORMAT_VERSION = 1
DRIVING_FIELDS = ("control_hz", "physics_hz", "action", "full_steer_below_mps", "ray_angles", "max_range_m",
                  "include_pose", "speed_scale_mps", "car", "world")


class SonarEnsemble:
    """Drives from the sonar observation with the mean of its members' clipped mean actions."""

    observation = "sonar"

    def __init__(self, members: list[SonarAgent]) -> None:
        if len(members) < 2:
            raise ValueError(f"an ensemble needs at least two members, not {len(members)}")
        self.members = members
        self.env_config = members[0].env_config

    @classmethod
    def load(cls, path: str | Path) -> "SonarEnsemble":
        return cls(load_members(read_manifest(path), Path(path)))

    @property
    def num_timesteps(self) -> int:
        """Training steps of all members together."""
        return sum(m.num_timesteps for m in self.members)

    def actions(self, observations: np.ndarray) -> np.ndarray:
        return np.mean([m.actions(observations) for m in self.members], axis=0)

    def wrap_env(self, env):
        """The raw sonar env, as for each member."""
        return env

    def reset(self) -> None:
        """Nothing to forget between episodes: the members are memoryless."""

    def act(self, observation: np.ndarray, info: dict) -> np.ndarray:
        return self.actions(observation[None])[0]


def read_manifest(path: str | Path) -> list[Path]:
    """The member checkpoints of an ensemble manifest, resolved against its folder."""
    path = Path(path)
    try:
        document = json.loads(path.read_text())
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no such ensemble manifest") from None
    except json.JSONDecodeError as err:
        raise CheckpointError(f"{path}: not valid JSON: {err}") from None
    if not isinstance(document, dict) or document.get("format") != FORMAT:
        found = document.get("format") if isinstance(document, dict) else type(document).__name__
        raise CheckpointError(f"{path}: format is {found!r}, expected {FORMAT!r}")
    if document.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{path}: ensemble format version {document.get('format_version')} is not supported "
                              f"(this racing reads version {FORMAT_VERSION})")
    members = document.get("members")
    if not isinstance(members, list) or len(members) < 2 or not all(isinstance(m, str) for m in members):
        raise CheckpointError(f"{path}: members must be a list of at least two checkpoint paths")
    return [path.parent / m for m in members]


def load_members(paths: list[Path], ensemble: Path) -> list[SonarAgent]:
    """Each member checkpoint, checked to sense and drive as the first one does."""
    agents = [SonarAgent.load(p) for p in paths]
    for path, agent in zip(paths[1:], agents[1:]):
        differ = [f for f in DRIVING_FIELDS if getattr(agent.env_config, f) != getattr(agents[0].env_config, f)]
        if differ:
            raise CheckpointError(f"{ensemble}: member {path} was trained with other {', '.join(differ)} than "
                                  f"{paths[0]}; an ensemble's members see one observation and steer one car")
    return agents


def write_manifest(members: list[str | Path], destination: str | Path) -> Path:
    """Write an ensemble of ``members`` to ``destination`` (atomically), after loading them all."""
    destination = Path(destination)
    paths = [Path(m) for m in members]
    if len(paths) < 2:
        raise CheckpointError(f"{destination}: an ensemble needs at least two members, not {len(paths)}")
    load_members(paths, destination)
    relative = [os.path.relpath(p.resolve(), destination.resolve().parent) for p in paths]
    document = {"format": FORMAT, "format_version": FORMAT_VERSION, "members": relative}
    atomic_write_text(destination, json.dumps(document, indent=1) + "\n")
    return destination


def load_sonar_driver(path: str | Path) -> SonarAgent | SonarEnsemble:
    """An agent checkpoint (``.zip``) or an ensemble manifest (``.json``)."""
    return SonarEnsemble.load(path) if Path(path).suffix.lower() == ".json" else SonarAgent.load(path)
