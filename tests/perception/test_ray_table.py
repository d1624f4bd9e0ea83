"""The Oracle's rays as a precomputed pixel table: the hard cast against the rays the cv2 lookup
gave, and the soft (differentiable) cast against the hard one.

``oracle_frames.npz``: 20 stacked frames and true masks the shipped pixel pipeline saw driving
Meadow and Harbour, and the hard cast of each at commit 3d2e994 (the cv2.remap lookup, before
the table), on the shipped segmenter's maps and on the true segmentation's.
"""

from pathlib import Path

import numpy as np
import pytest
import torch

from racing.coupling.oracle_driver import TRUTH_CONFIG
from racing.shipped import MODELS_DIR, SEGMENTER
from racing.perception.oracle.ipm import RayCaster, bilinear_taps, pixel_to_ground
from racing.perception.oracle.rays import OracleConfig, score_maps, truth_maps
from racing.perception.oracle.runtime import with_drivability
from racing.perception.oracle.scores import gaussian_kernel, smooth
from racing.perception.segmentation.model import load_segmenter
from racing.perception.segmentation.runtime import GraphRuntime, segnet_graph
from racing.sim.sensors import UNIFORM_RAY_ANGLES_DEG, CameraConfig

CAMERA = CameraConfig()
STORED = np.load(Path(__file__).parent / "oracle_frames.npz", allow_pickle=False)
STORED_SEGMENTER = MODELS_DIR / "segmenter-ce" / "perception.safetensors"  # the segmenter the stored rays were cast on


def stored_caster(**kwargs) -> RayCaster:
    return RayCaster(CAMERA, STORED["angles_deg"], 200.0, OracleConfig().rays, **kwargs)


def assert_same_cast(cast, source: str, atol_m: float) -> None:
    assert (cast.clear == STORED[f"{source}_clear"]).all() and (cast.open == STORED[f"{source}_open"]).all()
    hit = ~cast.clear & ~cast.open
    assert hit.sum() > 200  # the stored frames meet edges on most in-view rays
    np.testing.assert_allclose(cast.range_m[hit], STORED[f"{source}_range_m"][hit], rtol=0, atol=atol_m)


def test_the_table_casts_the_rays_the_cv2_lookup_cast_on_the_true_segmentation():
    assert_same_cast(stored_caster().cast(truth_maps(STORED["masks"], TRUTH_CONFIG)), "truth", atol_m=1e-4)


def test_the_fused_graph_and_the_table_cast_the_rays_the_torch_path_cast():
    """Frames through the ONNX Runtime graph (segmenter, reduce and smoothing) and the table:
    the rays the shipped driver read before, to float rounding (the probabilities agree to
    about 1e-6, so no pixel crosses the cut on these frames)."""
    graph = with_drivability(segnet_graph(load_segmenter(STORED_SEGMENTER)[0]), OracleConfig())
    maps = GraphRuntime(graph)(STORED["frames"])
    assert_same_cast(stored_caster().cast(maps), "segmenter", atol_m=1e-3)


def test_taps_read_the_raster_bilinearly_and_through_the_smoothing():
    rng = np.random.default_rng(0)
    raster = rng.random((8, 8))
    row, col = rng.uniform(0, 6.99, (2, 5, 3))
    inside = np.ones(row.shape, bool)
    inside[0, 0] = False
    taps, weights = bilinear_taps(row, col, inside, raster.shape)
    r0, c0 = np.floor(row).astype(int), np.floor(col).astype(int)
    fr, fc = row - r0, col - c0
    expected = ((1 - fr) * (1 - fc) * raster[r0, c0] + (1 - fr) * fc * raster[r0, c0 + 1]
                + fr * (1 - fc) * raster[r0 + 1, c0] + fr * fc * raster[r0 + 1, c0 + 1])
    read = (raster.ravel()[taps] * weights).sum(-1)
    np.testing.assert_allclose(read[inside], expected[inside], rtol=1e-6)
    assert read[0, 0] == 0.0
    kernel = gaussian_kernel(5, 1.0).numpy()
    taps, weights = bilinear_taps(row, col, inside, raster.shape, kernel)
    smoothed = smooth(torch.from_numpy(raster)[None], torch.from_numpy(kernel).double(), padding="replicate")[0]
    plain_taps, plain_weights = bilinear_taps(row, col, inside, raster.shape)
    np.testing.assert_allclose((raster.ravel()[taps] * weights).sum(-1),
                               (smoothed.numpy().ravel()[plain_taps] * plain_weights).sum(-1), atol=1e-6)


def straight_road(half_width_m: float) -> np.ndarray:
    """A sharp 0/1 map drawn from the projection itself: drivable where |left| < half width."""
    rows, cols = np.mgrid[0:64, 0:64]
    _, left, ground = pixel_to_ground(CAMERA, rows, cols)
    return (ground & (np.abs(left) < half_width_m)).astype(np.float32)


def sample_step_m(caster: RayCaster, ray: int, range_m: float) -> float:
    """The longer of the two sample steps around a reading along a ray; the step past the last
    sample in view is the rest of the sonar's range (where a ray reads clear)."""
    d = np.append(caster.distance_m[ray][caster.known[ray]], caster.max_range_m)
    k = int(np.clip(np.searchsorted(d, range_m), 1, len(d) - 1))
    return float(max(d[k] - d[k - 1], d[min(k + 1, len(d) - 1)] - d[k]))


