"""Inverse perspective mapping against pybullet's camera, and rays cast on drivability maps."""

import json
import math

import numpy as np
import pytest

from racing.perception.oracle.ipm import (Cast, GroundMemory, RayCaster, first_crossing, ground_to_pixel, pixel_to_ground)
from racing.coupling.oracle_driver import TRUTH_CONFIG
from racing.perception.oracle.rays import OracleConfig, parallel_edges, score_maps, truth_maps
from racing.perception.oracle.scores import one_hot
from racing.sim.client import direct_client
from racing.sim.sensors import UNIFORM_RAY_ANGLES_DEG, Camera, CameraConfig, Sonar
from racing.sim.world import Surface, TrackWorld
from racing.tracks.io import load_track
from tests.conftest import circle_track_dict

CAMERA = CameraConfig()
ANGLES = np.asarray(UNIFORM_RAY_ANGLES_DEG)


@pytest.fixture(scope="module")
def circle_world(tmp_path_factory):
    path = tmp_path_factory.mktemp("circle") / "circle.json"
    path.write_text(json.dumps(circle_track_dict()))  # radius 200 m, drivable ±7 m (6 m road, 1 m kerb)
    client = direct_client()
    world = TrackWorld(load_track(path), client)
    yield world
    client.disconnect()


def to_car(x, y, yaw, wx, wy):
    c, s = math.cos(yaw), math.sin(yaw)
    return c * (wx - x) + s * (wy - y), -s * (wx - x) + c * (wy - y)


def test_ground_points_project_where_pybullets_matrices_put_them(circle_world):
    camera = Camera(circle_world)
    x, y, yaw = 198.0, 3.0, math.pi / 2 + 0.1
    view = np.array(camera.view_matrix(x, y, yaw)).reshape(4, 4).T
    projection = np.array(camera.projection).reshape(4, 4).T
    for fwd, left in ((3.0, 1.0), (10.0, -3.0), (30.0, 4.0), (60.0, -10.0)):
        wx = x + fwd * math.cos(yaw) - left * math.sin(yaw)
        wy = y + fwd * math.sin(yaw) + left * math.cos(yaw)
        clip = projection @ view @ np.array([wx, wy, 0.0, 1.0])
        ndc = clip[:2] / clip[3]
        row, col, depth = ground_to_pixel(CAMERA, fwd, left)
        # the documented sampling: pixel [i, j] shows viewport x = j, y = H - 1 - i
        assert col == pytest.approx((ndc[0] + 1) * 32, abs=1e-3)  # pybullet's matrices are float32
        assert row == pytest.approx(63 - (ndc[1] + 1) * 32, abs=1e-3)
        assert depth > 0
        back = pixel_to_ground(CAMERA, row, col)
        assert back[0] == pytest.approx(fwd) and back[1] == pytest.approx(left) and back[2]


def test_rendered_edges_fall_where_the_projection_puts_them(circle_world):
    """Along each image row, the mask turns drivable/not between pixels j-1 and j where the
    circle's geometry puts a drivable edge (±7 m) between those pixels' sample points, which are
    the cell corners (to 0.3 px, the renderer's rounding); with pixel centres as the sample
    points most edges miss. (Rows with more or fewer turns than geometric edges are skipped:
    the renderer leaves an odd grass pixel in a crack between the kerb and road meshes.)"""
    camera = Camera(circle_world)
    fine = np.arange(0.0, 63.0, 0.01)
    hits = {"corner": [], "centre": []}
    for x, yaw in ((200.0, math.pi / 2), (198.0, math.pi / 2 + 0.05), (203.5, math.pi / 2 - 0.08)):
        _, mask = camera.capture(x, 0.0, yaw)
        drivable = np.isin(mask, (Surface.ROAD, Surface.MARKING, Surface.KERB))
        for name, (dr, dc) in {"corner": (0.0, 0.0), "centre": (-0.5, 0.5)}.items():
            for i in range(26, 64):  # rows within about 22 m, where an edge spans about a pixel or less
                fwd, left, _ = pixel_to_ground(CAMERA, np.full_like(fine, i + dr), fine + dc)
                wx = x + fwd * math.cos(yaw) - left * math.sin(yaw)
                wy = fwd * math.sin(yaw) + left * math.cos(yaw)
                inside = np.abs(np.hypot(wx, wy) - 200.0) < 7.0
                edges = fine[1:][inside[1:] != inside[:-1]]
                turns = np.flatnonzero(drivable[i, 1:] != drivable[i, :-1]) + 1
                if len(turns) == len(edges):
                    hits[name] += [bool(np.any((edges >= j - 1.3) & (edges <= j + 0.3))) for j in turns]
    assert len(hits["corner"]) >= 30
    assert np.mean(hits["corner"]) == 1.0 and np.mean(hits["centre"]) < 0.5, {k: np.mean(v) for k, v in hits.items()}


