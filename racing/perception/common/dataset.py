"""The perception dataset: compressed shards of stacked frames with their sensors, and a manifest.

A dataset directory holds ``manifest.json`` and one ``SPLIT-NNNNN.npz`` per shard. Every shard
has the same arrays, one row per recorded step:

=================  ==================  ====================================================
key                shape, dtype        content
=================  ==================  ====================================================
``frames``         (N, 3, 64, 64) u8   the last 3 grayscale camera frames, oldest first
``segmentation``   (N, 64, 64) u8      surface classes of the newest frame (``Surface``)
``sonar``          (N, R) f32          true ray readings, normalised to [0, 1]
``speed``          (N, 2) f32          longitudinal and lateral speed, m/s
``pose``           (N, 4) f32          distance along the centre line (m), lateral position
                                       (-1 … 1), angle to the track axis (rad), laps
``action``         (N, A) f32          the action applied (the teacher's, perturbed)
``teacher_action`` (N, A) f32          the teacher's own action at this state
``action_grad``    (N, A, R) f32       the agent's ∂(mean action)/∂(sonar ray) at this state
``episode``        (N,) i32            episode number within the shard
``track``          (N,) i16            index into the shard's ``tracks`` list in the manifest
=================  ==================  ====================================================

The manifest records the format version, the collection config, the sensor angles, the agent,
and per shard its file, split, seed, row count, tracks and SHA-256, so a shard replaced by
another (a dev shard copied over a train shard) is refused. Reading checks every float array
is finite and the rays are in [0, 1]. Shards are written to a temp file and renamed, the
manifest after each shard, so an interrupted collection resumes where it stopped and never
leaves a half-written file. Version 1 manifests, without checksums, are still read.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from racing.atomic import atomic_path, atomic_write_text
from racing.errors import RacingError

FORMAT = "racing-perception-data"
FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)  # version 1 has no shard checksums
MANIFEST = "manifest.json"
SPLITS = ("train", "dev", "test")


class DatasetError(RacingError, ValueError):
    """A dataset directory, manifest or shard that cannot be used; the message names the file."""


def shard_arrays_spec(n_rays: int, n_actions: int, n_frames: int = 3, image_px: int = 64) -> dict:
    """key → (row shape, dtype) of every shard array."""
    return {
        "frames": ((n_frames, image_px, image_px), np.uint8),
        "segmentation": ((image_px, image_px), np.uint8),
        "sonar": ((n_rays,), np.float32),
        "speed": ((2,), np.float32),
        "pose": ((4,), np.float32),
        "action": ((n_actions,), np.float32),
        "teacher_action": ((n_actions,), np.float32),
        "action_grad": ((n_actions, n_rays), np.float32),
        "episode": ((), np.int32),
        "track": ((), np.int16),
    }


def write_shard(path: Path, arrays: dict[str, np.ndarray]) -> str:
    """Write ``arrays`` as a compressed ``.npz`` at ``path`` atomically (temp file, then rename); its SHA-256."""
    with atomic_path(path) as tmp:
        with tmp.open("wb") as handle:
            np.savez_compressed(handle, **arrays)
        digest = file_sha256(tmp)
    return digest


def file_sha256(path: Path) -> str:
    with open(path, "rb") as handle:
        return hashlib.file_digest(handle, "sha256").hexdigest()


def read_shard(path: Path, expected_rows: int, spec: dict, sha256: str | None = None) -> dict[str, np.ndarray]:
    """The arrays of one shard, checked against the manifest's checksum (when it has one) and row
    count, the array spec, and for finite values (rays in [0, 1])."""
    try:
        matches = sha256 is None or file_sha256(path) == sha256
        if matches:
            with np.load(path, allow_pickle=False) as archive:
                arrays = {key: archive[key] for key in archive.files}
    except FileNotFoundError:
        raise DatasetError(f"{path}: shard listed in the manifest is missing") from None
    except (zipfile.BadZipFile, EOFError, ValueError, OSError) as err:
        raise DatasetError(f"{path}: shard is truncated or corrupt ({err})") from None
    if not matches:
        raise DatasetError(f"{path}: shard does not match its checksum in the manifest (replaced by another "
                           "file, or corrupt)")
    missing = sorted(set(spec) - set(arrays))
    if missing:
        raise DatasetError(f"{path}: shard lacks arrays {missing}")
    for key, (row_shape, dtype) in spec.items():
        array = arrays[key]
        if array.shape != (expected_rows, *row_shape) or array.dtype != dtype:
            raise DatasetError(f"{path}: array {key!r} is {array.dtype}{list(array.shape)}, the manifest says "
                               f"{np.dtype(dtype)}{[expected_rows, *row_shape]}")
        if array.dtype.kind == "f" and not np.isfinite(array).all():
            row = int(np.argwhere(~np.isfinite(array))[0][0])
            raise DatasetError(f"{path}: array {key!r} has a NaN or infinite value in row {row}")
    rays = arrays["sonar"]
    if rays.size and not (rays.min() >= 0.0 and rays.max() <= 1.0):
        raise DatasetError(f"{path}: array 'sonar' holds rays outside [0, 1], the normalised range")
    return arrays


def read_manifest(directory: Path) -> dict:
    path = Path(directory) / MANIFEST
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DatasetError(f"{path}: no manifest; is {directory} a dataset from `racing collect`?") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DatasetError(f"{path}: unreadable manifest ({err})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise DatasetError(f"{path}: not a {FORMAT} manifest")
    version = manifest.get("format_version")
    if version not in READABLE_VERSIONS:
        raise DatasetError(f"{path}: format version {version!r}; this code reads versions "
                           f"{', '.join(map(str, READABLE_VERSIONS))}")
    for key in ("ray_angles_deg", "n_actions", "shards"):
        if key not in manifest:
            raise DatasetError(f"{path}: manifest lacks {key!r}")
    angles, n_actions, shards = manifest["ray_angles_deg"], manifest["n_actions"], manifest["shards"]
    if not (isinstance(angles, list) and angles and all(isinstance(a, (int, float)) and not isinstance(a, bool)
                                                        and math.isfinite(a) for a in angles)):
        raise DatasetError(f"{path}: ray_angles_deg must be a list of finite numbers")
    if n_actions not in (2, 3):
        raise DatasetError(f"{path}: n_actions must be 2 or 3, not {n_actions!r}")
    if not isinstance(shards, list):
        raise DatasetError(f"{path}: shards must be a list")
    for k, shard in enumerate(shards):
        if not (isinstance(shard, dict) and isinstance(shard.get("file"), str) and shard.get("split") in SPLITS
                and isinstance(shard.get("rows"), int) and shard["rows"] >= 0 and isinstance(shard.get("tracks"), list)
                and Path(shard["file"]).name == shard["file"]
                and (version == 1 or isinstance(shard.get("sha256"), str))):
            raise DatasetError(f"{path}: shard entry {k} needs a file name, a split, rows, tracks"
                               f"{'' if version == 1 else ' and a sha256'}")
    return manifest


def write_manifest(directory: Path, manifest: dict) -> None:
    atomic_write_text(Path(directory) / MANIFEST, json.dumps(manifest, indent=1) + "\n")


@dataclass(frozen=True)
class PerceptionData:
    """One split of a dataset, all in memory."""

    split: str
    frames: np.ndarray
    segmentation: np.ndarray
    sonar: np.ndarray
    speed: np.ndarray
    pose: np.ndarray
    action: np.ndarray
    teacher_action: np.ndarray
    action_grad: np.ndarray
    episode: np.ndarray
    track: np.ndarray  # track names, one per row
    ray_angles_deg: tuple[float, ...]

    def __len__(self) -> int:
        return len(self.sonar)


def load_split(directory: str | Path, split: str) -> PerceptionData:
    """Every shard of ``split`` in ``directory``, concatenated in shard order."""
    directory = Path(directory)
    if split not in SPLITS:
        raise DatasetError(f"{directory}: unknown split {split!r}; splits are {', '.join(SPLITS)}")
    manifest = read_manifest(directory)
    angles = tuple(float(a) for a in manifest["ray_angles_deg"])
    spec = shard_arrays_spec(len(angles), int(manifest["n_actions"]))
    shards = [s for s in manifest["shards"] if s["split"] == split]
    if not shards:
        raise DatasetError(f"{directory / MANIFEST}: no {split} shards (collect them with `racing collect`)")
    parts: dict[str, list[np.ndarray]] = {key: [] for key in spec}
    tracks: list[np.ndarray] = []
    episode_offset = 0
    for shard in shards:
        arrays = read_shard(directory / shard["file"], shard["rows"], spec, shard.get("sha256"))
        names = np.asarray(shard["tracks"], dtype=object)
        if arrays["track"].size and (arrays["track"].min() < 0 or arrays["track"].max() >= len(names)):
            raise DatasetError(f"{directory / shard['file']}: track index outside the shard's {len(names)} tracks")
        tracks.append(names[arrays["track"]])
        arrays["episode"] = arrays["episode"] + episode_offset  # episodes unique across shards
        episode_offset = int(arrays["episode"].max()) + 1 if len(arrays["episode"]) else episode_offset
        for key in spec:
            parts[key].append(arrays[key])
    joined = {key: np.concatenate(value) for key, value in parts.items()}
    joined.pop("track")
    return PerceptionData(split=split, track=np.concatenate(tracks), ray_angles_deg=angles, **joined)


def load_splits(directories: Sequence[str | Path], split: str) -> PerceptionData:
    """``split`` of several datasets of the same rays, concatenated (DAgger's aggregate); a dataset
    without that split adds nothing."""
    found = [(d, load_split(d, split)) for d in directories
             if any(s["split"] == split for s in read_manifest(d)["shards"])]
    if not found:
        raise DatasetError(f"{', '.join(map(str, directories))}: no {split} shards (collect them with `racing collect`)")
    parts = [part for _, part in found]
    for directory, part in found:
        if part.ray_angles_deg != parts[0].ray_angles_deg:
            raise DatasetError(f"{directory}: rays at {list(part.ray_angles_deg)}, not the "
                               f"{list(parts[0].ray_angles_deg)} of {found[0][0]}")
    offsets = np.cumsum([0] + [int(p.episode.max()) + 1 if len(p) else 0 for p in parts[:-1]])
    joined = {f.name: np.concatenate([getattr(p, f.name) for p in parts])
              for f in dataclasses.fields(PerceptionData) if f.name not in ("split", "ray_angles_deg", "episode")}
    episodes = np.concatenate([p.episode + offset for p, offset in zip(parts, offsets)])
    return PerceptionData(split=split, ray_angles_deg=parts[0].ray_angles_deg, episode=episodes, **joined)


def random_subset(data: PerceptionData, n: int, seed: int) -> PerceptionData:
    """A seeded random ``n`` of ``data``'s frames, in their order (all of them for ``n`` 0 or at least
    their number): a training budget in frames, the same frames for every model of one seed."""
    if not n or n >= len(data):
        return data
    rows = np.sort(np.random.default_rng(seed).choice(len(data), n, replace=False))
    return dataclasses.replace(data, **{f.name: getattr(data, f.name)[rows] for f in dataclasses.fields(PerceptionData)
                                        if f.name not in ("split", "ray_angles_deg")})
