"""The Oracle's reduce, smoothing and drivable IoU on hand-made probability maps."""

from dataclasses import fields

import numpy as np
import pytest
import torch

from racing.configuration import ConfigError
from racing.perception.oracle.scores import (DrivabilityScores, drivable_iou, gaussian_kernel, one_hot, reduce,
                                      smooth)
from racing.sim.world import Surface

SKY, ROAD, MARKING, KERB, GRASS, BARRIER = (int(s) for s in (Surface.SKY, Surface.ROAD, Surface.MARKING,
                                                              Surface.KERB, Surface.GRASS, Surface.BARRIER))


def pixels(*distributions):
    """A (1, 6, 1, P) probability map, one pixel per {class: probability} dict."""
    p = torch.zeros(1, len(Surface), 1, len(distributions))
    for k, d in enumerate(distributions):
        for c, v in d.items():
            p[0, c, 0, k] = v
    return p


def test_scores_follow_the_surface_classes():
    assert [f.name for f in fields(DrivabilityScores)] == [s.name.lower() for s in sorted(Surface)]
    v = DrivabilityScores().vector()
    assert v[ROAD] == v[MARKING] == 1.0 and 0.5 < v[KERB] < 1.0
    assert v[GRASS] == v[BARRIER] == v[SKY] == 0.0


@pytest.mark.parametrize("bad", [dict(kerb=1.5), dict(road=-0.1), dict(grass=float("nan")), dict(road="1")])
def test_scores_are_checked(bad):
    with pytest.raises(ConfigError):
        DrivabilityScores(**bad)


def test_threshold_takes_the_winner_score_only_when_confident():
    p = pixels({ROAD: 0.8, GRASS: 0.2}, {KERB: 0.6, ROAD: 0.4}, {KERB: 0.9, GRASS: 0.1}, {GRASS: 0.95, ROAD: 0.05},
               {MARKING: 0.7, ROAD: 0.3})
    s = reduce(p, "threshold", t=0.7)[0, 0]
    assert s.tolist() == pytest.approx([1.0, 0.0, 0.7, 0.0, 1.0])  # the 0.7 marking passes: >= t
    s = reduce(p, "threshold", t=0.55)[0, 0]
    assert s.tolist() == pytest.approx([1.0, 0.7, 0.7, 0.0, 1.0])


def test_weighted_is_the_expected_score():
    p = pixels({ROAD: 0.5, KERB: 0.5}, {ROAD: 0.6, GRASS: 0.4}, {SKY: 1.0}, {MARKING: 0.2, KERB: 0.2, BARRIER: 0.6})
    s = reduce(p, "weighted")[0, 0]
    assert s.tolist() == pytest.approx([0.85, 0.6, 0.0, 0.2 + 0.14])
    custom = DrivabilityScores(kerb=0.2, grass=0.5)
    assert reduce(p, "weighted", scores=custom)[0, 0].tolist() == pytest.approx([0.6, 0.8, 0.0, 0.24])


def test_reduce_is_batched_and_takes_numpy():
    a = pixels({ROAD: 1.0}, {GRASS: 1.0})
    b = pixels({KERB: 1.0}, {ROAD: 0.5, GRASS: 0.5})
    batch = torch.cat([a, b]).numpy()
    for mode in ("threshold", "weighted"):
        s = reduce(batch, mode, t=0.6)
        assert s.shape == (2, 1, 2)
        assert s[0, 0].tolist() == pytest.approx([1.0, 0.0])
    assert reduce(batch, "threshold", t=0.6)[1, 0].tolist() == pytest.approx([0.7, 0.0])
    assert reduce(batch, "weighted")[1, 0].tolist() == pytest.approx([0.7, 0.5])


