"""The shipped tracks in ``tracks/``, and resolving a track source: a name, a file or a generated track.

A track source is a shipped track's name, a track file (``.json``, ``.csv``, ``.xml``), or
``procedural:SEED`` / ``procedural:STYLE:SEED`` for the generator's track of that seed (style
``flowing`` when none is named). :func:`resolve_source` is the one place that parses them.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from pathlib import Path

from racing.tracks.errors import TrackError
from racing.tracks.generator import STYLE_NAMES, generate_track
from racing.tracks.geometry import REPORT_SPLITS, SPLITS, Track
from racing.tracks.io import load_track

TRACKS_DIR = Path(os.environ.get("RACING_TRACKS_DIR", Path(__file__).resolve().parents[2] / "tracks"))
CIRCUIT_POOLS = ("training-circuits", "validation", "torcs")
"""Folders of ``TRACKS_DIR`` holding pools of imported circuits, outside ``--tracks all``: the
circuits trained on beside the train track (split ``train``), the validation circuits (``val``)
and the seed paper's four TORCS tracks (``test``, named on their own for its Table 1)."""


PROCEDURAL = "procedural"
PROCEDURAL_SPLIT = "procedural"
"""The split of a generated track: none of the shipped splits, so never a test track."""


def procedural_source(style: str, seed: int) -> str:
    """The track source of a generated track: ``procedural:SEED`` (flowing) or ``procedural:STYLE:SEED``."""
    return f"{PROCEDURAL}:{seed}" if style == "flowing" else f"{PROCEDURAL}:{style}:{seed}"


def parse_procedural(source: str) -> tuple[str, int] | None:
    """``procedural:SEED`` or ``procedural:STYLE:SEED`` as (style, seed); None for other sources."""
    parts = str(source).split(":")
    if parts[0] != PROCEDURAL or len(parts) not in (2, 3):
        return None
    style = parts[1] if len(parts) == 3 else "flowing"
    if style not in STYLE_NAMES:
        raise TrackError(source, f"unknown style {style!r}; styles are {', '.join(STYLE_NAMES)}")
    try:
        seed = int(parts[-1])
    except ValueError:
        raise TrackError(source, "the seed after the last ':' must be an integer") from None
    if seed < 0:
        raise TrackError(source, f"the seed must be at least 0, not {seed}")
    return style, seed


@functools.lru_cache(maxsize=512)
def procedural_track(seed: int, style: str = "flowing") -> Track:
    """The generated track of ``seed`` (cached here and on disk: a training pool of seeds is built once)."""
    return generate_track(seed, style=style, source=procedural_source(style, seed))


@dataclass(frozen=True)
class ResolvedSource:
    source: str  # as given
    track: Track
    split: str  # the track's split, or PROCEDURAL_SPLIT for a generated track


def resolve_source(source: str | Path) -> ResolvedSource:
    """The track of a source and its split; a :class:`TrackError` names a source that is not one."""
    procedural = parse_procedural(str(source))
    if procedural is not None:
        style, seed = procedural
        return ResolvedSource(str(source), procedural_track(seed, style), PROCEDURAL_SPLIT)
    track = resolve_track(source)
    return ResolvedSource(str(source), track, track.split)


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


def parse_tracks(spec: str) -> list[str]:
    """``all`` (the train, dev and test tracks outside the circuit pools; the pools' circuits by
    ``split:train`` and ``split:val``), ``split:NAME``, shipped names, track files or
    ``procedural[:STYLE]:SEED``, comma-separated; each source once, in the order given."""
    sources: list[str] = []
    for item in (part.strip() for part in spec.split(",")):
        if not item:
            continue
        if item == "all":
            sources += [t.name for t in report_tracks()]
        elif item.startswith("split:"):
            split = item.split(":", 1)[1]
            if split not in SPLITS:
                raise TrackError(item, f"unknown split {split!r}; splits are {', '.join(SPLITS)}")
            sources += sorted(t.name for t in tracks_in_split(split))
        else:
            resolve_source(item)
            sources.append(item)
    if not sources:
        raise TrackError(spec, "no tracks selected")
    return list(dict.fromkeys(sources))


def selection_tracks(spec: str, held_out: tuple[str, ...] = ("test",),
                     use: str = "select a checkpoint") -> list[str]:
    """:func:`parse_tracks`, refusing a track of the ``held_out`` splits: what chooses a model
    must never see the tracks it is reported on."""
    sources = parse_tracks(spec)
    refused = [s for s in sources if resolve_source(s).split in held_out]
    if refused:
        splits = sorted({resolve_source(s).split for s in refused}, key=SPLITS.index)
        raise TrackError(", ".join(refused), f"a {' or '.join(splits)} track cannot {use} (it must stay held out)")
    return sources
