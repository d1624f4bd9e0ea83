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
import math
import warnings
import zipfile
from pathlib import Path

import numpy as np
import torch
from gymnasium import spaces

import racing
from racing.agents.config import AgentConfig
from racing.atomic import atomic_write_bytes
from racing.errors import RacingError
from racing.sim.sensors import ray_angles

FORMAT = "racing-agent"
FORMAT_VERSION = 1
METADATA_NAME = "racing.json"


class CheckpointError(RacingError, ValueError):
    """A checkpoint that cannot be read or used; the message names the file and the problem."""


def parameters_finite(model) -> bool:
    return all(bool(torch.isfinite(p).all()) for p in model.policy.parameters())


def describe(model, config, extra: dict | None = None) -> dict:
    """The ``racing.json`` of ``model``, trained with ``config`` (an AgentConfig) on envs of ``config.env``."""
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
            "config": dataclasses.asdict(config.env),
            "ray_angles_deg": [float(a) for a in ray_angles(config.env.ray_angles)],
        },
        "observation_space": {"shape": list(obs_space.shape), "low": obs_space.low.tolist(),
                              "high": obs_space.high.tolist()},
        "action_space": {"shape": list(action_space.shape), "low": action_space.low.tolist(),
                         "high": action_space.high.tolist()},
        "policy": {"hidden_sizes": list(config.hidden_sizes), "activation": "leaky_relu",
                   "log_std_init": config.log_std_init},
        **(extra or {}),
    }


def save_checkpoint(model, path: str | Path, metadata: dict) -> Path:
    """Write ``model`` with ``metadata`` to ``path`` atomically; refuse non-finite parameters."""
    path = Path(path)
    if not parameters_finite(model):
        raise CheckpointError(f"{path}: refusing to save, the policy has NaN or infinite parameters")
    buffer = io.BytesIO()
    model.save(buffer)
    with zipfile.ZipFile(buffer, "a") as archive:
        archive.writestr(METADATA_NAME, json.dumps(metadata, indent=2))
    return atomic_write_bytes(path, buffer.getvalue())


