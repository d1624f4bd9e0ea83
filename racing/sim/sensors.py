"""Sensors after TORCS's SCR model: sonar rays, track position and a front camera. One job each."""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np
import pybullet

from racing.configuration import check_fields, positive, require
from racing.sim.world import COLOURS, EDGE_GROUP, Surface, TrackWorld
from racing.tracks.geometry import Track

UNIFORM_RAY_ANGLES_DEG = tuple(float(a) for a in np.linspace(-90.0, 90.0, 19))
TORCS_RAY_ANGLES_DEG = (-45.0, -19.0, -12.0, -7.0, -4.0, -2.5, -1.7, -1.0, -0.5, 0.0,
                        0.5, 1.0, 1.7, 2.5, 4.0, 7.0, 12.0, 19.0, 45.0)
RAY_PRESETS = {"uniform": UNIFORM_RAY_ANGLES_DEG, "torcs": TORCS_RAY_ANGLES_DEG}


def ray_angles(preset_or_angles: str | tuple[float, ...]) -> tuple[float, ...]:
    """Resolve ``"uniform"``, ``"torcs"`` or an explicit tuple of angles (degrees, left positive)."""
    if isinstance(preset_or_angles, str):
        if preset_or_angles not in RAY_PRESETS:
            raise ValueError(f"ray_angles: unknown preset {preset_or_angles!r}; choose one of {sorted(RAY_PRESETS)}")
        return RAY_PRESETS[preset_or_angles]
    angles = tuple(float(a) for a in preset_or_angles)
    if not angles or any(not -180.0 <= a <= 180.0 for a in angles):
        raise ValueError("ray_angles: give at least one angle, each within [-180, 180] degrees")
    return angles


def mirror_symmetric(angles_deg: tuple[float, ...]) -> bool:
    """Whether the rays, read in reverse order, are their own mirror image (each angle negated)."""
    angles = np.asarray(angles_deg, dtype=float)
    return bool(np.allclose(angles, -angles[::-1]))


class Sonar:
    """Range to the edge of the drivable surface along each ray, in one ``rayTestBatch`` call.

    Angles are relative to the car's heading, negative to the right, as TORCS's track sensors
    (which list them right to left). Readings are normalised by ``max_range_m`` to [0, 1]; a
    ray that hits nothing within range reads 1.
    """

    def __init__(self, world: TrackWorld, angles_deg: tuple[float, ...], max_range_m: float = 200.0,
                 height_m: float = 0.5) -> None:
        self.world = world
        self.angles_deg = angles_deg
        self.max_range_m = max_range_m
        self.height_m = height_m
        rad = [math.radians(a) for a in angles_deg]
        self._cos = [math.cos(a) for a in rad]
        self._sin = [math.sin(a) for a in rad]

    def read(self, x: float, y: float, yaw: float, surface: RoadSurface | None = None) -> list[float]:
        """The rays from the car at (x, y) heading ``yaw``; on a track with heights, ``surface`` is
        the road under the car (:meth:`TrackLocator.surface`), and the rays are cast in its plane."""
        c, s = math.cos(yaw), math.sin(yaw)
        reach = self.max_range_m
        if surface is not None:
            return self._read_on(x, y, c, s, surface)
        z = self.height_m
        origin = (x, y, z)
        starts = [origin] * len(self._cos)
        ends = [(x + reach * (c * ca - s * sa), y + reach * (s * ca + c * sa), z)
                for ca, sa in zip(self._cos, self._sin)]
        hits = self.world.client.rayTestBatch(starts, ends, numThreads=1, collisionFilterMask=EDGE_GROUP)
        return [hit[2] for hit in hits]

    def _read_on(self, x: float, y: float, c: float, s: float, surface: RoadSurface) -> list[float]:
        """Rays in the road's plane, ``height_m`` above it: a ray at plan direction (u, v) climbs
        the plane's gradient times its run, and is ``max_range_m`` long along the plane."""
        gx, gy = surface.gradient_x, surface.gradient_y
        z = surface.z_m + self.height_m
        origin = (x, y, z)
        starts = [origin] * len(self._cos)
        ends = []
        for ca, sa in zip(self._cos, self._sin):
            u, v = c * ca - s * sa, s * ca + c * sa
            rise = gx * u + gy * v
            run = self.max_range_m / math.sqrt(1.0 + rise * rise)
            ends.append((x + run * u, y + run * v, z + run * rise))
        hits = self.world.client.rayTestBatch(starts, ends, numThreads=1, collisionFilterMask=EDGE_GROUP)
        return [hit[2] for hit in hits]


