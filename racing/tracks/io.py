"""Reading and writing track files, and importing the racetrack-database CSV format.

Track file format, version 1 (JSON, UTF-8)::

    {
      "format": "racing-track",
      "version": 1,
      "name": "Meadow",
      "split": "dev",                     # train | dev | val | test
      "provenance": "original design, racing project",
      "smoothing_m": 0.0,                 # RMS metres the spline may pass from the points; 0 interpolates
      "width_left_m": 7.0,                # a number, or one number per point
      "width_right_m": 7.0,
      "centerline_m": [[x, y], ...]       # closed loop in driving order; point 0 is the start line
    }

Widths run from the centre line to the road edges. The loop closes from the last point back to
the first; repeating the first point at the end is allowed.

Version 2 adds two optional keys, for a track in three dimensions (``docs/tracks.md``)::

      "z_m": [z, ...],                    # height of each centre-line point, metres
      "bank_deg": 0.0                     # a number, or one per point; positive raises the left edge

A version 1 file is flat; a version 2 file without either key is flat too.
"""

from __future__ import annotations

import json
import math
from numbers import Real
from pathlib import Path

import numpy as np

from racing.atomic import atomic_write_text
from racing.tracks.errors import TrackError
from racing.tracks.geometry import Track, TrackSpec, build_track
from racing.tracks.torcs import read_torcs_track

FORMAT_NAME = "racing-track"
FORMAT_VERSION = 2
FLAT_FORMAT_VERSION = 1
"""The version a flat track is written in, so that files written before heights stay as they were."""
CSV_HEADER = "# x_m,y_m,w_tr_right_m,w_tr_left_m"
IMPORT_SMOOTHING_M = 0.25
"""Spline smoothing for imported GPS centre lines, in metres RMS."""


def load_track(path: str | Path) -> Track:
    """Load and validate a track file (JSON, a racetrack-database CSV or a TORCS track XML)."""
    path = Path(path)
    if path.suffix.lower() == ".csv":
        return build_track(read_racetrack_csv(path), path)
    if path.suffix.lower() == ".xml":
        return build_track(read_torcs_track(path), path)
    return build_track(read_track_spec(path), path)