def read_metadata(path: str | Path) -> dict:
    """The ``racing.json`` of a checkpoint, checked for format, version and the entries loading reads."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path}: no such checkpoint")
    if not path.is_file():
        raise CheckpointError(f"{path}: is a directory, not a checkpoint")
    try:
        with zipfile.ZipFile(path) as archive:
            raw = archive.read(METADATA_NAME) if METADATA_NAME in archive.namelist() else None
    except (zipfile.BadZipFile, EOFError):
        raise CheckpointError(f"{path}: not a checkpoint (not a zip file, or truncated)") from None
    except OSError as err:
        raise CheckpointError(f"{path}: cannot be read ({err.strerror or err})") from None
    if raw is None:
        raise CheckpointError(f"{path}: not a racing agent checkpoint (no {METADATA_NAME} inside)")
    try:
        metadata = json.loads(raw)
    except (ValueError, RecursionError) as err:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise CheckpointError(f"{path}: {METADATA_NAME} is not valid JSON: {err}") from None
    if not isinstance(metadata, dict):
        raise CheckpointError(f"{path}: {METADATA_NAME} must hold a JSON object, not {type(metadata).__name__}")
    if metadata.get("format") != FORMAT:
        raise CheckpointError(f"{path}: format is {metadata.get('format')!r}, expected {FORMAT!r}")
    if metadata.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{path}: format version {metadata.get('format_version')!r} is not supported "
                              f"(this racing {racing.__version__} reads version {FORMAT_VERSION})")
    _check_metadata(metadata, path)
    return metadata


def _check_metadata(metadata: dict, path: Path) -> None:
    steps = metadata.get("num_timesteps")
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
        raise CheckpointError(f"{path}: {METADATA_NAME}: num_timesteps must be a whole number >= 0, not {steps!r}")
    if not isinstance(metadata.get("config"), dict):
        raise CheckpointError(f"{path}: {METADATA_NAME}: config must be an object, not {metadata.get('config')!r}")
    for key in ("observation_space", "action_space"):
        checkpoint_space(metadata, key, path)
    stats = metadata.get("reward_normalization")
    if stats is not None:
        if not (isinstance(stats, dict) and all(_finite(stats.get(k)) for k in ("mean", "var", "count"))
                and stats["var"] >= 0 and stats["count"] >= 0):
            raise CheckpointError(f"{path}: {METADATA_NAME}: reward_normalization must hold finite mean, "
                                  f"var >= 0 and count >= 0, not {stats!r}")


def _finite(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def checkpoint_space(metadata: dict, key: str, path: str | Path) -> spaces.Box:
    """The observation or action space recorded in ``racing.json``: finite bounds, low <= high."""
    space = metadata.get(key)
    where = f"{path}: {METADATA_NAME}: {key}"
    if not isinstance(space, dict):
        raise CheckpointError(f"{where} is missing or not an object")
    shape = space.get("shape")
    if not (isinstance(shape, list) and len(shape) == 1 and isinstance(shape[0], int)
            and not isinstance(shape[0], bool) and shape[0] >= 1):
        raise CheckpointError(f"{where}: shape must be [n] with n >= 1, not {shape!r}")
    bounds = []
    for name in ("low", "high"):
        values = space.get(name)
        if not (isinstance(values, list) and len(values) == shape[0] and all(_finite(v) for v in values)):
            raise CheckpointError(f"{where}: {name} must be {shape[0]} finite numbers, not {values!r}")
        bounds.append(np.array(values, dtype=np.float32))
    if not np.all(bounds[0] <= bounds[1]):
        raise CheckpointError(f"{where}: low exceeds high")
    return spaces.Box(bounds[0], bounds[1], dtype=np.float32)


def read_checkpoint(path: str | Path) -> tuple[dict, AgentConfig, spaces.Box, spaces.Box]:
    """A checkpoint's metadata, training config and observation and action spaces, checked to
    fit each other: what rebuilding its policy needs, read without unpickling anything."""
    metadata = read_metadata(path)
    try:
        config = AgentConfig.from_dict(metadata["config"], f"{path}: config")
        n_rays = len(ray_angles(config.env.ray_angles))
    except (TypeError, ValueError) as err:  # ConfigError is a ValueError
        raise CheckpointError(f"{path}: unusable training config: {err}") from None
    observation_space = checkpoint_space(metadata, "observation_space", path)
    action_space = checkpoint_space(metadata, "action_space", path)
    expected = (n_rays + (4 if config.env.include_pose else 2), 2 if config.env.action == "steer_accel" else 3)
    if (observation_space.shape[0], action_space.shape[0]) != expected:
        raise CheckpointError(f"{path}: {METADATA_NAME}: observation and action sizes {observation_space.shape[0]} "
                              f"and {action_space.shape[0]} do not fit its config's {expected[0]} and {expected[1]}")
    return metadata, config, observation_space, action_space


def copy_checkpoint(source: str | Path, destination: str | Path) -> Path:
    """Copy a checkpoint (checked first) to ``destination`` atomically: temp file, then rename."""
    read_metadata(source)
    return atomic_write_bytes(Path(destination), Path(source).read_bytes())


def _read_tensors(path: Path, name: str) -> dict:
    """Entry ``name`` of the zip, read with ``torch.load(weights_only=True)``: no pickled code runs."""
    try:
        with zipfile.ZipFile(path) as archive:
            raw = archive.read(name)
    except KeyError:
        raise CheckpointError(f"{path}: no {name} inside") from None
    except (zipfile.BadZipFile, EOFError):
        raise CheckpointError(f"{path}: not a checkpoint (not a zip file, or truncated)") from None
    except OSError as err:
        raise CheckpointError(f"{path}: cannot be read ({err.strerror or err})") from None
    try:
        with warnings.catch_warnings():  # torch warns about the pickle protocol of bytes it then refuses
            warnings.simplefilter("ignore")
            state = torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises UnpicklingError, RuntimeError, EOFError … for bytes it cannot read
        raise CheckpointError(f"{path}: {name} is not readable weights ({type(err).__name__})") from None
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: {name} does not hold a state dict")
    return state


def read_policy_state(path: str | Path) -> dict[str, torch.Tensor]:
    """The policy's weights, read with ``torch.load(weights_only=True)``, all finite."""
    path = Path(path)
    state = _read_tensors(path, "policy.pth")
    for name, tensor in state.items():
        if not isinstance(tensor, torch.Tensor):
            raise CheckpointError(f"{path}: policy.pth: {name!r} is not a tensor")
        if not torch.isfinite(tensor).all():
            raise CheckpointError(f"{path}: parameter {name} has NaN or infinite values")
    return state


def load_policy_weights(policy, path: str | Path, layout: str) -> None:
    """``path``'s weights into ``policy``, set to predict; ``layout`` names what the policy was
    built from, for the error when the weights do not fit it."""
    try:
        policy.load_state_dict(read_policy_state(path))
    except RuntimeError as err:
        raise CheckpointError(f"{path}: policy.pth does not fit {layout}: {err}") from None
    policy.set_training_mode(False)


def restore_weights(model, path: str | Path, metadata: dict) -> None:
    """Load a checkpoint's policy weights and optimiser state into ``model``, an algorithm built
    from its config (never unpickled from the zip), and its step count from ``metadata``."""
    path = Path(path)
    policy_state = read_policy_state(path)
    optimizer_state = _read_tensors(path, "policy.optimizer.pth")
    try:
        model.policy.load_state_dict(policy_state)
        model.policy.optimizer.load_state_dict(optimizer_state)
    except (RuntimeError, ValueError, KeyError, TypeError) as err:
        raise CheckpointError(f"{path}: weights do not fit the recorded policy layout: {err}") from None
    model.num_timesteps = int(metadata["num_timesteps"])
