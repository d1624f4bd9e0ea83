"""The one error type a bad track input raises."""

from __future__ import annotations

from pathlib import Path

from racing.errors import RacingError


class TrackError(RacingError, ValueError):
    """A track file or track data is invalid; the message names the input and the problem."""

    def __init__(self, source: str | Path, problem: str) -> None:
        self.source = str(source)
        self.problem = problem
        super().__init__(f"{self.source}: {problem}")