@pytest.mark.parametrize("half_width_m", [3.0, 5.0, 9.0])
def test_the_soft_cast_is_the_hard_cast_on_a_sharp_map_to_a_sample_step(half_width_m):
    caster = RayCaster(CAMERA, UNIFORM_RAY_ANGLES_DEG)
    road = straight_road(half_width_m)[None]
    hard = caster.cast(road)
    hard_m = np.where(hard.clear, caster.max_range_m, hard.range_m)[0]
    soft_m = caster.soft_cast(torch.from_numpy(road))[0].numpy()
    measured = ~hard.open[0]
    assert measured.sum() >= 9
    for ray in np.flatnonzero(measured):
        assert abs(soft_m[ray] - hard_m[ray]) <= sample_step_m(caster, ray, hard_m[ray]), ray


@pytest.mark.parametrize("config", [TRUTH_CONFIG, OracleConfig()], ids=["unsmoothed", "smoothed"])
def test_the_soft_cast_is_within_a_metre_of_the_hard_cast_on_the_true_segmentation(config):
    """Issue 44's goal on the stored frames: the median gap over the in-view rays the hard cast
    measures (kerbs score 0.7 and must not end a soft ray early), and no ray apart by more
    than half the range."""
    hard = stored_caster().cast(truth_maps(STORED["masks"], config))
    hard_m = np.where(hard.clear, 200.0, hard.range_m)
    soft = stored_caster(kernel=config.kernel()).soft_cast(truth_maps(STORED["masks"], TRUTH_CONFIG))
    gap = np.abs(soft.numpy() - hard_m)[~hard.open]
    assert np.median(gap) <= 1.0
    assert gap.max() < 100.0


def test_the_soft_cast_folds_the_smoothing_in():
    kernel = OracleConfig().kernel()
    folded = stored_caster(kernel=kernel)
    maps = torch.rand(2, 64, 64, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    expected = stored_caster().soft_cast(smooth(maps, kernel.double(), padding="replicate"))
    torch.testing.assert_close(folded.soft_cast(maps), expected, rtol=1e-9, atol=1e-9)


def test_the_soft_cast_reads_the_expected_first_crossing_by_hand():
    """A map that is v everywhere: every pixel is cut to c = σ((v - cut)/τ), every sample reads c
    and is drivable with chance q = σ((c - cut)/τ), so a ray reads Σ_k q^k (1 - q) d_k, plus
    q^n times the range if it is clear, else its last sample's distance."""
    caster = RayCaster(CAMERA, UNIFORM_RAY_ANGLES_DEG)
    cut, tau = caster.config.cut, caster.config.soft_temperature
    sigmoid = lambda x: 1.0 / (1.0 + np.exp(-x))  # noqa: E731
    q = sigmoid((sigmoid((0.55 - cut) / tau) - cut) / tau)
    soft = caster.soft_cast(torch.full((1, 64, 64), 0.55, dtype=torch.float64))[0].numpy()
    for ray in np.flatnonzero(caster.in_view):
        d = caster.distance_m[ray][caster.known[ray]].astype(np.float64)
        expected = (q ** np.arange(len(d)) * (1 - q) * d).sum()
        expected += q ** len(d) * (caster.max_range_m if np.isfinite(caster.reach_m[ray]) else d[-1])
        assert soft[ray] == pytest.approx(expected, rel=1e-9), ray
    assert 0.2 < q ** caster.known.sum(-1).max() < 0.99  # the test spans both terms


def test_the_soft_cast_gradient_matches_finite_differences():
    """In float64, on a soft straight road; the gradient is checked in a band of rows that the
    rays cross (every pixel at once would take thousands of casts)."""
    caster = RayCaster(CAMERA, UNIFORM_RAY_ANGLES_DEG, kernel=OracleConfig().kernel())
    generator = torch.Generator().manual_seed(0)
    maps = 0.1 + 0.8 * torch.from_numpy(straight_road(5.0)[None]).double()
    maps = maps + 0.05 * torch.rand(maps.shape, dtype=torch.float64, generator=generator)
    band = maps[:, 40:42, 20:44].clone().requires_grad_(True)

    def soft_cast(band: torch.Tensor) -> torch.Tensor:
        return caster.soft_cast(torch.cat([maps[:, :40], torch.cat([maps[:, 40:42, :20], band, maps[:, 40:42, 44:]], 2),
                                           maps[:, 42:]], 1))

    assert torch.autograd.gradcheck(soft_cast, (band,), eps=1e-6, atol=1e-5, rtol=1e-4)
    soft_cast(band).sum().backward()
    assert band.grad.abs().sum() > 0


def test_casts_refuse_maps_of_another_shape():
    caster = RayCaster(CAMERA, UNIFORM_RAY_ANGLES_DEG)
    with pytest.raises(ValueError, match="score maps must be"):
        caster.cast(np.ones((1, 32, 32), np.float32))
    with pytest.raises(ValueError, match="score maps must be"):
        caster.soft_cast(torch.ones(32, 32))


def test_the_runtime_graph_gives_the_torch_maps():
    """Segmenter probabilities and drivability maps from the ONNX Runtime graph against eager
    torch, in both reduce modes, smoothed or not."""
    model = load_segmenter(SEGMENTER)[0]
    frames = STORED["frames"][:6]
    with torch.no_grad():
        probabilities = torch.softmax(model(torch.from_numpy(frames)).logits, 1)
    graph = segnet_graph(model)
    np.testing.assert_allclose(GraphRuntime(graph)(frames), probabilities.numpy(), atol=1e-5)
    for config in (OracleConfig(), OracleConfig(mode="weighted"), OracleConfig(smoothing_sigma_px=0.0, t=0.8)):
        np.testing.assert_allclose(GraphRuntime(with_drivability(graph, config))(frames),
                                   score_maps(probabilities, config).numpy(), atol=1e-5)
