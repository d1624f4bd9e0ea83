"""The base of every error a user can meet: one class, so the CLI catches one thing.

Each subclass is raised for input a user can fix (a file, an option, a config value) or for a run
that stopped on its own terms (a diverging loss), and its message is one line that names the input
and the problem. The CLI prints that line and exits 2; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations


class RacingError(Exception):
    """An input that cannot be used, or a run that had to stop; the message names it and says why."""


class TrainingDiverged(RacingError, RuntimeError):
    """A loss, an observation or a parameter became NaN or infinite: training stopped; the message
    says which checkpoint, if any, is kept."""