def test_one_hot_truth_gives_the_class_scores_in_both_modes():
    masks = np.array([[[ROAD, KERB, GRASS], [SKY, MARKING, BARRIER]]], dtype=np.uint8)
    expected = [[1.0, 0.7, 0.0], [0.0, 1.0, 0.0]]
    for mode in ("threshold", "weighted"):
        np.testing.assert_allclose(reduce(one_hot(masks), mode, t=0.9)[0], expected)
    with pytest.raises(ValueError, match="surface classes"):
        one_hot(np.full((1, 2, 2), 6))


@pytest.mark.parametrize("kwargs, match", [(dict(mode="mean"), "mode"), (dict(t=0.0), "t must"),
                                           (dict(t=1.5), "t must")])
def test_reduce_refuses_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        reduce(pixels({ROAD: 1.0}), **kwargs)


def test_reduce_needs_one_channel_per_class():
    with pytest.raises(ValueError, match="one channel per surface class"):
        reduce(torch.ones(1, 5, 2, 2) / 5)
    with pytest.raises(ValueError, match="one channel per surface class"):
        reduce(torch.ones(6, 2, 2) / 6)


def test_smooth_is_the_convolution_of_section_4_3():
    delta = torch.zeros(1, 5, 5)
    delta[0, 2, 2] = 1.0
    kernel = torch.tensor([[0.0, 0.1, 0.0], [0.2, 0.3, 0.0], [0.0, 0.4, 0.0]])  # asymmetric: catches a flip
    out = smooth(delta, kernel)[0]
    np.testing.assert_allclose(out[1:4, 1:4], kernel, atol=1e-7)  # a delta reproduces the kernel itself
    assert float(out.sum()) == pytest.approx(1.0)


def test_smoothing_penalises_pixels_near_a_hazard_and_the_padding_choice():
    road = torch.ones(1, 9, 9)
    road[0, :, 0] = 0.0  # grass along the left edge
    out = smooth(road, gaussian_kernel(5, 1.0), padding="replicate")[0]
    assert out[4, 1] < out[4, 2] < out[4, 4] == pytest.approx(1.0)
    zeros = smooth(torch.ones(1, 9, 9), gaussian_kernel(5, 1.0))[0]
    assert zeros[4, 4] == pytest.approx(1.0) and zeros[0, 4] < 0.8  # beyond the image counts as unsafe
    np.testing.assert_allclose(smooth(torch.ones(2, 9, 9), padding="replicate"), np.ones((2, 9, 9)), rtol=1e-6)


@pytest.mark.parametrize("kernel, match", [(torch.ones(3, 3), "sum to 1"), (torch.ones(2, 2) / 4, "odd side"),
                                           (torch.ones(3, 5) / 15, "odd side"),
                                           (torch.tensor([[0, 0, 0], [-1.0, 3.0, -1.0], [0, 0, 0]]), "non-negative")])
def test_smooth_refuses_bad_kernels(kernel, match):
    with pytest.raises(ValueError, match=match):
        smooth(torch.ones(1, 5, 5), kernel)


def test_gaussian_kernel_is_normalised_and_peaked():
    k = gaussian_kernel(7, 1.5)
    assert k.shape == (7, 7) and float(k.sum()) == pytest.approx(1.0)
    assert k[3, 3] == k.max() and torch.allclose(k, k.T) and torch.allclose(k, torch.flip(k, (0,)))
    for size, sigma in ((4, 1.0), (0, 1.0), (3, 0.0)):
        with pytest.raises(ValueError):
            gaussian_kernel(size, sigma)


def test_drivable_iou_by_hand():
    masks = np.array([[[ROAD, KERB, GRASS, GRASS]]], dtype=np.uint8)  # truth drivable: first two
    scores = torch.tensor([[[0.9, 0.4, 0.6, 0.1]]])  # predicted drivable: first and third
    assert drivable_iou(scores, masks) == pytest.approx(1 / 3)
    assert drivable_iou(scores, masks, cut=0.35) == pytest.approx(2 / 3)
    with pytest.raises(ValueError, match="differ in shape"):
        drivable_iou(scores, masks[:, :, :3])
