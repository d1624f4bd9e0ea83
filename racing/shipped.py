"""Where the shipped models are, and a model folder read as the checkpoint inside it.

Every default path to a model in ``models/`` is named here, once, so a card, a driver and a
command cannot disagree about which checkpoint "the shipped one" is. Ground floor: agents,
perception and coupling read their defaults from here.
"""

from __future__ import annotations

from pathlib import Path

from racing.errors import RacingError

MODELS_DIR = Path(__file__).resolve().parents[1] / "models"

SONAR_AGENT = MODELS_DIR / "sonar-agent" / "agent.zip"
"""The shipped sonar agent (``--driver sonar``)."""
RAY_CNN_AGENT = MODELS_DIR / "sonar-agent-uniform" / "agent.zip"
"""The sonar agent the shipped ray CNNs predict rays for (its uniform 10° rays): their default agent."""
PIXEL_PIPELINE_AGENT = MODELS_DIR / "pixel-pipeline" / "agent.zip"
"""The shipped pixel pipeline's agent: the shipped sonar agent fine-tuned on the Oracle's rays."""
SEGMENTER = MODELS_DIR / "segmenter-half" / "perception.safetensors"
"""The shipped segmenter (SegNet at half segmenter-ce's width, cross-entropy), whose map the pixel
pipeline's Oracle measures: on dev and val over 3 laps it finished more races than segmenter-ce
(21 of 30 against 16, fresh seeds), at 1.3-1.4x the pipeline's env steps/s."""
COUPLED_DIR = MODELS_DIR / "coupled"
"""The shipped coupled pair: ``agent.zip`` and ``perception.safetensors``, retrained together."""
DEFAULT_RAY_CNN_WEIGHTING = "gradient"
"""The loss weighting of the ray CNN driven unless another is asked for."""

CHECKPOINT_NAMES = ("agent.zip", "perception.safetensors")
"""The checkpoint files a model folder holds (``models/NAME/``)."""


def ray_cnn(weighting: str = DEFAULT_RAY_CNN_WEIGHTING) -> Path:
    """The shipped ray CNN (SonarNet) trained with ``weighting``."""
    return MODELS_DIR / f"perception-{weighting}" / "perception.safetensors"


class ModelFolderError(RacingError):
    """A model folder given for a checkpoint holds no such checkpoint; the message names it."""


def checkpoint_in(path: str | Path, name: str) -> Path:
    """``path`` itself, or, for a model folder, the checkpoint file ``name`` inside it
    (``models/segmenter-ce`` → ``models/segmenter-ce/perception.safetensors``)."""
    path = Path(path)
    if not path.is_dir():
        return path
    inside = path / name
    if not inside.is_file():
        present = [n for n in CHECKPOINT_NAMES if (path / n).is_file()]
        holds = f"it holds {', '.join(present)}" if present else "it holds no checkpoint"
        raise ModelFolderError(f"{path}: is a directory without {name} inside ({holds})")
    return inside