@dataclass(frozen=True)
class TrackPose:
    """Where the car is relative to the track at one instant."""

    progress_m: float  # change in arc position since the previous update, wrapped to the shorter way
    lateral_m: float  # offset from the centre line, left positive
    track_pos: float  # lateral offset normalised to [-1, 1] between the drivable edges (TORCS trackPos)
    angle_rad: float  # car heading minus track heading, in (-pi, pi]
    index: int  # nearest track point
    left_edge_m: float  # drivable half-width to the left here
    right_edge_m: float


class RoadSurface(NamedTuple):
    """The road under the car on a track with heights: its height there and its plane's slope
    (a named tuple: one is made every step)."""

    z_m: float
    gradient_x: float  # dz/dx of the road's plane, world frame
    gradient_y: float  # dz/dy

    def frame(self, yaw: float) -> tuple[tuple[float, float, float], ...]:
        """Unit vectors forward, left and up of a car heading ``yaw`` on this plane (world frame)."""
        fx, fy = math.cos(yaw), math.sin(yaw)
        forward = _unit((fx, fy, self.gradient_x * fx + self.gradient_y * fy))
        left = _unit((-fy, fx, -self.gradient_x * fy + self.gradient_y * fx))
        up = _unit((forward[1] * left[2] - forward[2] * left[1], forward[2] * left[0] - forward[0] * left[2],
                    forward[0] * left[1] - forward[1] * left[0]))
        return forward, left, up


def _unit(v: tuple[float, float, float]) -> tuple[float, float, float]:
    norm = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    return v[0] / norm, v[1] / norm, v[2] / norm


MAX_WALK_SEGMENTS = 64


def _locator_tables(track: Track, drivable_left_m: np.ndarray, drivable_right_m: np.ndarray) -> tuple:
    nxt = np.roll(track.xy_m, -1, axis=0) - track.xy_m
    heights = None
    if track.elevated:
        heights = (track.z_m.tolist(), track.grade.tolist(), np.tan(track.bank_rad).tolist())
    return (track.n_points, track.length_m, track.xy_m[:, 0].tolist(), track.xy_m[:, 1].tolist(),
            np.linalg.norm(nxt, axis=1).tolist(), (nxt[:, 0] / np.linalg.norm(nxt, axis=1)).tolist(),
            (nxt[:, 1] / np.linalg.norm(nxt, axis=1)).tolist(), track.s_m.tolist(), drivable_left_m.tolist(),
            drivable_right_m.tolist(), np.arctan2(nxt[:, 1], nxt[:, 0]).tolist(), heights)


_LOCATOR_TABLES: weakref.WeakKeyDictionary[TrackWorld, tuple] = weakref.WeakKeyDictionary()


