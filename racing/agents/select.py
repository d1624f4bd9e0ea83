"""Choose among an agent's checkpoints by roll-out distance on selection tracks.

Training keeps the best policy on its few ``eval_tracks``; with ``keep_eval_checkpoints`` it keeps
every evaluated policy, and :func:`score_checkpoints` compares them again on more tracks, so the
choice rests on more corners than a training-time evaluation can afford to drive.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Sequence

import numpy as np

from racing.agents.policy import SonarAgent
from racing.evaluation.rollout import Driver, EpisodeCap, evaluate


@dataclass(frozen=True)
class CheckpointScore:
    path: Path
    num_timesteps: int
    mean_m: float  # over every episode on every selection track
    min_m: float
    tracks_lapped: int  # selection tracks with at least one full lap
    tracks: int
    track_means_m: tuple[float, ...] = ()  # mean distance on each selection track, in their order

    @property
    def key(self) -> tuple[float, float]:
        """Higher is better: the mean distance, ties to the higher minimum."""
        return self.mean_m, self.min_m

    def to_dict(self, path: str | None = None) -> dict:
        """The score as JSON, its checkpoint named ``path`` (by default its own path)."""
        return {"path": str(self.path) if path is None else path, "num_timesteps": self.num_timesteps,
                "mean_m": self.mean_m, "min_m": self.min_m, "tracks_lapped": self.tracks_lapped,
                "tracks": self.tracks, "track_means_m": list(self.track_means_m)}

    @classmethod
    def from_dict(cls, entry: dict) -> "CheckpointScore":
        return cls(Path(entry["path"]), entry["num_timesteps"], entry["mean_m"], entry["min_m"],
                   entry["tracks_lapped"], entry["tracks"], tuple(entry["track_means_m"]))


def score_checkpoints(paths: Sequence[str | Path], tracks: Sequence[str], episodes: int, seed: int = 0,
                      cap: EpisodeCap = EpisodeCap(max_laps=1), workers: int | None = None,
                      progress: bool = True, ray: str | None = None,
                      make_driver: Callable[[Path], Driver] = SonarAgent.load) -> list[CheckpointScore]:
    """Every checkpoint driven ``episodes`` times on each of ``tracks`` (the
    same seeds for all); with ``ray``, on that Ray cluster (see :func:`evaluate`).

    ``make_driver`` builds the driver of a checkpoint's path (picklable, for the workers): the
    agent on the true sonar by default; the CLI's ``--sonar-source oracle`` passes the pixel pipeline's
    driver, so an agent trained for pixels is chosen as it will drive."""
    scores = []
    for path in paths:
        steps = SonarAgent.load(path).num_timesteps
        results = evaluate(partial(make_driver, Path(path)), list(tracks), episodes, seed, cap, workers, progress,
                           ray)
        distances = np.array([r.distance_m for r in results])
        lapped = {r.track for r in results if r.laps >= 1}
        track_means = distances.reshape(len(tracks), episodes).mean(axis=1)  # results come in task order
        scores.append(CheckpointScore(Path(path), steps, round(float(distances.mean()), 1),
                                      round(float(distances.min()), 1), len(lapped), len(tracks),
                                      tuple(round(float(m), 1) for m in track_means)))
    return scores


def best_checkpoint(scores: Sequence[CheckpointScore]) -> CheckpointScore:
    """The highest-scoring checkpoint; among equals, the earliest (fewest steps)."""
    if not scores:
        raise ValueError("no checkpoints to choose from")
    return max(scores, key=lambda s: (s.key, -s.num_timesteps))


def selection_record(scores: Sequence[CheckpointScore], tracks: Sequence[str], episodes: int, seed: int,
                     max_laps: int, sonar_source: str) -> dict:
    """``select-agent --json``: how the checkpoints were scored, every score and the best."""
    return {"tracks": list(tracks), "episodes": episodes, "seed": seed, "max_laps": max_laps,
            "sonar_source": sonar_source, "best": str(best_checkpoint(scores).path),
            "checkpoints": [s.to_dict() for s in scores]}
