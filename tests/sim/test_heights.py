"""The world in three dimensions: surfaces, rays, camera, car and locator on tracks with heights."""

import hashlib
import math

import numpy as np
import pytest

from racing.envs.scripted import centre_line_action
from racing.envs.track_env import TrackEnv
from racing.sim.car import GRAVITY_MPS2, Car, CarParams
from racing.sim.client import direct_client
from racing.sim.sensors import UNIFORM_RAY_ANGLES_DEG, Camera, Sonar, TrackLocator
from racing.sim.world import TrackWorld
from racing.tracks.catalog import TRACKS_DIR
from racing.tracks.io import load_track
from tests.conftest import circle_track_dict

WHEEL_2 = TRACKS_DIR / "torcs" / "source" / "wheel-2.xml"


def rollout_digest(track: str, observation: str, steps: int = 120) -> str:
    """A digest of a scripted drive's observations, rewards, poses, masks and chase frames."""
    env = TrackEnv(track=track, observation=observation, render_mode="rgb_array" if observation == "both" else None)
    digest = hashlib.sha256()
    obs, info = env.reset(seed=3)
    for k in range(steps):
        obs, reward, terminated, truncated, info = env.step(centre_line_action(info))
        for part in (obs.values() if isinstance(obs, dict) else [obs]):
            digest.update(np.ascontiguousarray(part).tobytes())
        digest.update(np.array([reward, info["distance_m"], info["lateral_m"], info["vx_mps"],
                                info["vy_mps"]]).tobytes())
        if info.get("segmentation") is not None:
            digest.update(info["segmentation"].tobytes())
        if observation == "both" and k % 40 == 0:
            digest.update(env.render().tobytes())
        if terminated or truncated:
            break
    env.close()
    return digest.hexdigest()[:16]


@pytest.mark.parametrize("track, observation, recorded", [
    ("meadow", "sonar", "ff36d6206e9494b4"),
    ("harbour", "both", "53a951b95fb29f48"),
])
def test_a_flat_track_drives_bit_for_bit_as_before_tracks_had_heights(track, observation, recorded):
    # recorded at commit 3d2e994, before heights: sonar, camera, masks, car and chase view unchanged
    assert rollout_digest(track, observation) == recorded


def lifted_circle(write_track, lift_m=0.0, bank_deg=0.0):
    data = circle_track_dict()
    data.update(version=2, z_m=[lift_m] * len(data["centerline_m"]), bank_deg=bank_deg)
    return load_track(write_track(data, "lifted.json"))


def world_of(track, visuals=False):
    client = direct_client()
    return TrackWorld(track, client, visuals=visuals), client


def test_the_rays_sit_on_a_raised_road(write_track, circle_track_file):
    flat, flat_client = world_of(load_track(circle_track_file))
    raised, raised_client = world_of(lifted_circle(write_track, lift_m=60.0))
    locator = TrackLocator.on(raised)
    locator.reset(0, 200.0, 0.0, math.pi / 2)
    surface = locator.surface()
    assert surface.z_m == pytest.approx(60.0) and (surface.gradient_x, surface.gradient_y) == (0.0, 0.0)
    expected = Sonar(flat, UNIFORM_RAY_ANGLES_DEG).read(200.0, 0.0, math.pi / 2)
    assert Sonar(raised, UNIFORM_RAY_ANGLES_DEG).read(200.0, 0.0, math.pi / 2, surface) == pytest.approx(expected,
                                                                                                       abs=1e-4)
    # a sensor that ignored the heights would pass 59 m under the walls and read nothing
    assert Sonar(raised, UNIFORM_RAY_ANGLES_DEG).read(200.0, 0.0, math.pi / 2) == [1.0] * 19
    flat_client.disconnect()
    raised_client.disconnect()


