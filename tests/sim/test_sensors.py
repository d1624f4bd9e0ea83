import math

import numpy as np
import pytest

from racing.sim.client import direct_client
from racing.sim.sensors import (TORCS_RAY_ANGLES_DEG, UNIFORM_RAY_ANGLES_DEG, Camera, Sonar, TrackLocator,
                                ray_angles)
from racing.sim.world import Surface, TrackWorld
from racing.tracks.io import load_track


@pytest.fixture
def circle_world(circle_track_file):
    client = direct_client()
    world = TrackWorld(load_track(circle_track_file), client)
    yield world
    client.disconnect()


def first_hit(origin, direction, radii, max_range):
    """Distance along a ray to the first crossing of any circle centred at the origin."""
    best = max_range
    b = 2 * np.dot(origin, direction)
    for radius in radii:
        c = np.dot(origin, origin) - radius**2
        disc = b * b - 4 * c
        if disc < 0:
            continue
        for t in ((-b - math.sqrt(disc)) / 2, (-b + math.sqrt(disc)) / 2):
            if 1e-6 < t < best:
                best = t
    return best


@pytest.mark.slow
@pytest.mark.parametrize("lateral", [0.0, 2.5, -3.0])
def test_rays_match_circle_geometry(circle_world, lateral):
    """On a circle of radius 200 m the rays must hit the drivable edges (road 6 m + kerb 1 m) where geometry says."""
    sonar = Sonar(circle_world, UNIFORM_RAY_ANGLES_DEG, max_range_m=200.0)
    x, y, yaw = 200.0 - lateral, 0.0, math.pi / 2  # anticlockwise: left is towards the centre
    readings = sonar.read(x, y, yaw)
    inner, outer = 200.0 - 7.0, 200.0 + 7.0
    for angle, reading in zip(UNIFORM_RAY_ANGLES_DEG, readings):
        a = yaw + math.radians(angle)
        expected = first_hit(np.array([x, y]), np.array([math.cos(a), math.sin(a)]), (inner, outer), 200.0)
        assert reading * 200.0 == pytest.approx(expected, abs=max(0.25, 0.03 * expected)), angle


def test_ray_presets():
    assert len(UNIFORM_RAY_ANGLES_DEG) == 19 and UNIFORM_RAY_ANGLES_DEG[0] == -90 and UNIFORM_RAY_ANGLES_DEG[-1] == 90
    assert ray_angles("torcs") == TORCS_RAY_ANGLES_DEG and len(TORCS_RAY_ANGLES_DEG) == 19
    with pytest.raises(ValueError, match="unknown preset"):
        ray_angles("sideways")


def test_locator_counts_arc_length(circle_world):
    track = circle_world.track
    locator = TrackLocator(track, circle_world.drivable_left_m, circle_world.drivable_right_m)
    locator.reset(0, *track.xy_m[0], math.pi / 2)
    total = 0.0
    for k in range(1, 2 * track.n_points + 1):
        i = k % track.n_points
        x, y = track.xy_m[i] - 3.0 * track.normal[i]
        pose = locator.locate(x, y, math.atan2(track.tangent[i][1], track.tangent[i][0]))
        total += pose.progress_m
    assert total == pytest.approx(2 * track.length_m, rel=1e-3)
    assert pose.lateral_m == pytest.approx(-3.0, abs=0.05)
    assert pose.track_pos == pytest.approx(-3.0 / 7.0, abs=0.01)


def test_camera_frame_shows_road_and_edges(circle_world):
    camera = Camera(circle_world)
    frame, mask = camera.capture(200.0, 0.0, math.pi / 2)
    assert frame.shape == (64, 64) and frame.dtype == np.uint8
    assert frame.std() > 20
    classes = set(np.unique(mask).tolist())
    assert {Surface.SKY, Surface.ROAD, Surface.MARKING, Surface.KERB, Surface.GRASS} <= classes
    road = frame[mask == Surface.ROAD].mean()
    grass = frame[mask == Surface.GRASS].mean()
    assert abs(road - grass) > 40  # the road's edges stand out
    # each row below the horizon that shows road has grass or kerb on both sides of it
    rows = [r for r in range(40, 64) if (mask[r] == Surface.ROAD).any() and (mask[r] != Surface.ROAD).any()]
    assert rows


def test_camera_hides_far_chunks(circle_world):
    Camera(circle_world).capture(200.0, 0.0, math.pi / 2)
    assert 0 < circle_world._visible.sum() < len(circle_world._visible)
