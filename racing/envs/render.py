"""``render_mode="rgb_array"``: a chase view with the car, the track, the sonar rays and the camera inset."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pybullet

from racing.sim.car import CarParams
from racing.sim.sensors import GRASS_RGB, RoadSurface, Sonar, ground_rows
from racing.sim.world import TrackWorld

WIDTH_PX = 480
HEIGHT_PX = 320
FOV_DEG = 60.0
CHASE_BEHIND_M = 14.0
CHASE_HEIGHT_M = 7.0
PITCH_DEG = -22.0
VIEW_M = 300.0
CAR_RGBA = (0.95, 0.75, 0.05, 1.0)
SKY_RGB = (150, 190, 235)


class ChaseRenderer:
    """Renders from behind and above the car with TinyRenderer, then draws the rays on top.

    It must not change what the sensors measure (a video would show another drive): its car body
    collides with nothing and is transparent outside its own frame (TinyRenderer skips bodies of
    zero alpha, in the segmentation too), and the camera sets the chunks it shows itself before
    every frame.
    """

    def __init__(self, world: TrackWorld, car: CarParams, sonar: Sonar) -> None:
        self.world = world
        self.sonar = sonar
        client = world.client
        half = (0.5 * car.length_m, 0.5 * car.width_m, 0.6)
        shape = client.createVisualShape(pybullet.GEOM_BOX, halfExtents=half, rgbaColor=(*CAR_RGBA[:3], 0.0))
        self.car_body = client.createMultiBody(baseMass=0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=shape,
                                               basePosition=(0.0, 0.0, -50.0))
        client.setCollisionFilterGroupMask(self.car_body, -1, 0, 0)
        self.projection = client.computeProjectionMatrixFOV(FOV_DEG, WIDTH_PX / HEIGHT_PX, 0.5, 600.0)
        self._ground = ground_rows(HEIGHT_PX, FOV_DEG, PITCH_DEG)[:, 0]

    def render(self, x: float, y: float, yaw: float, rays: list[float], camera_frame: np.ndarray | None,
               surface: RoadSurface | None = None) -> np.ndarray:
        """The chase view; on a track with heights ``surface`` is the road under the car, which
        the car's body sits and tilts on and the view follows in height (it stays level)."""
        client = self.world.client
        fx, fy = math.cos(yaw), math.sin(yaw)
        ground_z = 0.0 if surface is None else surface.z_m
        eye = (x - CHASE_BEHIND_M * fx, y - CHASE_BEHIND_M * fy, CHASE_HEIGHT_M + ground_z)
        pitch = math.radians(PITCH_DEG)
        target = (eye[0] + fx * math.cos(pitch), eye[1] + fy * math.cos(pitch), eye[2] + math.sin(pitch))
        view = client.computeViewMatrix(eye, target, (0.0, 0.0, 1.0))
        self.world.show_chunks_near(eye[0], eye[1], fx, fy, VIEW_M)
        if surface is None:
            client.resetBasePositionAndOrientation(self.car_body, (x, y, 0.6),
                                                   pybullet.getQuaternionFromEuler((0, 0, yaw)))
        else:
            forward, left, up = surface.frame(yaw)
            tilt = (math.atan2(left[2], math.hypot(left[0], left[1])), -math.asin(forward[2]), yaw)
            centre = (x + 0.6 * up[0], y + 0.6 * up[1], ground_z + 0.6 * up[2])
            client.resetBasePositionAndOrientation(self.car_body, centre, pybullet.getQuaternionFromEuler(tilt))
        client.changeVisualShape(self.car_body, -1, rgbaColor=CAR_RGBA)
        _, _, rgba, _, seg = client.getCameraImage(WIDTH_PX, HEIGHT_PX, view, self.projection,
                                                   renderer=pybullet.ER_TINY_RENDERER, shadow=0)
        client.changeVisualShape(self.car_body, -1, rgbaColor=(*CAR_RGBA[:3], 0.0))
        image = np.ascontiguousarray(np.asarray(rgba, dtype=np.uint8).reshape(HEIGHT_PX, WIDTH_PX, 4)[..., :3])
        seg = np.asarray(seg).reshape(HEIGHT_PX, WIDTH_PX)
        empty = seg < 0
        image[self._ground[:, None] & empty] = GRASS_RGB
        image[~self._ground[:, None] & empty] = SKY_RGB
        self._draw_rays(image, view, x, y, yaw, rays, surface)
        if camera_frame is not None:
            inset = cv2.resize(camera_frame, (128, 128), interpolation=cv2.INTER_NEAREST)
            image[8:136, WIDTH_PX - 136:WIDTH_PX - 8] = inset[..., None]
            cv2.rectangle(image, (WIDTH_PX - 137, 7), (WIDTH_PX - 8, 136), (255, 255, 255), 1)
        return image

    def _draw_rays(self, image: np.ndarray, view, x: float, y: float, yaw: float, rays: list[float],
                   surface: RoadSurface | None) -> None:
        if not rays:
            return
        view_m = np.asarray(view).reshape(4, 4).T
        proj_m = np.asarray(self.projection).reshape(4, 4).T
        reach = self.sonar.max_range_m
        z = self.sonar.height_m + (0.0 if surface is None else surface.z_m)
        points = [(x, y, z)]
        for angle, reading in zip(self.sonar.angles_deg, rays):
            a = yaw + math.radians(angle)
            d = reach * float(reading)
            u, v = math.cos(a), math.sin(a)
            if surface is None:
                points.append((x + d * u, y + d * v, z))
            else:  # along the road's plane, as the rays were cast
                rise = surface.gradient_x * u + surface.gradient_y * v
                run = d / math.sqrt(1.0 + rise * rise)
                points.append((x + run * u, y + run * v, z + run * rise))
        homo = np.column_stack([np.array(points), np.ones(len(points))])
        clip = (proj_m @ view_m @ homo.T).T
        ok = clip[:, 3] > 1e-6
        ndc = clip[:, :2] / np.where(ok, clip[:, 3], 1.0)[:, None]
        px = np.column_stack([(ndc[:, 0] + 1) * 0.5 * WIDTH_PX, (1 - ndc[:, 1]) * 0.5 * HEIGHT_PX]).astype(int)
        if not ok[0]:
            return
        for k in range(1, len(points)):
            if ok[k]:
                colour = (255, 60, 60) if rays[k - 1] < 0.1 else (60, 200, 255)
                cv2.line(image, tuple(px[0]), tuple(px[k]), colour, 1, cv2.LINE_AA)
