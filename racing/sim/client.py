"""Headless pybullet clients, without the banners pybullet's C code prints.

pybullet prints its build time to stderr on import and ``argv[0]=`` to stdout on connect; both
would land in the middle of the CLI's tables and progress bars.
"""

from __future__ import annotations

import os
import sys
from contextlib import contextmanager


@contextmanager
def _silenced(fd: int):
    (sys.stdout if fd == 1 else sys.stderr).flush()
    saved = os.dup(fd)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
        yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)
        os.close(devnull)


with _silenced(2):
    import pybullet
from pybullet_utils.bullet_client import BulletClient  # noqa: E402


def direct_client() -> BulletClient:
    """A new ``BulletClient`` in DIRECT mode."""
    with _silenced(1):
        return BulletClient(connection_mode=pybullet.DIRECT)
