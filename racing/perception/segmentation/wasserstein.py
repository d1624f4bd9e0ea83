"""The severity-aware Wasserstein loss and its ground matrix D (paper: "Severity-Aware Semantic
Segmentation with Reinforced Wasserstein Training").

``D[t, p]`` is the cost of predicting class ``p`` for a pixel whose true class is ``t``: rows are
the truth, columns the prediction, the diagonal is 0. D need not be symmetric (grass read as
road sends the car off the track; road read as grass only makes it shy of a drivable patch).

With a one-hot target the optimal transport from the softmax ``s`` to the target has a single
route, every bit of mass goes to the true class ``j*``, so the loss is the expected ground
distance of the softmax under row ``j*`` (the paper's §3.1, Eq. 2), O(classes) per pixel::

    L(s, j*) = Σ_i s_i · D[j*, i]

With ``D = 1 − I`` that is ``1 − s_{j*}``, the expected 0-1 error.

§3.2 learns D instead: the ℓ1 distances between the class centres of the last convolutional
layer's normalised per-pixel activations, blended with the current D as
``D ← (f(d̄) + κ f(D)) / (1 + κ)``, κ going linearly from 10 to 0 over the rounds; ``f`` scales a
matrix so its largest off-diagonal entry is 1 (the paper's "normalised ground matrix").
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F

from racing.perception.segmentation.model import CLASSES
from racing.errors import RacingError

KAPPA_START = 10.0  # the paper's κ at the first round; it falls linearly to 0 at the last


class GroundMatrixError(RacingError, ValueError):
    """A ground matrix file that cannot be used; the message is ``<file>: <problem>``, one line."""


@dataclass(frozen=True)
class GroundMatrix:
    matrix: np.ndarray  # (C, C) float64, D[true, predicted]
    classes: tuple[str, ...] = CLASSES
    reasons: dict[str, str] = field(default_factory=dict)  # "true->predicted" → why that cost
    source: str = ""

    def to_dict(self) -> dict:
        return {"classes": list(self.classes), "matrix": [[round(float(v), 6) for v in row] for row in self.matrix],
                "reasons": dict(self.reasons), "source": self.source}

    @classmethod
    def from_dict(cls, values: dict, where: str = "checkpoint") -> "GroundMatrix":
        return parse_ground_matrix(values, where)

    def tensor(self) -> torch.Tensor:
        return torch.as_tensor(self.matrix, dtype=torch.float32)


def uniform_ground_matrix(n: int = len(CLASSES)) -> GroundMatrix:
    """``1 − I``: every mistake costs 1, the loss is the expected 0-1 error (no prior on severity)."""
    return GroundMatrix(1.0 - np.eye(n), CLASSES[:n], {}, "1 - I")


def _shape(matrix) -> str:
    if not isinstance(matrix, (list, tuple, np.ndarray)):
        return f"a {type(matrix).__name__}"
    widths = sorted({str(len(r)) if isinstance(r, (list, tuple, np.ndarray)) else "?" for r in matrix})
    return f"{len(matrix)}×{'/'.join(widths) or 0}"


def check_matrix(matrix, where: str, classes: Sequence[str] = CLASSES) -> np.ndarray:
    """``matrix`` as a (C, C) float array, or a GroundMatrixError naming the first problem."""
    n = len(classes)
    if not (isinstance(matrix, (list, tuple, np.ndarray)) and len(matrix) == n
            and all(isinstance(row, (list, tuple, np.ndarray)) and len(row) == n for row in matrix)):
        raise GroundMatrixError(f"{where}: matrix must be {n}×{n} (rows: true class, columns: predicted; "
                                f"{', '.join(classes)}), not {_shape(matrix)}")
    for t, row in enumerate(matrix):
        for p, value in enumerate(row):
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                raise GroundMatrixError(f"{where}: matrix[{t}][{p}] ({classes[t]}->{classes[p]}) must be a number, "
                                        f"not {value!r}")
            if not math.isfinite(float(value)):
                raise GroundMatrixError(f"{where}: matrix[{t}][{p}] ({classes[t]}->{classes[p]}) is {value}; "
                                        "ground distances must be finite")
            if value < 0:
                raise GroundMatrixError(f"{where}: matrix[{t}][{p}] ({classes[t]}->{classes[p]}) is {value}; "
                                        "ground distances must be >= 0")
            if t == p and value != 0:
                raise GroundMatrixError(f"{where}: matrix[{t}][{t}] ({classes[t]}->{classes[t]}) is {value}; "
                                        "a correct prediction must cost 0")
    array = np.asarray(matrix, dtype=np.float64)
    if not (array > 0).any():
        raise GroundMatrixError(f"{where}: every entry is 0, so every mistake would be free")
    return array


def parse_ground_matrix(values, where: str) -> GroundMatrix:
    if not isinstance(values, dict):
        raise GroundMatrixError(f"{where}: must be a table with 'classes' and 'matrix'")
    unknown = sorted(set(values) - {"classes", "matrix", "reasons", "source"})
    if unknown:
        raise GroundMatrixError(f"{where}: unknown keys {unknown}; a ground matrix has classes, matrix, reasons")
    classes = values.get("classes", list(CLASSES))
    if not (isinstance(classes, (list, tuple)) and list(classes) == list(CLASSES)):
        raise GroundMatrixError(f"{where}: classes must be {list(CLASSES)} in this order (racing.sim.world.Surface), "
                                f"not {classes!r}")
    if "matrix" not in values:
        raise GroundMatrixError(f"{where}: no 'matrix' (rows: true class, columns: predicted)")
    matrix = check_matrix(values["matrix"], where)
    reasons = values.get("reasons", {})
    if not isinstance(reasons, dict):
        raise GroundMatrixError(f"{where}: reasons must be a table of \"true->predicted\" = \"why\"")
    for key, why in reasons.items():
        pair = key.split("->")
        if len(pair) != 2 or not all(c in CLASSES for c in pair) or pair[0] == pair[1]:
            raise GroundMatrixError(f"{where}: reason key {key!r} must be \"true->predicted\" of two different "
                                    f"classes of {list(CLASSES)}")
        if not isinstance(why, str):
            raise GroundMatrixError(f"{where}: reason {key!r} must be a string")
    return GroundMatrix(matrix, CLASSES, dict(reasons), str(values.get("source", where)))


def load_ground_matrix(path: str | Path) -> GroundMatrix:
    """A hand-set D from a ``.toml`` or ``.json`` file (keys ``classes``, ``matrix``, ``reasons``)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".toml", ".json"):
        raise GroundMatrixError(f"{path}: a ground matrix file must be .toml or .json")
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise GroundMatrixError(f"{path}: no such ground matrix file") from None
    except (OSError, UnicodeDecodeError) as err:
        raise GroundMatrixError(f"{path}: unreadable ({err})") from None
    try:
        values = tomllib.loads(text) if suffix == ".toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, RecursionError) as err:
        kind = "TOML" if suffix == ".toml" else "JSON"
        raise GroundMatrixError(f"{path}: not valid {kind} ({str(err).splitlines()[0]})") from None
    ground = parse_ground_matrix(values, str(path))
    return GroundMatrix(ground.matrix, ground.classes, ground.reasons, str(path))


