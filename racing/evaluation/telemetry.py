"""Telemetry: every step of one evaluation episode, to see where and why a driver left the road.

:func:`record` drives an episode of ``racing evaluate`` (the same env, start and cap, through
:func:`racing.evaluation.rollout.run_episode`) with a recording wrapper on the outside, so it
keeps exactly what the driver was handed and what it did. :func:`save` writes it as
``DIR/<track>/<driver>.npz`` (numpy, no pickled objects), :func:`load` reads and checks it back.

Schema, format 2 (format 1, without ``episode``, reads as episode 0). Row 0 is the state after the reset, row ``k`` the state after step ``k``
(``steps + 1`` rows); the last row is where the episode ended.

Per row:

- ``t_s``: simulated time [s]
- ``x_m``, ``y_m``, ``yaw_rad``: the car's pose in the track's frame [m, m, rad]
- ``distance_m``: net progress along the centre line since the start [m] (what evaluate scores)
- ``lap_s_m``: position along the lap, from the start line [m], in [0, ``track_length_m``)
- ``laps``: complete laps so far
- ``speed_mps``, ``vx_mps``, ``vy_mps``: speed, and its longitudinal and lateral parts [m/s]
- ``lateral_m``: offset from the centre line, left positive [m]
- ``track_pos``: the same between the drivable edges (road and kerbs), -1 right … 1 left
- ``heading_error_rad``: car heading minus track heading [rad]
- ``action``: (rows, len(action_names)) float32, the action the driver chose in this state
  (NaN in the last row: the episode was over)
- ``rays_driver_m``: (rows, rays) float32, the rays in the observation the driver was handed
  (a pixel driver's are the CNN's predictions); NaN for a driver without a sonar observation
- ``rays_true_m``: (rows, rays) float32, the true rays at the same instant

Per episode: ``format`` (2), ``driver`` (its label), ``track`` (name), ``track_source`` (as
given), ``split``, ``seed`` (evaluate's), ``episode`` (evaluate's index), ``end`` (off_track, crashed, stuck, backwards, lap_limit or
time_limit), ``control_hz``, ``max_laps``, ``max_sim_time_s``, ``action_names``,
``ray_angles_deg`` (left positive), ``max_range_m``, ``car_length_m``, ``car_width_m``,
``track_length_m``, and the track to draw it on: ``track_centre_m``, ``track_left_m``,
``track_right_m`` ((n, 2) centre line and road edges) and ``track_s_m`` ((n,) each centre-line
point's distance from the start line), so a file plots without its track. The car's reference
lap on the centre line (:mod:`racing.evaluation.reference`) at those points:
``reference_standing_mps`` ((n + 1,) from rest at the start line, the last entry back at it)
and ``reference_flying_mps`` ((n,) a flying lap) [m/s].

Drivers that see the camera also have ``end_frames`` ((K, frames, H, W) uint8, the stacked
frames handed to the driver in the last :data:`END_WINDOW_S` seconds, the CNN's input for a
pixel driver) and ``end_rows`` ((K,) int64, the rows they belong to).
"""

from __future__ import annotations

import re
import zipfile
from collections import deque
from dataclasses import dataclass, fields
from pathlib import Path

import gymnasium as gym
import numpy as np

from racing.atomic import atomic_path
from racing.errors import RacingError
from racing.evaluation.reference import reference_lap
from racing.evaluation.rollout import Driver, EpisodeCap, EpisodeResult, episode_seed, make_eval_env, run_episode

FORMAT = 2
END_WINDOW_S = 2.0
"""The stretch before the end whose frames are kept: a pixel driver's last mistakes, not a whole lap of video."""


class TelemetryError(RacingError, ValueError):
    """A telemetry file is unreadable or not in the schema; the message names the file."""

    def __init__(self, source: str | Path, problem: str) -> None:
        super().__init__(f"{source}: {problem}")


