"""What every command shares: the one-line failure, option callbacks, and the errors a user can fix.

A bad input gives ``error: <input>: <problem>`` and exit code 2, never a traceback; Ctrl-C says what
was kept and exits 130.
"""

from __future__ import annotations

import math
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Mapping, NoReturn

import typer

from racing.configuration import ConfigError
from racing.coupling.drivers import sonar_source
from racing.distributed import check_installed
from racing.errors import RacingError
from racing.shipped import checkpoint_in
from racing.tracks.geometry import SPLITS

USER_ERRORS = (RacingError,)
"""Errors whose message is one line naming the input and the problem."""

RAY_HELP = ("Run on Ray: auto (a new local instance, or the cluster in RAY_ADDRESS) or a cluster's address "
            "(needs the ray extra).")
AGENT_HELP = "An agent checkpoint (or its model folder)"
PERCEPTION_HELP = ("pixels: any perception checkpoint or model folder instead of the shipped segmenter (a "
                   "segmenter drives through the Oracle, a ray CNN through its rays).")
SONAR_SOURCE_HELP = ("true (the sonar), oracle (the Oracle's rays on the camera's true segmentation) or pixels "
                     "(the Oracle's rays on the shipped segmenter's map: the rays --driver pixels drives on)")


def fail(message: str) -> NoReturn:
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code=2)


@contextmanager
def reported(*more: type[Exception], options: Mapping[str, str] | None = None):
    """A user's error (or one of ``more``) raised in the block as its one line and exit 2. A
    config's error whose key path is one of ``options`` (key path → option, the options given)
    names the option: ``--lr: must be positive, not -1.0``; one from a recipe names its file."""
    try:
        yield
    except USER_ERRORS + more as err:
        option = (options or {}).get(err.key) if isinstance(err, ConfigError) else None
        fail(f"{option}: {err.problem}" if option else str(err))


def given(overrides: Mapping[str, Any], options: Mapping[str, str]) -> dict[str, str]:
    """The options of ``options`` (key path → option) that were given: not None in ``overrides``."""
    return {key: options[key] for key, value in overrides.items() if value is not None}


@contextmanager
def interrupt_note(note: Callable[[], str]):
    """On Ctrl-C, say what was kept (``note()``) and exit 130, as a shell does for SIGINT."""
    try:
        yield
    except KeyboardInterrupt:
        typer.secho(f"interrupted: {note()}", fg=typer.colors.YELLOW, err=True)
        raise typer.Exit(code=130) from None


def seed(param: typer.CallbackParam, value: int | None) -> int | None:
    """A seed option: at least 0 (numpy and gymnasium take no negative seeds)."""
    if value is not None and value < 0:
        fail(f"{param.opts[0]}: a seed must be at least 0, not {value}")
    return value


def finite(param: typer.CallbackParam, value: float | None) -> float | None:
    if value is not None and not math.isfinite(value):
        fail(f"{param.opts[0]}: must be a finite number, not {value}")
    return value


def split(param: typer.CallbackParam, value: str) -> str:
    if value not in SPLITS:
        fail(f"{param.opts[0]}: unknown split {value!r}; splits are {', '.join(SPLITS)}")
    return value


def _check_output(path: Path, directory: bool) -> None:
    """Fail before any work if nothing can be written at ``path``: a directory where a file goes (or
    the reverse), or a file where one of the directories above it would be."""
    wanted, found = ("directory", "file") if directory else ("file", "directory")
    if path.exists() and path.is_dir() != directory:
        fail(f"{path}: is a {found}; give a path for a {wanted}")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                fail(f"{path}: {parent} is a file, so nothing can be written under it")
            break


def file_out(value: Path | None) -> Path | None:
    if value is not None:
        _check_output(value, directory=False)
    return value


def dir_out(value: Path | None) -> Path | None:
    if value is not None:
        _check_output(value, directory=True)
    return value


def _in_folder(name: str) -> Callable[[Path | None], Path | None]:
    def resolve(value: Path | None) -> Path | None:
        if value is None:
            return None
        with reported():
            return checkpoint_in(value, name)
    return resolve


agent_file = _in_folder("agent.zip")
"""A checkpoint option that also takes a model folder: the folder's ``agent.zip``."""
perception_file = _in_folder("perception.safetensors")
"""The same for a perception checkpoint: the folder's ``perception.safetensors``."""


def sonar_source_option(value: str) -> str:
    """``--sonar-source``: fail before any work if it names no source."""
    with reported():
        sonar_source(value)
    return value


def ray(value: str | None) -> str | None:
    """``--ray``: fail before any work if it is empty or Ray is not installed."""
    if value is not None:
        if not value.strip():
            fail("--ray: give auto or a Ray cluster's address")
        with reported():
            check_installed()
    return value