class TrackLocator:
    """Projects the car onto the centre line, walking from the last match so it stays local.

    Walking one segment at a time means the match cannot jump to a nearby section of the track
    (a hairpin's other leg, or the other pass of a figure-eight at its bridge): progress follows
    the road, not the straight line the car takes, and the pass the car is on is the one it came
    along, never merely the nearest.
    """

    def __init__(self, track: Track, drivable_left_m: np.ndarray, drivable_right_m: np.ndarray) -> None:
        self._use(_locator_tables(track, drivable_left_m, drivable_right_m))

    @classmethod
    def on(cls, world: TrackWorld) -> TrackLocator:
        """A locator on ``world``'s track and drivable edges. Its tables (Python lists, quick to
        index) are built once per world and shared: an env that keeps its tracks' worlds
        switches back to each again and again, and building them costs more than the switch."""
        tables = _LOCATOR_TABLES.get(world)
        if tables is None:
            tables = _locator_tables(world.track, world.drivable_left_m, world.drivable_right_m)
            _LOCATOR_TABLES[world] = tables
        locator = cls.__new__(cls)
        locator._use(tables)
        return locator

    def _use(self, tables: tuple) -> None:
        (self.n, self.length_m, self._x, self._y, self._seg_len, self._dx, self._dy, self._s, self._left,
         self._right, self._heading, self._heights) = tables
        self.index = 0
        self.arc_m = 0.0
        self._frac = 0.0
        self._lateral = 0.0

    def _along(self, i: int, x: float, y: float) -> float:
        return (x - self._x[i]) * self._dx[i] + (y - self._y[i]) * self._dy[i]

    def reset(self, index: int, x: float, y: float, yaw: float) -> TrackPose:
        """Start matching at track point ``index``; the pose's progress is from that point."""
        self.index = index % self.n
        self.arc_m = self._s[self.index]
        return self.locate(x, y, yaw)

    def locate(self, x: float, y: float, yaw: float) -> TrackPose:
        i = self.index
        n = self.n
        t = self._along(i, x, y)
        for _ in range(MAX_WALK_SEGMENTS):
            if t > self._seg_len[i]:
                j = (i + 1) % n
                tj = self._along(j, x, y)
                if tj < 0.0:
                    break
                i, t = j, tj
            elif t < 0.0:
                j = (i - 1) % n
                tj = self._along(j, x, y)
                if tj > self._seg_len[j]:
                    break
                i, t = j, tj
            else:
                break
        t = max(0.0, min(t, self._seg_len[i]))
        lateral = (y - self._y[i]) * self._dx[i] - (x - self._x[i]) * self._dy[i]
        arc = self._s[i] + t
        progress = arc - self.arc_m
        half = 0.5 * self.length_m
        if progress > half:
            progress -= self.length_m
        elif progress < -half:
            progress += self.length_m
        self.arc_m = arc
        self.index = i
        frac = t / self._seg_len[i]
        self._frac = frac
        self._lateral = lateral
        k = (i + 1) % n
        left = self._left[i] + frac * (self._left[k] - self._left[i])
        right = self._right[i] + frac * (self._right[k] - self._right[i])
        track_pos = lateral / left if lateral >= 0.0 else lateral / right
        angle = yaw - self._heading[i]
        angle = (angle + math.pi) % (2.0 * math.pi) - math.pi
        return TrackPose(progress, lateral, track_pos, angle, i, left, right)

    def surface(self) -> RoadSurface | None:
        """The road under the last match (None on a flat track): the centre line's height and
        banking interpolated along its segment, the height tilted by the banking at the car's
        offset, and the plane's gradient of grade along the track and banking across it."""
        if self._heights is None:
            return None
        z, grade, tilt = self._heights
        i, f = self.index, self._frac
        k = (i + 1) % self.n
        grade_here = grade[i] + f * (grade[k] - grade[i])
        tilt_here = tilt[i] + f * (tilt[k] - tilt[i])
        dx, dy = self._dx[i], self._dy[i]
        return RoadSurface(z[i] + f * (z[k] - z[i]) + self._lateral * tilt_here,
                           grade_here * dx - tilt_here * dy, grade_here * dy + tilt_here * dx)


@dataclass(frozen=True)
class CameraConfig:
    width_px: int = 64
    height_px: int = 64
    fov_deg: float = 80.0  # vertical and horizontal (square image)
    height_m: float = 3.0  # eye height above the road: a roof mount above the driver
    forward_m: float = -0.3  # eye position ahead of the centre of mass (driver sits behind it)
    pitch_deg: float = -15.0  # negative looks down
    near_m: float = 0.2
    far_m: float = 250.0
    view_distance_m: float = 160.0  # chunks further than this are hidden before rendering

    def __post_init__(self) -> None:
        check_fields(self)
        positive(self, "width_px", "height_px", "fov_deg", "height_m", "near_m", "far_m", "view_distance_m")
        require(self.fov_deg < 180.0 and self.near_m < self.far_m and -90.0 <= self.pitch_deg <= 90.0, "camera",
                f"needs fov_deg < 180, near_m < far_m and pitch_deg in [-90, 90], not {self}")


GRASS_RGB = tuple(int(round(255 * v)) for v in COLOURS["grass"][:3])


def ground_rows(height_px: int, fov_deg: float, pitch_deg: float) -> np.ndarray:
    """(H, 1) bool: image rows whose view rays point below the horizon (flat world, no roll).

    A pixel's ray has height component ``sin(pitch) + v * cos(pitch)`` for its normalised image
    row coordinate ``v`` (up positive), the same for every column.
    """
    rows = np.arange(height_px)
    v = (1.0 - 2.0 * (rows + 0.5) / height_px) * math.tan(math.radians(fov_deg) / 2.0)
    pitch = math.radians(pitch_deg)
    return (math.sin(pitch) + v * math.cos(pitch) < 0.0)[:, None]


