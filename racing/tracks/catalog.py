"""The shipped tracks in ``tracks/`` and resolving a track by name or path."""

from __future__ import annotations

import functools
import os
from pathlib import Path

from racing.tracks.errors import TrackError
from racing.tracks.geometry import REPORT_SPLITS, SPLITS, Track
from racing.tracks.io import load_track

TRACKS_DIR = Path(os.environ.get("RACING_TRACKS_DIR", Path(__file__).resolve().parents[2] / "tracks"))
CIRCUIT_POOLS = ("training-circuits", "validation")
"""Folders of ``TRACKS_DIR`` holding pools of imported circuits, outside ``--tracks all``: the
circuits trained on beside the train track (split ``train``) and the validation circuits (``val``)."""


def track_files() -> list[Path]:
    """Every shipped track file, sorted by path."""
    return sorted(TRACKS_DIR.rglob("*.json"))


@functools.lru_cache(maxsize=64)
def _load_cached(path: str, mtime_ns: int) -> Track:
    return load_track(path)


def load_track_cached(path: str | Path) -> Track:
    path = Path(path).resolve()
    try:
        mtime = path.stat().st_mtime_ns
    except FileNotFoundError:
        raise TrackError(path, "no such track file") from None
    return _load_cached(str(path), mtime)


def shipped_tracks() -> list[Track]:
    return [load_track_cached(p) for p in track_files()]


def resolve_track(name_or_path: str | Path) -> Track:
    """A shipped track by name (case-insensitive, file stem or the file's name), or a track file."""
    candidate = Path(name_or_path)
    if candidate.suffix.lower() in (".json", ".csv", ".xml") or candidate.exists():
        return load_track_cached(candidate)
    wanted = str(name_or_path).lower()
    for path in track_files():
        if path.stem.lower() == wanted:
            return load_track_cached(path)
    for track in shipped_tracks():
        if track.name.lower() == wanted:
            return track
    names = ", ".join(p.stem for p in track_files())
    raise TrackError(name_or_path, f"no such track; shipped tracks are: {names}")


def report_tracks() -> list[Track]:
    """The tracks ``--tracks all`` names and every model card reports, by split then name: the
    train, dev and test tracks outside the circuit pools."""
    pools = {TRACKS_DIR / pool for pool in CIRCUIT_POOLS}
    tracks = [load_track_cached(p) for p in track_files() if not pools & set(p.parents)]
    return sorted((t for t in tracks if t.split in REPORT_SPLITS), key=lambda t: (SPLITS.index(t.split), t.name))


def tracks_in_split(split: str) -> list[Track]:
    return [t for t in shipped_tracks() if t.split == split]