def test_rays_cast_on_the_true_mask_match_the_sonar_on_a_circle(circle_world):
    camera, sonar = Camera(circle_world), Sonar(circle_world, UNIFORM_RAY_ANGLES_DEG)
    caster = RayCaster(CAMERA, UNIFORM_RAY_ANGLES_DEG)
    errors = []
    for x, yaw in ((202.0, math.pi / 2 - 0.05), (197.0, math.pi / 2 + 0.1), (204.0, math.pi / 2 + 0.1)):
        _, mask = camera.capture(x, 0.0, yaw)
        true = np.array(sonar.read(x, 0.0, yaw)) * 200.0
        cast = caster.cast(truth_maps(mask[None], TRUTH_CONFIG))
        hit = ~cast.open[0] & ~cast.clear[0] & (true < 25.0)
        assert hit.sum() >= 5
        errors.append(np.abs(cast.range_m[0] - true)[hit] / true[hit])
    errors = np.concatenate(errors)
    assert np.median(errors) < 0.03 and errors.max() < 0.2, errors


def test_which_rays_the_camera_can_see():
    caster = RayCaster(CAMERA, UNIFORM_RAY_ANGLES_DEG)
    assert caster.in_view.tolist() == [abs(a) <= 50 for a in ANGLES]
    road = np.ones((1, 64, 64), np.float32)  # drivable everywhere
    cast = caster.cast(road)
    assert cast.clear[0].tolist() == [abs(a) <= 30 for a in ANGLES]  # leave the view past the last ground row
    assert cast.open[0].tolist() == [abs(a) >= 40 for a in ANGLES]  # leave it by a side, or never enter it
    assert cast.range_m[0][caster.in_view & cast.clear[0]].min() > 90.0  # ground resolved to about 100 m


def test_a_straight_road_gives_the_geometric_rays():
    """A map drawn from the projection itself (drivable where |left| < 5 m): each in-view ray
    reads 5 / |sin angle| up to the image's resolution."""
    rows, cols = np.mgrid[0:64, 0:64]
    fwd, left, ground = pixel_to_ground(CAMERA, rows, cols)
    road = (ground & (np.abs(left) < 5.0)).astype(np.float32)[None]
    caster = RayCaster(CAMERA, UNIFORM_RAY_ANGLES_DEG)
    cast = caster.cast(road)
    for k, a in enumerate(ANGLES):
        if 20 <= abs(a) <= 40:
            assert cast.range_m[0, k] == pytest.approx(5.0 / abs(math.sin(math.radians(a))), rel=0.04), a