@dataclass(frozen=True, eq=False)
class Telemetry:
    """One recorded episode; the fields are the file's schema (see the module docstring)."""

    t_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    yaw_rad: np.ndarray
    distance_m: np.ndarray
    lap_s_m: np.ndarray
    laps: np.ndarray
    speed_mps: np.ndarray
    vx_mps: np.ndarray
    vy_mps: np.ndarray
    lateral_m: np.ndarray
    track_pos: np.ndarray
    heading_error_rad: np.ndarray
    action: np.ndarray
    rays_driver_m: np.ndarray
    rays_true_m: np.ndarray
    format: int
    driver: str
    track: str
    track_source: str
    split: str
    seed: int
    episode: int
    end: str
    control_hz: float
    max_laps: int
    max_sim_time_s: float
    action_names: np.ndarray
    ray_angles_deg: np.ndarray
    max_range_m: float
    car_length_m: float
    car_width_m: float
    track_length_m: float
    track_centre_m: np.ndarray
    track_left_m: np.ndarray
    track_right_m: np.ndarray
    track_s_m: np.ndarray
    reference_standing_mps: np.ndarray
    reference_flying_mps: np.ndarray
    end_frames: np.ndarray | None = None
    end_rows: np.ndarray | None = None

    @property
    def rows(self) -> int:
        return len(self.t_s)

    @property
    def terminated(self) -> bool:
        """Ended by the driver (off the road, crashed, stuck, backwards), not by the cap."""
        return self.end not in ("lap_limit", "time_limit")


ROW_FIELDS = ("t_s", "x_m", "y_m", "yaw_rad", "distance_m", "lap_s_m", "laps", "speed_mps", "vx_mps", "vy_mps",
              "lateral_m", "track_pos", "heading_error_rad", "action", "rays_driver_m", "rays_true_m")
TEXT_FIELDS = ("driver", "track", "track_source", "split", "end")
INT_FIELDS = ("format", "seed", "episode", "max_laps")
SCALAR_FIELDS = INT_FIELDS + ("control_hz", "max_sim_time_s", "max_range_m", "car_length_m", "car_width_m",
                              "track_length_m")
OPTIONAL_FIELDS = ("end_frames", "end_rows")
OUTLINE_FIELDS = ("track_centre_m", "track_left_m", "track_right_m")
FIELDS = tuple(f.name for f in fields(Telemetry))


class _Recorder(gym.Wrapper):
    """Keeps every observation, info and action that pass between the driver and ``env``."""

    def __init__(self, env, window_rows: int) -> None:
        super().__init__(env)
        base = env.unwrapped
        self._car = base.car
        self._n_rays = len(base.ray_angles_deg)
        self._range_m = base.config.max_range_m
        self.rows: list[tuple] = []
        self.actions: list[np.ndarray] = []
        self.rays_driver: list[np.ndarray] = []
        self.rays_true: list[np.ndarray] = []
        self.frames: deque[tuple[int, np.ndarray]] = deque(maxlen=window_rows)

    def reset(self, **kwargs):
        observation, info = self.env.reset(**kwargs)
        for kept in (self.rows, self.actions, self.rays_driver, self.rays_true, self.frames):
            kept.clear()
        self._keep(observation, info)
        return observation, info

    def step(self, action):
        self.actions.append(np.array(action, dtype=np.float32))
        observation, reward, terminated, truncated, info = self.env.step(action)
        self._keep(observation, info)
        return observation, reward, terminated, truncated, info

    def _keep(self, observation, info: dict) -> None:
        """Copies, kept raw: :meth:`rays_m` converts them all at once at the end."""
        s = self._car.state
        self.rows.append((info["sim_time_s"], s.x, s.y, s.yaw, info["distance_m"], info["laps"], info["speed_mps"],
                          info["vx_mps"], info["vy_mps"], info["lateral_m"], info["track_pos"], info["angle_rad"]))
        if isinstance(observation, dict):
            sonar, camera = observation.get("sonar"), observation.get("camera")
        elif np.ndim(observation) == 1:
            sonar, camera = observation, None
        else:
            sonar, camera = None, observation
        true = info.get("true_sonar", sonar)
        self.rays_driver.append(None if sonar is None else np.array(sonar[:self._n_rays]))
        self.rays_true.append(None if true is None else np.array(true[:self._n_rays]))
        frames = info.get("frames", camera)
        if frames is not None:
            self.frames.append((len(self.rows) - 1, np.array(frames, dtype=np.uint8)))

    def rays_m(self, kept: list) -> np.ndarray:
        """(rows, rays) in metres from the kept sonar vectors; NaN where there was none."""
        missing = np.full(self._n_rays, np.nan, dtype=np.float32)
        rays = np.array([missing if v is None else v for v in kept], dtype=np.float32)
        return rays * np.float32(self._range_m)


