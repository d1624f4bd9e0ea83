"""Agent checkpoints: stable-baselines3's zip plus ``racing.json``, which says what the agent is.

``racing.json`` holds the training config, the env it senses (id, observation, env config, ray
angles), the observation and action spaces, the policy's layout, the step count, the seed and the
project version. The file is written to a temp file and renamed, so a crash never leaves half a
checkpoint, and nothing non-finite is ever written.
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import torch

import racing

FORMAT = "racing-agent"
FORMAT_VERSION = 1
METADATA_NAME = "racing.json"


class CheckpointError(ValueError):
    """A checkpoint that cannot be read or used; the message names the file and the problem."""


def parameters_finite(model) -> bool:
    return all(bool(torch.isfinite(p).all()) for p in model.policy.parameters())


def describe(model, config, env, extra: dict | None = None) -> dict:
    """The ``racing.json`` of ``model``, trained with ``config`` (an AgentConfig) on ``env``."""
    obs_space, action_space = model.observation_space, model.action_space
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "racing_version": racing.__version__,
        "algorithm": config.algorithm,
        "num_timesteps": int(model.num_timesteps),
        "seed": config.seed,
        "config": config.to_dict(),
        "env": {
            "id": "racing/Track-v0",
            "observation": "sonar",
            "config": dataclasses.asdict(env.config),
            "ray_angles_deg": [float(a) for a in env.ray_angles_deg],
        },
        "observation_space": {"shape": list(obs_space.shape), "low": obs_space.low.tolist(),
                              "high": obs_space.high.tolist()},
        "action_space": {"shape": list(action_space.shape), "low": action_space.low.tolist(),
                         "high": action_space.high.tolist()},
        "policy": {"hidden_sizes": list(config.hidden_sizes), "activation": "leaky_relu",
                   "log_std_init": config.log_std_init},
        **(extra or {}),
    }


def _write_atomically(path: Path, data: bytes) -> Path:
    """``data`` to ``path`` through a temp file in the same directory and a rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
        os.chmod(tmp, 0o644)  # mkstemp makes files private
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def save_checkpoint(model, path: str | Path, metadata: dict) -> Path:
    """Write ``model`` with ``metadata`` to ``path`` atomically; refuse non-finite parameters."""
    path = Path(path)
    if not parameters_finite(model):
        raise CheckpointError(f"{path}: refusing to save, the policy has NaN or infinite parameters")
    buffer = io.BytesIO()
    model.save(buffer)
    with zipfile.ZipFile(buffer, "a") as archive:
        archive.writestr(METADATA_NAME, json.dumps(metadata, indent=2))
    return _write_atomically(path, buffer.getvalue())


def read_metadata(path: str | Path) -> dict:
    """The ``racing.json`` of a checkpoint, checked for format and version."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path}: no such checkpoint")
    try:
        with zipfile.ZipFile(path) as archive:
            if METADATA_NAME not in archive.namelist():
                raise CheckpointError(f"{path}: not a racing agent checkpoint (no {METADATA_NAME} inside)")
            metadata = json.loads(archive.read(METADATA_NAME))
    except zipfile.BadZipFile:
        raise CheckpointError(f"{path}: not a checkpoint (not a zip file, or truncated)") from None
    except json.JSONDecodeError as err:
        raise CheckpointError(f"{path}: {METADATA_NAME} is not valid JSON: {err}") from None
    if metadata.get("format") != FORMAT:
        raise CheckpointError(f"{path}: format is {metadata.get('format')!r}, expected {FORMAT!r}")
    if metadata.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{path}: format version {metadata.get('format_version')} is not supported "
                              f"(this racing {racing.__version__} reads version {FORMAT_VERSION})")
    return metadata


def copy_checkpoint(source: str | Path, destination: str | Path) -> Path:
    """Copy a checkpoint (checked first) to ``destination`` atomically: temp file, then rename."""
    read_metadata(source)
    return _write_atomically(Path(destination), Path(source).read_bytes())


def read_policy_state(path: str | Path) -> dict[str, torch.Tensor]:
    """The policy's weights, read with ``torch.load(weights_only=True)``: no pickled code runs."""
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as archive:
            raw = archive.read("policy.pth")
    except KeyError:
        raise CheckpointError(f"{path}: no policy.pth inside") from None
    except zipfile.BadZipFile:
        raise CheckpointError(f"{path}: not a checkpoint (not a zip file, or truncated)") from None
    state = torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    for name, tensor in state.items():
        if not torch.isfinite(tensor).all():
            raise CheckpointError(f"{path}: parameter {name} has NaN or infinite values")
    return state


def average_checkpoints(paths: list[str | Path], destination: str | Path) -> Path:
    """Write the checkpoint whose policy weights are the mean of ``paths``' (checkpoints of one
    run, so one policy layout and one env), atomically: a probe of whether the mean of late
    checkpoints drives better than any one of them, which the swing of a run's policy from one
    evaluation to the next makes a lucky draw. The other entries (optimizer state, the
    SB3 data) and the metadata come from the latest checkpoint, with ``averaged_from`` added."""
    if len(paths) < 2:
        raise CheckpointError(f"give at least two checkpoints to average, not {len(paths)}")
    members = [(Path(p), read_metadata(p)) for p in paths]
    latest_index = max(range(len(members)), key=lambda i: int(members[i][1]["num_timesteps"]))
    latest_path, latest = members[latest_index]
    for path, metadata in members:
        if metadata.get("env") != latest.get("env") or metadata.get("policy") != latest.get("policy"):
            raise CheckpointError(f"{path}: its env or policy differs from {latest_path}'s; only checkpoints of "
                                  "one run can be averaged")
    states = [read_policy_state(path) for path, _ in members]
    reference = states[latest_index]
    layout = {k: tuple(v.shape) for k, v in reference.items()}
    for (path, _), state in zip(members, states):
        if {k: tuple(v.shape) for k, v in state.items()} != layout:
            raise CheckpointError(f"{path}: its weights do not have {latest_path}'s layout")
    averaged = {k: torch.stack([state[k].double() for state in states]).mean(0).to(v.dtype)
                for k, v in reference.items()}
    weights = io.BytesIO()
    torch.save(averaged, weights)
    # the latest member's dev evaluation is not the average's: leave it out
    metadata = {key: value for key, value in latest.items() if key != "dev_eval"}
    metadata["averaged_from"] = [{"path": str(path), "num_timesteps": int(m["num_timesteps"])} for path, m in members]
    buffer = io.BytesIO()
    with zipfile.ZipFile(latest_path) as source, zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for name in source.namelist():
            if name == "policy.pth":
                archive.writestr(name, weights.getvalue())
            elif name == METADATA_NAME:
                archive.writestr(name, json.dumps(metadata, indent=2))
            else:
                archive.writestr(name, source.read(name))
    return _write_atomically(Path(destination), buffer.getvalue())


def space_bounds(metadata: dict, key: str) -> tuple[np.ndarray, np.ndarray]:
    space = metadata[key]
    return np.array(space["low"], dtype=np.float32), np.array(space["high"], dtype=np.float32)