def test_first_crossing_by_hand():
    d = np.array([[0.0, 1.0, 2.0, 3.0, 4.0]] * 3)
    scores = np.array([[[1.0, 1.0, 0.8, 0.2, 0.0], [0.0, 0.0, 1.0, 1.0, 0.0], [1.0, 1.0, 1.0, 1.0, 1.0]]])
    known = np.array([[[True] * 5, [False, True, True, True, True], [True, True, True, False, False]]])
    cast = first_crossing(scores, known, d, reach_m=np.array([np.inf, np.inf, 2.0]))
    assert cast.range_m[0, 0] == pytest.approx(2.5)  # 0.8 at 2 m, 0.2 at 3 m: 0.5 midway
    assert cast.range_m[0, 1] == pytest.approx(1.0)  # starts below the cut: its first known sample
    assert cast.clear[0].tolist() == [False, False, True] and not cast.open[0].any()
    cast = first_crossing(scores, known, d, reach_m=np.array([np.inf, np.inf, 3.0]))
    assert cast.open[0].tolist() == [False, False, True] and cast.range_m[0, 2] == 2.0  # known to 2 m only


def test_parallel_edges_continue_the_widest_hit():
    angles = np.array([-90.0, -30.0, 0.0, 30.0, 60.0, 90.0])
    cast = Cast(range_m=np.array([[0.0, 8.0, 50.0, 12.0, 0.0, 0.0]], np.float32),
                clear=np.array([[False, False, True, False, False, False]]),
                open=np.array([[True, False, False, False, True, True]]))
    guess = parallel_edges(cast, angles, 200.0)[0]
    assert guess[0] == pytest.approx(4.0)  # the right edge 8 sin 30 = 4 m across
    assert guess[5] == pytest.approx(6.0) and guess[4] == pytest.approx(6.0 / math.sin(math.radians(60)))


def test_memory_carries_what_it_saw_by_the_cars_motion():
    memory = GroundMemory(CAMERA, UNIFORM_RAY_ANGLES_DEG)
    rows, cols = np.mgrid[0:64, 0:64]
    fwd, left, ground = pixel_to_ground(CAMERA, rows, cols)
    road = (ground & (left < 4.0) & (left > -6.0)).astype(np.float32)  # edges 4 m left, 6 m right
    side = [list(ANGLES).index(a) for a in (-90.0, 90.0)]
    memory.observe(road)
    assert memory.cast().open[0, side].all()  # the camera sees nothing level with the car
    for _ in range(30):  # 15 m straight ahead at 10 m/s, seeing the same straight road
        memory.carry(10.0, 0.0, 0.0, 0.05)
        memory.observe(road)
    cast = memory.cast()
    assert not cast.open[0, side].any()
    assert cast.range_m[0, side].tolist() == pytest.approx([6.0, 4.0], abs=0.25)


def test_memory_turns_with_the_car():
    memory = GroundMemory(CAMERA, UNIFORM_RAY_ANGLES_DEG)
    i, j = np.searchsorted(memory.forward_m, 10.0), np.searchsorted(memory.left_m, 0.0)
    memory.grid[i, j] = (1.0, 1.0)  # a mark 10 m straight ahead
    memory.carry(0.0, 0.0, math.pi / 2, 1.0)  # turn a quarter left on the spot
    i2, j2 = np.unravel_index(np.argmax(memory.grid[..., 1]), memory.grid.shape[:2])
    assert memory.forward_m[i2] == pytest.approx(0.0, abs=0.5) and memory.left_m[j2] == pytest.approx(-10.0, abs=0.5)
    memory.reset()
    memory.grid[i, j] = (1.0, 1.0)
    memory.carry(4.0, 0.0, 0.0, 1.0)  # 4 m forward: the mark is 6 m ahead
    i2, j2 = np.unravel_index(np.argmax(memory.grid[..., 1]), memory.grid.shape[:2])
    assert memory.forward_m[i2] == pytest.approx(6.0, abs=0.5) and memory.left_m[j2] == pytest.approx(0.0, abs=0.5)


@pytest.mark.parametrize("mode", ["threshold", "weighted"])
def test_truth_maps_are_the_reduced_one_hot(mode):
    masks = np.random.default_rng(0).integers(0, len(Surface), (2, 64, 64)).astype(np.uint8)
    for sigma in (0.0, 1.0):
        config = OracleConfig(mode=mode, smoothing_sigma_px=sigma, t=0.8)
        np.testing.assert_allclose(truth_maps(masks, config), score_maps(one_hot(masks), config), atol=1e-6)


