"""The on-disk cache: generated tracks and track meshes, kept between processes.

Where: the directory named by the environment variable ``RACING_CACHE_DIR``, by default
``~/.cache/racing``; set it to the empty string to keep nothing on disk. Generating a track
costs about 0.3 s, and every process that drives a pool of generated tracks (training, its
evaluation callback, each of select-agent's workers) would generate the pool again.

An entry is a JSON file of float64 arrays (raw little-endian bytes, base64: exact and quick to
read) with the key it was written for and a SHA-256 of its contents. Nothing read is unpickled;
an entry whose key, checksum or shapes do not match is ignored (and rewritten by the caller).
Writes are atomic (a temporary file, then a rename), so a reader never sees half an entry and
processes that write the same entry at once are harmless. A cache that cannot be written (a
read-only directory, a full disk) warns once and is skipped: results never depend on it.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import warnings
from pathlib import Path

import numpy as np
from racing.atomic import atomic_write_text

FORMAT = "racing-cache-entry/1"


def cache_dir() -> Path | None:
    """The cache directory, or None when ``RACING_CACHE_DIR`` is set to the empty string."""
    value = os.environ.get("RACING_CACHE_DIR")
    if value is None:
        return Path.home() / ".cache" / "racing"
    return Path(value) if value else None


def _checksum(key: dict, scalars: dict[str, float], arrays: dict[str, np.ndarray]) -> str:
    digest = hashlib.sha256(json.dumps([key, scalars], sort_keys=True).encode())
    for name in sorted(arrays):
        array = arrays[name]
        digest.update(f"{name}{array.shape}".encode())
        digest.update(array.tobytes())
    return digest.hexdigest()


def write_entry(path: Path, key: dict, scalars: dict[str, float], arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` (as float64) and ``scalars`` under ``key`` to ``path``, atomically."""
    arrays = {name: np.asarray(a, dtype="<f8") for name, a in arrays.items()}
    entry = {
        "format": FORMAT,
        "key": key,
        "scalars": scalars,
        "arrays": {name: {"shape": list(a.shape), "data": base64.b64encode(a.tobytes()).decode("ascii")}
                   for name, a in arrays.items()},
        "sha256": _checksum(key, scalars, arrays),
    }
    try:
        atomic_write_text(path, json.dumps(entry))
    except OSError as err:
        warnings.warn(f"racing cache: cannot write to {path.parent} ({err.strerror or err}); going on without it",
                      RuntimeWarning, stacklevel=2)


def read_entry(path: Path, key: dict) -> tuple[dict[str, float], dict[str, np.ndarray]] | None:
    """The scalars and arrays of the entry at ``path`` written for ``key``; None if missing or not valid."""
    try:
        entry = json.loads(path.read_bytes())
        if entry["format"] != FORMAT or entry["key"] != key:
            return None
        scalars = {name: float(value) for name, value in entry["scalars"].items()}
        arrays = {}
        for name, stored in entry["arrays"].items():
            shape = tuple(int(n) for n in stored["shape"])
            data = base64.b64decode(stored["data"], validate=True)
            arrays[name] = np.frombuffer(data, dtype="<f8").reshape(shape).astype(np.float64)
        if entry["sha256"] != _checksum(key, scalars, arrays):
            return None
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None  # missing, unreadable, not JSON, or not an entry: regenerate
    return scalars, arrays