def _lap_position(track, x: float, y: float) -> float:
    """Arc length of (x, y) along the lap: the start pose, a few metres past the start line."""
    offset = track.xy_m - (x, y)
    i = int(np.argmin(np.einsum("ij,ij->i", offset, offset)))
    return float(track.s_m[i] - offset[i] @ track.tangent[i])


def record(driver: Driver, label: str, track: str, seed: int, cap: EpisodeCap,
           episode: int = 0) -> tuple[Telemetry, EpisodeResult]:
    """Drive episode ``episode`` of ``evaluate(..., seed=seed, cap=cap)`` on ``track`` and keep every step.

    The episode is the one evaluate's table reports (the same env, episode seed and cap), so
    the :class:`EpisodeResult` returned is that row's.
    """
    env = make_eval_env(driver, track, cap)
    base = env.unwrapped
    config = base.config
    recorder = _Recorder(env, int(round(END_WINDOW_S * config.control_hz)) + 1)
    try:
        result = run_episode(driver, recorder, episode, episode_seed(seed, episode))
    finally:
        recorder.close()
    columns = np.array(recorder.rows, dtype=np.float64).T
    loaded = base.track
    n_actions = recorder.action_space.shape[0]
    action = np.vstack([np.array(recorder.actions, dtype=np.float32).reshape(-1, n_actions),
                        np.full((1, n_actions), np.nan, dtype=np.float32)])
    s0 = _lap_position(loaded, columns[1, 0], columns[2, 0])
    left, right = loaded.edges()
    reference = reference_lap(loaded, config.car)
    frames = list(recorder.frames)
    telemetry = Telemetry(
        t_s=columns[0], x_m=columns[1], y_m=columns[2], yaw_rad=columns[3], distance_m=columns[4],
        lap_s_m=np.mod(s0 + columns[4], loaded.length_m), laps=columns[5].astype(np.int64),
        speed_mps=columns[6], vx_mps=columns[7], vy_mps=columns[8], lateral_m=columns[9], track_pos=columns[10],
        heading_error_rad=columns[11], action=action, rays_driver_m=recorder.rays_m(recorder.rays_driver),
        rays_true_m=recorder.rays_m(recorder.rays_true), format=FORMAT, driver=label, track=loaded.name,
        track_source=str(track), split=loaded.split, seed=seed, episode=episode, end=result.end, control_hz=config.control_hz,
        max_laps=cap.max_laps, max_sim_time_s=cap.max_sim_time_s,
        action_names=np.array(["steer", "accel"] if config.action == "steer_accel" else ["steer", "throttle", "brake"]),
        ray_angles_deg=np.array(base.ray_angles_deg, dtype=np.float64), max_range_m=config.max_range_m,
        car_length_m=config.car.length_m, car_width_m=config.car.width_m, track_length_m=loaded.length_m,
        track_centre_m=loaded.xy_m, track_left_m=left, track_right_m=right, track_s_m=loaded.s_m,
        reference_standing_mps=reference.standing_speed_mps, reference_flying_mps=reference.speed_mps,
        end_frames=np.stack([f for _, f in frames]) if frames else None,
        end_rows=np.array([k for k, _ in frames], dtype=np.int64) if frames else None)
    return telemetry, result


def save(telemetry: Telemetry, path: str | Path) -> None:
    """Write ``telemetry`` to ``path`` (.npz) atomically: a temp file, then a rename."""
    path = Path(path)
    arrays = {name: np.asarray(getattr(telemetry, name)) for name in FIELDS if getattr(telemetry, name) is not None}
    with atomic_path(path) as tmp, tmp.open("wb") as handle:
        np.savez_compressed(handle, **arrays)