def wasserstein_loss(logits: torch.Tensor, target: torch.Tensor, ground: torch.Tensor) -> torch.Tensor:
    """Mean over pixels of ``Σ_i softmax(logits)_i · D[target, i]``; logits (N, C, H, W), target (N, H, W)."""
    probs = torch.softmax(logits, dim=1)
    cost = F.embedding(target.long(), ground.to(probs.dtype))  # (N, H, W, C): row D[target] per pixel
    return (probs * cost.permute(0, 3, 1, 2)).sum(1).mean()


def kappa_schedule(rounds: int, start: float = KAPPA_START) -> list[float]:
    """κ per round, linear from ``start`` to 0 (one round: 0, the feature distances alone)."""
    if rounds < 1:
        raise ValueError("rounds must be at least 1")
    return [start * (1 - r / (rounds - 1)) if rounds > 1 else 0.0 for r in range(rounds)]


def normalise_ground(matrix: np.ndarray) -> np.ndarray:
    """``f``: the matrix scaled so its largest off-diagonal entry is 1, diagonal 0."""
    m = np.array(matrix, dtype=np.float64)
    np.fill_diagonal(m, 0.0)
    top = m.max()
    return m / top if top > 0 else m


class ClassCentres:
    """Running per-class sums of per-pixel feature vectors: the class centres of §3.2 step B."""

    def __init__(self, n_classes: int, n_features: int) -> None:
        self.sums = torch.zeros(n_classes, n_features, dtype=torch.float64)
        self.counts = torch.zeros(n_classes, dtype=torch.float64)

    def add(self, features: torch.Tensor, labels: torch.Tensor) -> None:
        """features (N, F, H, W), labels (N, H, W)."""
        flat = features.permute(0, 2, 3, 1).reshape(-1, features.shape[1]).double()
        index = labels.reshape(-1).long()
        self.sums.index_add_(0, index, flat)
        self.counts += torch.bincount(index, minlength=len(self.counts)).double()

    def centres(self) -> np.ndarray:
        return (self.sums / self.counts.clamp(min=1)[:, None]).numpy()

    def present(self) -> np.ndarray:
        return self.counts.numpy() > 0


def normalised_activations(logits: torch.Tensor) -> torch.Tensor:
    """The last convolutional layer's map, each pixel's vector scaled to unit ℓ2 norm: the
    layer has no non-linearity after it, so averaging its vectors per class is meaningful."""
    return F.normalize(logits, p=2, dim=1)


def feature_distances(centres: np.ndarray) -> np.ndarray:
    """``d̄[i, j]``: ℓ1 distance between class centres i and j."""
    return np.abs(centres[:, None, :] - centres[None, :, :]).sum(-1)


def update_ground(current: np.ndarray, distances: np.ndarray, kappa: float,
                  present: np.ndarray | None = None) -> np.ndarray:
    """``(f(d̄) + κ f(D)) / (1 + κ)``; rows and columns of classes absent from the sample keep f(D)."""
    new, old = normalise_ground(distances), normalise_ground(current)
    if present is not None:
        known = np.outer(present, present)
        new = np.where(known, new, old)
    blended = (new + kappa * old) / (1.0 + kappa)
    np.fill_diagonal(blended, 0.0)
    return blended