def test_the_rays_are_cast_in_the_banked_plane(write_track, circle_track_file):
    flat, flat_client = world_of(load_track(circle_track_file))
    banked, banked_client = world_of(lifted_circle(write_track, bank_deg=20.0))
    locator = TrackLocator.on(banked)
    locator.reset(0, 200.0, 0.0, math.pi / 2)
    surface = locator.surface()
    assert math.hypot(surface.gradient_x, surface.gradient_y) == pytest.approx(math.tan(math.radians(20.0)), rel=1e-3)
    assert surface.gradient_x < 0.0  # the left edge, towards the centre of the circle, is higher
    level = Sonar(flat, UNIFORM_RAY_ANGLES_DEG).read(200.0, 0.0, math.pi / 2)
    tilted = Sonar(banked, UNIFORM_RAY_ANGLES_DEG).read(200.0, 0.0, math.pi / 2, surface)
    for side in (0, -1):  # straight across the road: the same walls, the plane's slope longer
        assert tilted[side] == pytest.approx(level[side] / math.cos(math.radians(20.0)), rel=2e-3)
    # straight ahead, level in the plane: 53 m on, where the outer wall is met, the banked road
    # has risen 2.6 m above the plane, and the ray still meets the wall the road would
    assert tilted[9] == pytest.approx(level[9], rel=2e-3) and level[9] * 200.0 == pytest.approx(53.4, abs=0.5)
    flat_client.disconnect()
    banked_client.disconnect()


def test_the_camera_sees_a_raised_road_as_it_sees_it_on_the_ground(write_track, circle_track_file):
    flat, flat_client = world_of(load_track(circle_track_file), visuals=True)
    raised, raised_client = world_of(lifted_circle(write_track, lift_m=60.0), visuals=True)
    locator = TrackLocator.on(raised)
    locator.reset(0, 200.0, 0.0, math.pi / 2)
    gray, mask = Camera(flat).capture(200.0, 0.0, math.pi / 2)
    gray_raised, mask_raised = Camera(raised).capture(200.0, 0.0, math.pi / 2, locator.surface())
    assert np.mean(mask == mask_raised) > 0.98
    assert np.mean(np.abs(gray.astype(int) - gray_raised.astype(int)) <= 2) > 0.98
    flat_client.disconnect()
    raised_client.disconnect()


def test_a_grade_pulls_the_car_back_and_banking_pulls_it_down_the_slope():
    level, uphill, banked = (Car(CarParams(), physics_hz=100) for _ in range(3))
    for car in (level, uphill, banked):
        car.reset(0.0, 0.0, 0.0, speed=20.0)
    for _ in range(20):  # one second, coasting
        level.advance(0.0, 0.0, 0.0, 5)
        uphill.advance(0.0, 0.0, 0.0, 5, gradient=(0.1, 0.0))
        banked.advance(0.0, 0.0, 0.0, 5, gradient=(0.0, 0.1))  # the left side higher
    assert level.state.vx - uphill.state.vx == pytest.approx(GRAVITY_MPS2 * 0.1 / math.sqrt(1.01), rel=0.02)
    assert banked.state.vy < -0.05 and banked.state.y < -0.1 and level.state.y == 0.0


def test_the_locator_keeps_to_the_pass_it_came_along_over_the_bridge():
    track = load_track(WHEEL_2)
    world, client = world_of(track)
    lower, upper = sorted((1191, 2474), key=lambda i: track.z_m[i])  # the two passes at the crossing
    for start in (lower, upper):
        locator = TrackLocator.on(world)
        locator.reset(start - 20, *track.xy_m[start - 20], 0.0)
        for k in range(start - 19, start + 20):  # drive along the pass through the crossing
            locator.locate(*track.xy_m[k], 0.0)
            assert locator.index in (k - 1, k)  # a point is the end of one segment and the start of the next
        assert locator.surface().z_m == pytest.approx(track.z_m[start + 19], abs=0.05)
    assert track.z_m[upper] - track.z_m[lower] > 9.0
    client.disconnect()


def test_the_world_s_barriers_do_not_close_in_at_the_bridge():
    world, client = world_of(load_track(WHEEL_2))
    for crossing in (1191, 2474):
        assert world.barrier_left_m[crossing] > world.drivable_left_m[crossing] + 5.0
    client.disconnect()
