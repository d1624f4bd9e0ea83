"""``racing evaluate-perception``: a perception checkpoint scored on the stored frames of one split,
and the segmenter's inference speed for ``racing bench-pixels``.

A segmenter gets the segmentation scores of ``racing.perception.segmentation.metrics``; any model with a ray
head (SonarNet, a joint SegNet) gets the ray mean absolute error in metres, so a joint model and
a ray-only CNN are compared on the same frames.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from racing.timing import ForwardBench, bench_forward
from racing.perception.common.checkpoint import load_perception, read_perception_metadata
from racing.perception.common.dataset import PerceptionData, load_splits
from racing.perception.segmentation.model import SegNet, is_segmenter, load_segmenter, predict_segmentation


@dataclass(frozen=True)
class Evaluation:
    report: dict  # the JSON: classes, miou, pixel_accuracy, severe_error_rate, confusion; ray_mae_m with rays
    data: PerceptionData
    masks: np.ndarray | None  # predicted masks, for segmenters
    metadata: dict


def evaluate_perception(path: str | Path, data_dirs: Sequence[str | Path], split: str,
                        batch_size: int = 128) -> Evaluation:
    from racing.perception.segmentation.metrics import confusion_matrix, segmentation_scores
    from racing.perception.sonarnet.train import predict

    metadata = read_perception_metadata(path)
    data = load_splits([Path(d) for d in data_dirs], split)
    max_range_m = float((metadata.get("train") or {}).get("max_range_m", 200.0))
    report: dict = {}
    masks, rays = None, None
    if is_segmenter(metadata):
        model, metadata = load_segmenter(path)
        _check_frames(path, model.config, data)
        masks, rays = predict_segmentation(model, data.frames, batch_size)
        report = segmentation_scores(confusion_matrix(data.segmentation, masks))
    else:
        model, metadata = load_perception(path)
        _check_frames(path, model.config, data)
        rays = predict(model, data.frames, batch_size)
    if rays is not None:
        if rays.shape[1] != data.sonar.shape[1]:
            from racing.perception.common.checkpoint import PerceptionCheckpointError

            raise PerceptionCheckpointError(f"{path}: predicts {rays.shape[1]} rays; the data has "
                                            f"{data.sonar.shape[1]}")
        report["ray_mae_m"] = float(np.abs(rays - data.sonar).mean() * max_range_m)
    return Evaluation(report, data, masks, metadata)


def _check_frames(path, config, data: PerceptionData) -> None:
    from racing.perception.common.checkpoint import PerceptionCheckpointError

    expected = (config.n_frames, config.image_px, config.image_px)
    if data.frames.shape[1:] != expected:
        raise PerceptionCheckpointError(f"{path}: reads frames of {list(expected)}, the data has "
                                        f"{list(data.frames.shape[1:])}")


def bench_segmenter(model: SegNet, batch: int, repeats: int, seed: int = 0) -> ForwardBench:
    """The forward pass (class scores and argmax mask), timed by :func:`racing.timing.bench_forward`."""
    model = model.eval()
    return bench_forward(lambda frames: model(frames).logits.argmax(1), batch, repeats, seed)