def read_track_spec(path: str | Path) -> TrackSpec:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise TrackError(path, "no such track file") from None
    except (OSError, UnicodeDecodeError) as err:
        raise TrackError(path, f"cannot be read ({err})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise TrackError(path, f"is not valid JSON: {err.msg} at line {err.lineno}, column {err.colno}") from None
    except RecursionError:
        raise TrackError(path, "is not a track file: its JSON is nested too deep") from None
    return spec_from_dict(data, path)


def spec_from_dict(data: object, source: str | Path) -> TrackSpec:
    if not isinstance(data, dict):
        raise TrackError(source, "a track file must hold a JSON object")
    if data.get("format") != FORMAT_NAME:
        raise TrackError(source, f'"format" must be "{FORMAT_NAME}", not {data.get("format")!r}')
    version = data.get("version")
    if isinstance(version, bool) or version not in (FLAT_FORMAT_VERSION, FORMAT_VERSION):
        raise TrackError(source, f"unsupported format version {version!r}; this version reads "
                                 f"{FLAT_FORMAT_VERSION} and {FORMAT_VERSION}")
    for key in ("name", "split", "provenance", "centerline_m", "width_left_m", "width_right_m"):
        if key not in data:
            raise TrackError(source, f'the key "{key}" is missing')
    heights = {"z_m", "bank_deg"} & set(data)
    if heights and version == FLAT_FORMAT_VERSION:
        raise TrackError(source, f'"{sorted(heights)[0]}" needs "version": {FORMAT_VERSION}; version 1 tracks are flat')
    unknown = set(data) - {"format", "version", "name", "split", "provenance", "smoothing_m",
                           "centerline_m", "width_left_m", "width_right_m", "z_m", "bank_deg"}
    if unknown:
        raise TrackError(source, f"unknown keys: {', '.join(sorted(unknown))}")
    for key in ("name", "split", "provenance"):
        if not isinstance(data[key], str):
            raise TrackError(source, f'"{key}" must be a string')
    points = data["centerline_m"]
    if not isinstance(points, list):
        raise TrackError(source, '"centerline_m" must be a list of [x, y] points')
    xy = np.empty((len(points), 2))
    for row, point in enumerate(points):
        if not isinstance(point, list) or len(point) != 2:
            raise TrackError(source, f"centerline_m[{row}] must be an [x, y] pair, not {point!r}")
        for col, value in enumerate(point):
            xy[row, col] = _number(value, f"centerline_m[{row}][{col}]", source)
    per_point = {key: _per_point(data[key], key, len(points), source)
                 for key in ("width_left_m", "width_right_m", "bank_deg") if key in data}
    if "z_m" in data:
        if not isinstance(data["z_m"], list):
            raise TrackError(source, '"z_m" must be a list of heights, one per point')
        per_point["z_m"] = _per_point(data["z_m"], "z_m", len(points), source)
    smoothing = _number(data.get("smoothing_m", 0.0), "smoothing_m", source)
    return TrackSpec(
        name=data["name"],
        split=data["split"],
        provenance=data["provenance"],
        centerline_m=xy,
        width_left_m=per_point["width_left_m"],
        width_right_m=per_point["width_right_m"],
        smoothing_m=smoothing,
        z_m=per_point.get("z_m"),
        bank_deg=per_point.get("bank_deg"),
    )


def _per_point(value: object, key: str, n_points: int, source) -> np.ndarray:
    """A number, or a list of one number per point."""
    if isinstance(value, list):
        if len(value) != n_points:
            raise TrackError(source, f'"{key}" has {len(value)} values for {n_points} points')
        return np.array([_number(v, f"{key}[{i}]", source) for i, v in enumerate(value)])
    return np.array(_number(value, key, source))


def _number(value: object, where: str, source) -> float:
    if isinstance(value, bool) or not isinstance(value, Real):
        raise TrackError(source, f"{where} is not a number: {value!r}")
    try:
        number = float(value)
    except OverflowError:  # an integer beyond any float
        number = math.inf
    if not math.isfinite(number):
        raise TrackError(source, f"{where} is NaN or infinite")
    return number


def spec_to_dict(spec: TrackSpec) -> dict:
    def per_point(values: np.ndarray):
        values = np.asarray(values, dtype=float)
        if values.ndim == 0 or np.all(values == values.flat[0]):
            return round(float(values.flat[0]), 4)
        return [round(float(v), 4) for v in values]

    elevated = spec.z_m is not None or spec.bank_deg is not None
    data = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION if elevated else FLAT_FORMAT_VERSION,
        "name": spec.name,
        "split": spec.split,
        "provenance": spec.provenance,
        "smoothing_m": spec.smoothing_m,
        "width_left_m": per_point(spec.width_left_m),
        "width_right_m": per_point(spec.width_right_m),
    }
    if spec.z_m is not None:
        data["z_m"] = [round(float(z), 4) for z in spec.z_m]
    if spec.bank_deg is not None:
        data["bank_deg"] = per_point(spec.bank_deg)
    data["centerline_m"] = [[round(float(x), 4), round(float(y), 4)] for x, y in spec.centerline_m]
    return data


def write_track_spec(spec: TrackSpec, path: str | Path) -> None:
    """Validate ``spec`` and write it atomically (temp file, then rename)."""
    path = Path(path)
    build_track(spec, path)
    text = json.dumps(spec_to_dict(spec), indent=1)
    atomic_write_text(path, text + "\n")


def read_racetrack_csv(path: str | Path, split: str = "test", name: str | None = None) -> TrackSpec:
    """Read the TUM racetrack-database format: ``x_m,y_m,w_tr_right_m,w_tr_left_m``, closed."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        raise TrackError(path, "no such CSV file") from None
    except (OSError, UnicodeDecodeError) as err:
        raise TrackError(path, f"cannot be read ({err})") from None
    rows = []
    for lineno, line in enumerate(lines, start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        fields = [f.strip() for f in stripped.split(",")]
        if len(fields) != 4:
            raise TrackError(path, f"line {lineno} has {len(fields)} fields; expected 4 ({CSV_HEADER[2:]})")
        values = []
        for column, text in zip(("x_m", "y_m", "w_tr_right_m", "w_tr_left_m"), fields):
            try:
                value = float(text)
            except ValueError:
                raise TrackError(path, f"line {lineno}: {column} is not a number: {text!r}") from None
            if not math.isfinite(value):
                raise TrackError(path, f"line {lineno}: {column} is NaN or infinite")
            values.append(value)
        rows.append(values)
    if not rows:
        raise TrackError(path, "holds no data rows")
    data = np.array(rows)
    return TrackSpec(
        name=name or path.stem,
        split=split,
        provenance=f"imported from {path.name} (TUMFTM racetrack-database, LGPL-3.0)",
        centerline_m=data[:, :2],
        width_left_m=data[:, 3],
        width_right_m=data[:, 2],
        smoothing_m=IMPORT_SMOOTHING_M,
    )