class Camera:
    """A 64×64 grayscale front camera from the driver's position, and its segmentation mask.

    Rendered with pybullet's TinyRenderer from explicit view and projection matrices. The ego car
    has no visual shape, so it never appears in its own camera.
    """

    def __init__(self, world: TrackWorld, config: CameraConfig = CameraConfig()) -> None:
        self.world = world
        self.config = config
        c = config
        self.projection = world.client.computeProjectionMatrixFOV(c.fov_deg, c.width_px / c.height_px,
                                                                  c.near_m, c.far_m)
        self._tilt_c = math.cos(math.radians(c.pitch_deg))
        self._tilt_s = math.sin(math.radians(c.pitch_deg))
        self.ground_rows = ground_rows(c.height_px, c.fov_deg, c.pitch_deg)
        self.grass_gray = int(cv2.cvtColor(np.array([[GRASS_RGB]], dtype=np.uint8), cv2.COLOR_RGB2GRAY)[0, 0])

    def view_matrix(self, x: float, y: float, yaw: float, surface: RoadSurface | None = None):
        """The camera's view from the car; on a track with heights it sits on the road's plane
        under the car (``surface``), pitched and rolled with it."""
        c = self.config
        if surface is not None:
            eye, forward, up = self._pose_on(x, y, yaw, surface)
            target = tuple(e + f for e, f in zip(eye, forward))
            return self.world.client.computeViewMatrix(eye, target, up)
        fx, fy = math.cos(yaw), math.sin(yaw)
        eye = (x + c.forward_m * fx, y + c.forward_m * fy, c.height_m)
        target = (eye[0] + fx * self._tilt_c, eye[1] + fy * self._tilt_c, eye[2] + self._tilt_s)
        return self.world.client.computeViewMatrix(eye, target, (0.0, 0.0, 1.0))

    def _pose_on(self, x: float, y: float, yaw: float, surface: RoadSurface):
        """Eye, view direction and up vector of the camera on the road's plane (world frame)."""
        c = self.config
        forward, _, up = surface.frame(yaw)
        eye = tuple(p + c.forward_m * f + c.height_m * u for p, f, u in zip((x, y, surface.z_m), forward, up))
        view = tuple(self._tilt_c * f + self._tilt_s * u for f, u in zip(forward, up))
        view_up = tuple(self._tilt_c * u - self._tilt_s * f for f, u in zip(forward, up))
        return eye, view, view_up

    def _ground_on(self, x: float, y: float, yaw: float, surface: RoadSurface) -> np.ndarray:
        """(H, W) bool: the pixels whose view rays point below the horizon, the camera pitched and
        rolled with the road."""
        c = self.config
        _, view, view_up = self._pose_on(x, y, yaw, surface)
        right = (view[1] * view_up[2] - view[2] * view_up[1], view[2] * view_up[0] - view[0] * view_up[2],
                 view[0] * view_up[1] - view[1] * view_up[0])
        half = math.tan(math.radians(c.fov_deg) / 2.0)
        v = (1.0 - 2.0 * (np.arange(c.height_px) + 0.5) / c.height_px) * half
        u = (2.0 * (np.arange(c.width_px) + 0.5) / c.width_px - 1.0) * half
        return view[2] + v[:, None] * view_up[2] + u[None, :] * right[2] < 0.0

    def capture(self, x: float, y: float, yaw: float,
                surface: RoadSurface | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Grayscale frame (H, W) uint8 and surface mask (H, W) uint8 (:class:`~racing.sim.world.Surface`);
        ``surface`` as for :meth:`view_matrix`."""
        c = self.config
        self.world.show_chunks_near(x, y, math.cos(yaw), math.sin(yaw), c.view_distance_m)
        _, _, rgba, _, seg = self.world.client.getCameraImage(
            c.width_px, c.height_px, self.view_matrix(x, y, yaw, surface), self.projection,
            renderer=pybullet.ER_TINY_RENDERER, shadow=0,
        )
        rgba = np.asarray(rgba, dtype=np.uint8).reshape(c.height_px, c.width_px, 4)
        gray = cv2.cvtColor(rgba, cv2.COLOR_RGBA2GRAY)
        mask = self.world.surfaces(np.asarray(seg).reshape(c.height_px, c.width_px))
        rows = self.ground_rows if surface is None else self._ground_on(x, y, yaw, surface)
        ground = rows & (mask == Surface.SKY)
        gray[ground] = self.grass_gray
        mask[ground] = Surface.GRASS
        return gray, mask