def load(path: str | Path) -> Telemetry:
    """Read a file :func:`save` wrote, without unpickling anything; a :class:`TelemetryError` says what is wrong."""
    if not Path(path).is_file():
        raise TelemetryError(path, "no such file")
    if not zipfile.is_zipfile(path):
        raise TelemetryError(path, "not a telemetry file (not an .npz archive)")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except ValueError as err:
        if "bject arrays" in str(err) or "pickle" in str(err):
            raise TelemetryError(path, "not a telemetry file: it holds pickled objects, which are never "
                                       "loaded") from None
        raise TelemetryError(path, f"not a readable .npz archive ({err})") from None
    except (OSError, EOFError, zipfile.BadZipFile) as err:
        raise TelemetryError(path, f"not a readable .npz archive ({err})") from None
    if arrays.get("format") is not None and arrays["format"].shape == () and int(arrays["format"]) == 1:
        arrays = {**arrays, "format": np.asarray(FORMAT), "episode": np.asarray(0)}  # format 1 recorded episode 0
    missing = [name for name in FIELDS if name not in arrays and name not in OPTIONAL_FIELDS]
    if missing:
        raise TelemetryError(path, f"not a telemetry file: no {', '.join(missing)}")
    if arrays["format"].shape != () or int(arrays["format"]) != FORMAT:
        raise TelemetryError(path, f"telemetry format {arrays['format']}; this version reads format {FORMAT}")
    values = {}
    for name in FIELDS:
        value = arrays.get(name)
        if value is None:
            values[name] = None
        elif name in TEXT_FIELDS or name == "action_names":
            if value.dtype.kind != "U" or value.ndim != (name == "action_names"):
                raise TelemetryError(path, f"{name} is not {'a list of names' if value.ndim else 'a text value'}")
            values[name] = value if value.ndim else str(value)
        elif value.dtype.kind not in "fiu":
            raise TelemetryError(path, f"{name} is not numeric (dtype {value.dtype})")
        elif name in SCALAR_FIELDS:
            if value.shape != ():
                raise TelemetryError(path, f"{name} is not a single value")
            values[name] = int(value) if name in INT_FIELDS else float(value)
        elif value.ndim == 0 or (name in OUTLINE_FIELDS and value.shape[1:] != (2,)):
            raise TelemetryError(path, f"{name} has shape {value.shape}")
        else:
            values[name] = value
    rows = len(values["t_s"])
    wrong = [name for name in ROW_FIELDS if values[name].ndim < 1 or len(values[name]) != rows]
    if rows < 1 or wrong:
        raise TelemetryError(path, f"{', '.join(wrong) or 't_s'}: not one entry per row ({rows} rows)")
    n_rays = len(values["ray_angles_deg"])
    if values["rays_driver_m"].shape != (rows, n_rays) or values["rays_true_m"].shape != (rows, n_rays):
        raise TelemetryError(path, f"the rays are not ({rows}, {n_rays}), one per ray angle a row")
    if values["action"].shape != (rows, len(values["action_names"])):
        raise TelemetryError(path, f"action is not ({rows}, {len(values['action_names'])})")
    n_points = len(values["track_centre_m"])
    if any(len(values[name]) != n_points for name in OUTLINE_FIELDS + ("track_s_m", "reference_flying_mps")) or \
            len(values["reference_standing_mps"]) != n_points + 1:
        raise TelemetryError(path, f"the track outline and reference are not one entry per point ({n_points} points)")
    frames, frame_rows = values["end_frames"], values["end_rows"]
    if (frames is None) != (frame_rows is None) or frames is not None and (
            frames.ndim != 4 or frame_rows.shape != frames.shape[:1] or np.any((frame_rows < 0) | (frame_rows >= rows))):
        raise TelemetryError(path, "end_frames and end_rows are not (K, frames, H, W) and K of the rows")
    return Telemetry(**values)


def slug(name: str) -> str:
    """A file-name-safe form of a track name or driver label (``pixels:gradient`` → ``pixels-gradient``)."""
    return re.sub(r"[^a-z0-9._]+", "-", name.lower()).strip("-.") or "unnamed"
