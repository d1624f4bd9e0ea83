"""Perception checkpoints: the CNN's weights as safetensors, its config and metrics in the header.

safetensors holds tensors only (no pickled code), and its string metadata carries
``racing`` → JSON: the format, the architecture, the model config, the training config, the ray
angles, the dataset it learned from, the epoch and its dev and test metrics. Writes go to a temp
file and are renamed into place.

One reader, :func:`load_perception`, serves every architecture: the header names it, and
:data:`ARCHITECTURES` names the module whose ``CHECKPOINT`` (an :class:`Architecture`) rebuilds
it. That module is imported only when such a checkpoint is read, so this floor never imports the
models above it.
"""

from __future__ import annotations

import importlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file, safe_open
from torch import nn

import racing
from racing.atomic import atomic_path
from racing.configuration import from_dict, to_dict
from racing.errors import RacingError

FORMAT = "racing-perception"
FORMAT_VERSION = 1


class PerceptionCheckpointError(RacingError, ValueError):
    """A perception checkpoint that cannot be read; the message names the file and the problem."""


@dataclass(frozen=True)
class Architecture:
    """How a checkpoint of one architecture is rebuilt: ``model`` of ``config``, the header's
    ``model`` table; ``problem`` says what else in the header this code cannot use, or None."""

    name: str
    describes: str  # what such a checkpoint holds, for messages: "a ray CNN (SonarNet)"
    model: Callable  # the model of a config
    config: type  # the model config's class, read from the header by racing.configuration.from_dict
    problem: Callable[[dict], str | None] = lambda metadata: None


# architecture → the module whose CHECKPOINT rebuilds it (imported when one is read)
ARCHITECTURES = {"sonarnet": "racing.perception.sonarnet.model", "segnet": "racing.perception.segmentation.model"}
DEFAULT_ARCHITECTURE = "sonarnet"  # checkpoints from before the segmenter record none


def architecture(name: str) -> Architecture:
    return importlib.import_module(ARCHITECTURES[name]).CHECKPOINT


def save_perception(path: str | Path, model: nn.Module, metadata: dict) -> None:
    path = Path(path)
    state = {k: v.detach().contiguous() for k, v in model.state_dict().items()}
    if not all(bool(torch.isfinite(v.float()).all()) for v in state.values()):
        raise PerceptionCheckpointError(f"{path}: refusing to write non-finite weights")
    header = {"format": FORMAT, "format_version": FORMAT_VERSION, "racing_version": racing.__version__,
              "model": to_dict(model.config), **metadata}
    with atomic_path(path) as tmp:
        save_file(state, tmp, metadata={"racing": json.dumps(header)})


def read_perception_metadata(path: str | Path) -> dict:
    path = Path(path)
    if path.is_dir():
        raise PerceptionCheckpointError(f"{path}: is a directory, not a perception checkpoint")
    if not path.is_file():
        raise PerceptionCheckpointError(f"{path}: no such perception checkpoint")
    try:
        with safe_open(str(path), framework="pt") as handle:
            header = (handle.metadata() or {}).get("racing")
    except (SafetensorError, OSError, ValueError) as err:
        raise PerceptionCheckpointError(f"{path}: not a readable safetensors file ({err})") from None
    try:
        metadata = json.loads(header) if header else None
    except (json.JSONDecodeError, RecursionError):
        metadata = None
    if not isinstance(metadata, dict) or metadata.get("format") != FORMAT:
        raise PerceptionCheckpointError(f"{path}: not a {FORMAT} checkpoint (no racing metadata)")
    if metadata.get("format_version") != FORMAT_VERSION:
        raise PerceptionCheckpointError(f"{path}: format version {metadata.get('format_version')!r}, "
                                        f"this code reads {FORMAT_VERSION}")
    return metadata


def load_perception(path: str | Path, expected: str = DEFAULT_ARCHITECTURE) -> tuple[nn.Module, dict]:
    """The model of a checkpoint of the ``expected`` architecture, in eval mode, and its metadata;
    weights only, all finite, and its ``ray_angles_deg``, if recorded, one finite angle per
    predicted ray."""
    metadata = read_perception_metadata(path)
    found = metadata.get("architecture", DEFAULT_ARCHITECTURE)
    if found not in ARCHITECTURES:
        raise PerceptionCheckpointError(f"{path}: architecture {found!r}, this code reads {', '.join(ARCHITECTURES)}")
    wanted = architecture(expected)
    if found != expected:
        raise PerceptionCheckpointError(f"{path}: {architecture(found).describes} checkpoint, not {wanted.describes}")
    try:
        model = wanted.model(from_dict(wanted.config, metadata["model"]))
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        raise PerceptionCheckpointError(f"{path}: unusable model config ({err})") from None
    problem = wanted.problem(metadata)
    if problem is not None:
        raise PerceptionCheckpointError(f"{path}: {problem}")
    try:
        state = load_file(str(path))
        model.load_state_dict(state)
    except (RuntimeError, SafetensorError) as err:
        raise PerceptionCheckpointError(f"{path}: weights do not fit the recorded model ({err})") from None
    for name, tensor in state.items():
        if tensor.is_floating_point() and not torch.isfinite(tensor).all():
            raise PerceptionCheckpointError(f"{path}: weights {name} have NaN or infinite values")
    angles, n_rays = metadata.get("ray_angles_deg"), model.config.n_rays
    if angles is not None and not (isinstance(angles, list) and len(angles) == n_rays
                                   and all(_finite(a) for a in angles)):
        raise PerceptionCheckpointError(f"{path}: ray_angles_deg must be {n_rays} finite angles, "
                                        f"one per predicted ray, not {angles!r}")
    model.eval()
    return model, metadata


def _finite(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
